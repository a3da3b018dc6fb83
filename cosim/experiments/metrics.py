"""Per-run metrics of a recorded closed-loop run.

Input: the master's structured array with the columns ``time`` [s],
``plant.phi_true`` [rad], ``plant.p_true`` [rad/s] (the true state; a
recording without them, from a plant without sensor noise, uses the measured
``plant.phi``, ``plant.p``, which are then the same), ``plant.Delta`` [rad/s^2],
``controller.phi_m`` [rad], ``controller.p_m`` [rad/s], ``controller.u_ad`` (the
applied estimate, one feature draw in S-DMRAC), ``controller.u_ad_mean`` (the
mean over the draws, the centre of the band), ``controller.u_ad_std``,
``controller.delta_a`` [rad/s^2],
``controller.W_1..W_n`` with ``n = controller.n_weights``,
``controller.train_count`` and ``command.r`` [rad], one row per
communication point ``t_k`` (``k = 0..K``).

Definitions (sums and means run over the recorded rows ``k``; "second half"
is the rows with ``t_k >= (t_0 + t_K) / 2``; ``RMS(x) = sqrt(mean(x_k^2))``;
``TV(x) = sum_k |x_{k+1} - x_k|`` over consecutive rows):

* tracking errors of the true state, ``e_phi = phi_true - phi_m`` [rad] and
  ``e_p = p_true - p_m`` [rad/s]: with sensor noise the controller sees
  ``phi``, but the loop is judged by what the aircraft does (without noise
  ``phi_true == phi`` bit for bit);
* the tracking error against the *unhedged* reference model,
  ``phi_true - phi_ref``: with pseudo-control hedging the controller's
  ``phi_m`` is moved back by what the actuator could not deliver, so
  ``e_phi`` can be small while the aircraft lags the command; ``phi_ref`` is
  the reference model (``omega_n``, ``zeta`` of the run) driven by the
  recorded ``r``, held over each step, from the controller's ``x_m(t_0)``,
  integrated exactly as the controller does (:func:`unhedged_reference`;
  without hedging it is ``phi_m``, bit for bit);
* ``chatter`` of the control is ``RMS(delta_a_{k+1} - delta_a_k)`` [rad/s^2
  per communication step] over the steps in which the command ``r`` does not
  change: the feedforward jump ``k_r dr`` at a command step is the
  reference's doing, the same for every mode, and on the paper scenario its
  four jumps alone would give 0.08, more than a smooth controller's whole
  chatter (S-DMRAC 0.038 without them);
* ``oscillation`` of a tracking error is its total variation ``TV(e)``: a
  sine of amplitude ``A`` and frequency ``f`` adds about ``4 A f`` per
  second, a well-damped error only its net excursions;
* ``noise`` of an uncertainty estimate is ``RMS(u_{k+1} - u_k)``
  [rad/s^2 per communication step], so it compares runs at the same step;
  it is computed for the applied ``u_ad`` and for ``u_ad_mean``;
* the total variation of the weights is ``sum_k ||W_{k+1} - W_k||_1`` over
  consecutive rows of the second half;
* the confidence band ``u_ad_std`` is averaged over the *active* windows
  ``[t_c, t_c + ACTIVE_WINDOW_S)`` after each change ``t_c`` of the recorded
  command ``r`` and over the *quiet* windows, the rest of the run after the
  first change; both are NaN if ``r`` never changes (or no quiet row is left).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fmu_controller.config import ControllerConfig
from fmu_controller.reference_model import ReferenceModel

#: Length of the window after a command change counted as excited [s]: the
#: reference model's 2 % settling time 4 / (zeta omega_n) = 4 s, rounded up.
ACTIVE_WINDOW_S = 5.0


@dataclass(frozen=True)
class Metric:
    name: str
    unit: str
    definition: str


#: Every per-run metric, in table order (see the module docstring).
METRICS: tuple[Metric, ...] = (
    Metric("rms_e_phi", "rad", "RMS of e_phi = phi_true - phi_m over the run (true state)"),
    Metric("max_e_phi", "rad", "max |e_phi| over the run"),
    Metric("rms_e_phi_ref", "rad", "RMS of phi_true - phi_ref, phi_ref the unhedged reference "
           "model driven by r (= rms_e_phi without hedging)"),
    Metric("max_e_phi_ref", "rad", "max |phi_true - phi_ref| over the run"),
    Metric("rms_e_p", "rad/s", "RMS of e_p = p_true - p_m over the run (true state)"),
    Metric("max_e_p", "rad/s", "max |e_p| over the run"),
    Metric("tv_e_phi", "rad", "oscillation: total variation of e_phi over the run"),
    Metric("tv_e_p", "rad/s", "oscillation: total variation of e_p over the run"),
    Metric("rms_uad_error_2nd_half", "rad/s^2", "RMS of u_ad - Delta over the second half"),
    Metric("rms_uad_mean_error_2nd_half", "rad/s^2",
           "RMS of u_ad_mean - Delta over the second half"),
    Metric("noise_u_ad", "rad/s^2", "RMS of the first difference of u_ad (per step)"),
    Metric("noise_u_ad_mean", "rad/s^2", "RMS of the first difference of u_ad_mean (per step)"),
    Metric("tv_W_2nd_half", "units of W", "sum over steps of ||W_{k+1} - W_k||_1, second half"),
    Metric("rms_delta_a", "rad/s^2", "control effort: RMS of delta_a over the run"),
    Metric("chatter", "rad/s^2", "control chatter: RMS of the first difference of delta_a (per "
           "step), without the steps at which the command changes"),
    Metric("trainings", "-", "completed training rounds (final train_count)"),
    Metric("band_active", "rad/s^2", f"mean u_ad_std in the {ACTIVE_WINDOW_S:g} s after each "
           "command change"),
    Metric("band_quiet", "rad/s^2", "mean u_ad_std in the rest of the run after the first "
           "command change"),
)

METRIC_NAMES: tuple[str, ...] = tuple(m.name for m in METRICS)


def rms(x: np.ndarray) -> float:
    """``sqrt(mean(x^2))`` (NaN for an empty array)."""
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else float("nan")


def total_variation(x: np.ndarray) -> float:
    """``sum_k |x_{k+1} - x_k|`` (0 for fewer than two samples)."""
    return float(np.sum(np.abs(np.diff(x))))


def running_total_variation(x: np.ndarray) -> np.ndarray:
    """``TV_k = sum_{j < k} |x_{j+1} - x_j|`` for every row ``k`` (``TV_0 = 0``); the last value
    is :func:`total_variation`."""
    return np.concatenate(([0.0], np.cumsum(np.abs(np.diff(x))))) if len(x) else np.zeros(0)


def second_half(t: np.ndarray) -> np.ndarray:
    """Mask of the rows with ``t_k >= (t_0 + t_K) / 2``."""
    return t >= 0.5 * (t[0] + t[-1])


def weights(data: np.ndarray) -> np.ndarray:
    """The ``(rows, n)`` matrix of ``W_1..W_n``, ``n`` the largest recorded ``n_weights``."""
    n = int(np.max(data["controller.n_weights"])) if len(data) else 0
    return np.column_stack([data[f"controller.W_{i}"] for i in range(1, n + 1)]) if n else \
        np.zeros((len(data), 0))


def weight_variation(W: np.ndarray) -> float:
    """``sum_k ||W_{k+1} - W_k||_1`` over consecutive rows of ``W``."""
    return float(np.sum(np.abs(np.diff(W, axis=0))))


def command_windows(t: np.ndarray, r: np.ndarray,
                    window: float = ACTIVE_WINDOW_S) -> tuple[np.ndarray, np.ndarray]:
    """Masks ``(active, quiet)``: rows within ``window`` s after a change of ``r``, and the
    other rows from the first change on (both all-False if ``r`` never changes).

    A change at row ``k`` means ``r_k != r_{k-1}``; its window is ``[t_k, t_k + window)``.
    """
    changes = t[1:][np.diff(r) != 0]
    active = np.zeros(len(t), dtype=bool)
    for tc in changes:
        active |= (t >= tc) & (t < tc + window)
    quiet = ~active & (t >= changes[0]) if len(changes) else np.zeros(len(t), dtype=bool)
    return active, quiet


def true_state(data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(phi_true, p_true)`` of a recording; the measured columns where the truth is not
    recorded (see the module docstring)."""
    names = data.dtype.names
    if "plant.phi_true" in names:
        return data["plant.phi_true"], data["plant.p_true"]
    return data["plant.phi"], data["plant.p"]


def _mean_or_nan(x: np.ndarray) -> float:
    return float(np.mean(x)) if len(x) else float("nan")


#: The reference model of the runs unless they set ``omega_n``, ``zeta``.
DEFAULT_REFERENCE = (ControllerConfig.omega_n, ControllerConfig.zeta)


def unhedged_reference(data: np.ndarray, omega_n: float, zeta: float,
                       step_size: float | None = None) -> np.ndarray:
    """``phi_ref`` [rad] at every row: the reference model without hedging, from the recorded
    ``x_m(t_0)`` with the recorded ``r`` held over each step of ``step_size`` [s] (default: the
    recorded time differences; every row must be recorded)."""
    ref = ReferenceModel(omega_n, zeta)
    r = data["command.r"]
    x = np.array([data["controller.phi_m"][0], data["controller.p_m"][0]])
    steps = np.diff(data["time"]) if step_size is None else np.full(len(r) - 1, step_size)
    out = np.empty(len(r))
    out[0] = x[0]
    for k, h in enumerate(steps):
        x = ref.propagate(x, float(r[k]), float(h))
        out[k + 1] = x[0]
    return out


def run_metrics(data: np.ndarray, reference: tuple[float, float] = DEFAULT_REFERENCE,
                step_size: float | None = None) -> dict[str, float]:
    """All :data:`METRICS` of one run (see the module docstring for the definitions);
    ``reference``: the run's ``(omega_n [rad/s], zeta)``, ``step_size`` [s] its communication
    step (for :func:`unhedged_reference`)."""
    t = data["time"]
    phi, p = true_state(data)
    e_phi = phi - data["controller.phi_m"]
    e_ref = phi - unhedged_reference(data, *reference, step_size)
    e_p = p - data["controller.p_m"]
    late = second_half(t)
    u_ad = data["controller.u_ad"]
    u_mean = data["controller.u_ad_mean"]
    std = data["controller.u_ad_std"]
    active, quiet = command_windows(t, data["command.r"])
    return {
        "rms_e_phi": rms(e_phi),
        "max_e_phi": float(np.max(np.abs(e_phi))),
        "rms_e_phi_ref": rms(e_ref),
        "max_e_phi_ref": float(np.max(np.abs(e_ref))),
        "rms_e_p": rms(e_p),
        "max_e_p": float(np.max(np.abs(e_p))),
        "tv_e_phi": total_variation(e_phi),
        "tv_e_p": total_variation(e_p),
        "rms_uad_error_2nd_half": rms(u_ad[late] - data["plant.Delta"][late]),
        "rms_uad_mean_error_2nd_half": rms(u_mean[late] - data["plant.Delta"][late]),
        "noise_u_ad": rms(np.diff(u_ad)),
        "noise_u_ad_mean": rms(np.diff(u_mean)),
        "tv_W_2nd_half": weight_variation(weights(data)[late]),
        "rms_delta_a": rms(data["controller.delta_a"]),
        "chatter": rms(np.diff(data["controller.delta_a"])[np.diff(data["command.r"]) == 0]),
        "trainings": float(data["controller.train_count"][-1]),
        "band_active": _mean_or_nan(std[active]),
        "band_quiet": _mean_or_nan(std[quiet]),
    }
