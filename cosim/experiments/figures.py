"""The paper's three figures from two recorded runs (candidate = S-DMRAC, reference = DMRAC).

Each function takes the two runs' data (``None`` if that run failed, with
the reason in ``notes``) and writes one PNG atomically.  Angles in rad, rates
in rad/s, ``u_ad`` and ``Delta`` in rad/s^2.
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..plots import plt, save_figure
from .metrics import weights

class Run(NamedTuple):
    """One curve set: a label, the recorded data (``None`` if the run failed) and why not."""

    label: str
    data: np.ndarray | None
    note: str = ""


def _missing(ax, label: str, note: str) -> None:
    ax.text(0.5, 0.5, f"{label}: no data ({note})", ha="center", va="center",
            transform=ax.transAxes, wrap=True, fontsize=9)


def _first(candidate: Run, reference: Run) -> np.ndarray | None:
    return candidate.data if candidate.data is not None else reference.data


def _finish(fig, axes, title: str, path: str | Path) -> Path:
    """Title on top, time axis below, saved as PNG."""
    axes[0].set_title(title)
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    return save_figure(fig, path)


def plot_states(candidate: Run, reference: Run, title: str, path: str | Path) -> Path:
    """Figure 1: roll angle and roll rate, with the reference model and the command."""
    fig, axes = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    ref_data = _first(candidate, reference)
    for ax, var, model, unit in ((axes[0], "plant.phi", "controller.phi_m", "roll angle [rad]"),
                                 (axes[1], "plant.p", "controller.p_m", "roll rate [rad/s]")):
        if ref_data is not None:
            if var == "plant.phi":
                ax.plot(ref_data["time"], ref_data["command.r"], "k:", lw=1, label="command r")
            ax.plot(ref_data["time"], ref_data[model], "k--", lw=1.2, label="reference model")
        for (label, data, note), style in ((candidate, "C0"), (reference, "C3")):
            if data is None:
                _missing(ax, label, note)
            else:
                ax.plot(data["time"], data[var], style, lw=1, label=label)
        ax.set_ylabel(unit)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", ncol=4, fontsize=8)
    return _finish(fig, axes, title, path)


def plot_uncertainty(candidate: Run, reference: Run, title: str, path: str | Path) -> Path:
    """Figure 2: each estimate against the true ``Delta`` along its own trajectory: the
    mean estimate ``u_ad_mean`` with its ``+- 2 u_ad_std`` band, and the applied ``u_ad``
    (one feature draw per step for S-DMRAC; the same as the mean for DMRAC)."""
    fig, axes = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True, sharey=True)
    for ax, (label, data, note), color in ((axes[0], candidate, "C0"), (axes[1], reference, "C3")):
        if data is None:
            _missing(ax, label, note)
            continue
        t, u, s = data["time"], data["controller.u_ad_mean"], data["controller.u_ad_std"]
        if np.any(s > 0):
            ax.plot(t, data["controller.u_ad"], color="0.6", lw=0.4,
                    label=r"applied $u_{ad}$ (one draw)")
            ax.fill_between(t, u - 2 * s, u + 2 * s, color="C1", alpha=0.45, lw=0,
                            label=r"mean $\pm 2\sigma$")
        ax.plot(t, u, color, lw=0.8, label=f"{label} mean $u_{{ad}}$")
        ax.plot(t, data["plant.Delta"], "k", lw=1.2, label=r"true $\Delta(x)$")
        ax.set_ylabel(r"[rad/s$^2$]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", ncol=3, fontsize=8)
    return _finish(fig, axes, title, path)


def plot_weights(candidate: Run, reference: Run, title: str, path: str | Path) -> Path:
    """Figure 3: the outer-layer weights ``W_i(t)`` of both runs, on the same scale."""
    fig, axes = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True, sharey=True)
    for ax, (label, data, note) in zip(axes, (candidate, reference)):
        if data is None:
            _missing(ax, label, note)
            continue
        W = weights(data)
        ax.plot(data["time"], W, lw=0.8)
        ax.set_ylabel(f"{label}: $W_i$ ({W.shape[1]})")
        ax.grid(alpha=0.3)
    return _finish(fig, axes, title, path)
