"""`rgb_array` drawing of the machine in the pipe and its recent traces (matplotlib, Agg)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from worm_env.config import MachineConfig


def draw(history: Sequence[dict], pos: np.ndarray, machine: MachineConfig) -> np.ndarray:
    """An (H, W, 3) uint8 frame: the two blocks in the pipe (top), positions and voltage (bottom)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1, ax2) = plt.subplots(3, 1, figsize=(6, 5), dpi=80, height_ratios=[1, 2, 2])
    um = 1e6 * np.asarray(pos, float)
    centre = um.mean()
    ax0.axhspan(-1.2, -1.0, color="0.4")
    ax0.axhspan(1.0, 1.2, color="0.4")
    for x, name in zip(um, ("front", "rear"), strict=True):
        ax0.add_patch(plt.Rectangle((x - 4, -0.6), 8, 1.2, color="tab:blue" if name == "front" else "tab:orange"))
        for dy in (-1, 1):  # bristles lean back (the machine crawls to +x)
            ax0.plot([x - 3, x - 7], [0.6 * dy, 0.98 * dy], color="k", lw=1)
    ax0.plot(um, [0, 0], color="tab:red", lw=3)  # the piezo stack
    ax0.set_xlim(centre - 40, centre + 40)
    ax0.set_ylim(-1.3, 1.3)
    ax0.set_yticks([])
    ax0.set_title(f"{machine.name}: mean position {centre:.1f} um")
    if history:
        x = np.concatenate([np.asarray(h["trace_x"]) for h in history]) * 1e6
        volt = np.concatenate([np.asarray(h["trace_volt"]) for h in history])
        cmd = np.concatenate([np.asarray(h["trace_cmd"]) for h in history])
        ax1.plot(x[:, 0], label="front")
        ax1.plot(x[:, 1], label="rear")
        ax1.legend(loc="upper left", fontsize=7)
        ax2.plot(cmd, color="0.6", label="command")
        ax2.plot(volt, color="tab:red", label="stack")
        ax2.legend(loc="upper left", fontsize=7)
    ax1.set_ylabel("x (um)")
    ax2.set_ylabel("V")
    ax2.set_xlabel("sample")
    fig.tight_layout()
    fig.canvas.draw()
    frame = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return frame
