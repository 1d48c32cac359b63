"""The progress display: one tqdm bar (Tune's own reporter is silenced, verbose=0).

A Tune callback in the driver: trials done / total, running, failed, and the best objective so far.
"""

from __future__ import annotations

import math

from ray.tune import Callback


class Progress(Callback):
    """tqdm bar of a sweep; picklable (Tune stores its callbacks with the experiment for --resume)."""

    def __init__(self, total: int, metric: str, mode: str, enabled: bool = True):
        self.total, self.metric, self.mode, self.enabled = total, metric, mode, enabled
        self._bar = None
        self._last: tuple | None = None

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_bar"], state["_last"] = None, None
        return state

    def state_of(self, trials) -> tuple[int, int, int, float]:
        """(finished, running, failed, best objective so far) of Tune's trials."""
        done = [t for t in trials if t.status == "TERMINATED"]
        running = sum(t.status == "RUNNING" for t in trials)
        failed = sum(t.status == "ERROR" for t in trials)
        values = [float(t.last_result[self.metric]) for t in done
                  if t.last_result and math.isfinite(float(t.last_result.get(self.metric, math.nan)))]
        best = (max if self.mode == "max" else min)(values) if values else math.nan
        return len(done), running, failed, best

    def on_step_end(self, iteration: int, trials, **info) -> None:
        self._show(trials)

    def on_experiment_end(self, trials, **info) -> None:
        self._show(trials)
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def _show(self, trials) -> None:
        if not self.enabled:
            return
        state = self.state_of(trials)
        if state == self._last:
            return
        self._last = state
        if self._bar is None:
            from tqdm import tqdm

            self._bar = tqdm(total=max(self.total, len(trials)), desc="trials", unit="trial", dynamic_ncols=True)
        done, running, failed, best = state
        self._bar.total = max(self.total, len(trials))
        self._bar.n = done + failed
        self._bar.set_postfix_str(f"running {running}, failed {failed}, best {self.metric} {best:.4g}")
