"""Figures of a closed-loop run (matplotlib, file output only)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .results import atomic_write_bytes  # noqa: E402


def save_figure(fig, path: str | Path) -> Path:
    """Save ``fig`` as PNG atomically and close it."""
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def plot_run(data: np.ndarray, title: str, path: str | Path) -> Path:
    """Roll angle with reference model and command; control; ``u_ad`` against the true ``Delta``."""
    t = data["time"]
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    ax = axes[0]
    ax.plot(t, data["command.r"], "k:", lw=1, label="r")
    ax.plot(t, data["controller.phi_m"], "C1--", lw=1.2, label=r"$\phi_m$")
    ax.plot(t, data["plant.phi"], "C0", lw=1, label=r"$\phi$")
    ax.set_ylabel("roll angle [rad]")
    ax.legend(loc="upper right", ncol=3)
    ax.set_title(title)
    ax = axes[1]
    ax.plot(t, data["controller.delta_a"], "C2", lw=0.8)
    ax.set_ylabel(r"$u = \delta_a$ [rad/s$^2$]")
    ax = axes[2]
    ax.plot(t, data["plant.Delta"], "k", lw=1, label=r"true $\Delta(x)$")
    ax.plot(t, data["controller.u_ad"], "C3", lw=0.5, label=r"applied $u_{ad}$")
    if np.any(data["controller.u_ad_std"] > 0):  # the band is centred on the mean over the draws
        m, s = data["controller.u_ad_mean"], data["controller.u_ad_std"]
        ax.fill_between(t, m - 2 * s, m + 2 * s, color="C1", alpha=0.45, lw=0,
                        label=r"mean $\pm 2\sigma$")
    ax.set_ylabel(r"$u_{ad}$ and $\Delta$ [rad/s$^2$]")
    ax.set_xlabel("time [s]")
    ax.legend(loc="upper right", ncol=3)
    for a in axes:
        a.grid(alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, path)
