"""What a twin's data allow: its TRUE machine driven by the inputs ``identify`` uses (an oracle the fit never sees).

On a ``worm-sysid synth`` folder the true machine is known (``true_machine.yaml``). Simulated by the fit's
own model, driven by the same voltage estimate the fit is driven by, and scored against the same
measured positions, it leaves the error no parameter set of that model structure could be expected to
beat: the voltage estimate's error, the integrator's step and the position noise are all in it, and no
fitted distortion. A fit whose validation error is far above this number missed the truth; one near it
is limited by the data (the matrix's ``truth / floor`` column; docs/sysid.md, "What limits the no-effect cells").
A Prandtl-Ishlinskii machine has no config term (synth's header says so): the file is not its truth and
:func:`representable` is False.
"""

from __future__ import annotations

from pathlib import Path


def representable(dataset: Path) -> bool:
    """Whether ``true_machine.yaml`` holds the whole true machine (not a Prandtl-Ishlinskii one)."""
    from worm_pipe.sysid.synth import NOT_IN_FILE

    path = Path(dataset) / "true_machine.yaml"
    return path.is_file() and NOT_IN_FILE not in path.read_text()


def scores(st, model, theta) -> dict[str, float]:
    """RMS error (m) of ``model`` at ``theta`` on the validation runs and on the fit runs of ``st`` (an
    ``identify.load_state``), offsets removed, as ``identify`` scores its fits."""
    from worm_pipe.sysid import identify
    from worm_pipe.sysid.fit import predictions

    return {"validation_m": identify.errors(st.val_rd, predictions(model, theta, st.val_rd))["rmse_m"],
            "fit_m": identify.errors(st.fit_rd, predictions(model, theta, st.fit_rd))["rmse_m"]}


def errors(dataset: Path, state=None) -> dict[str, float]:
    """:func:`scores` of the true machine. ``state``: an ``identify.load_state`` of the folder, when there is one."""
    import numpy as np

    from worm_env.config import load_machine
    from worm_pipe.sysid import identify
    from worm_pipe.sysid.fit import Model

    st = identify.load_state(dataset) if state is None else state
    model = Model(load_machine(Path(dataset) / "true_machine.yaml"), [], st.fit_rd[0].dt)
    return scores(st, model, np.zeros(0))
