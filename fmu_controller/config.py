"""Controller configuration: one typed object, and the FMU parameters it comes from.

:data:`PARAMETERS` is the single list of the controller's parameters (name,
unit, default, valid range, description).  The FMU exposes exactly these, and
:meth:`ControllerConfig.from_values` builds and checks a configuration from a
``{name: value}`` mapping, so the FMU, the in-process loop and the tests share
one definition.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any, Mapping

from fmu_common.variables import Variable

MODES = ("baseline", "mrac", "dmrac", "sdmrac")
BASES = ("wing_rock", "rbf")
TRAINERS = ("sync", "async")
ACTIVATIONS = ("tanh", "relu")
PRECISIONS = ("float32", "float64")

#: Number of ``W_i`` outputs of the FMU; entries beyond the basis size read 0.
MAX_WEIGHTS = 32


class ConfigError(ValueError):
    """A parameter is invalid; the message names it, its value and the valid range."""


def _p(name: str, type_: str, start: Any, description: str, **kw: Any) -> Variable:
    return Variable(name, type_, "parameter", description, start=start, **kw)


PARAMETERS: tuple[Variable, ...] = (
    _p("mode", "String", "sdmrac",
       "Controller: baseline (u_ad = 0), mrac (fixed basis), dmrac (deep features), "
       "sdmrac (Bayesian deep features)", choices=MODES),
    _p("basis", "String", "wing_rock",
       "Fixed basis of mode mrac: wing_rock (oracle regressor [1, phi, p, |phi|p, |p|p, phi^3]) "
       "or rbf (Gaussian grid plus bias)", choices=BASES),
    _p("seed", "Integer", 0, "Seed of the random draws and of the network initialisation",
       min=0, max=2 ** 31 - 1),
    _p("omega_n", "Real", 2.0, "Reference model natural frequency", unit="1/s", min=1e-3, max=1e3),
    _p("zeta", "Real", 0.5, "Reference model damping ratio", min=1e-3, max=10.0),
    _p("Kx_phi", "Real", 4.0, "Feedback gain on phi in u = -Kx x + kr r - u_ad", unit="1/s2",
       min=-1e6, max=1e6),
    _p("Kx_p", "Real", 2.0, "Feedback gain on p in u = -Kx x + kr r - u_ad", unit="1/s",
       min=-1e6, max=1e6),
    _p("kr", "Real", 4.0, "Feed-forward gain on r in u = -Kx x + kr r - u_ad", unit="1/s2",
       min=-1e6, max=1e6),
    _p("Gamma", "Real", 10.0, "Adaptation rate of W_dot = Gamma Phi e^T P B (tunable during "
       "the run)", min=1e-9, max=1e6, variability="tunable"),
    _p("W_max", "Real", 20.0, "Projection bound on |W|", min=1e-9, max=1e9),
    _p("proj_eps", "Real", 0.1, "Projection tolerance: the projection acts for "
       "|W| > W_max / sqrt(1 + proj_eps)", min=1e-6, max=1.0),
    _p("rbf_grid", "Integer", 5, "RBF basis: centres per axis (n x n grid plus bias)", min=2, max=5),
    _p("rbf_phi_max", "Real", 1.5, "RBF basis: grid half-width in phi", unit="rad", min=1e-6, max=100.0),
    _p("rbf_p_max", "Real", 3.0, "RBF basis: grid half-width in p", unit="rad/s", min=1e-6, max=100.0),
    _p("hidden_sizes", "String", "100,200",
       "Deep features: comma-separated widths of the hidden layers before the feature layer "
       "(each 1..4096)"),
    _p("features", "Integer", 10, "Deep features: width k of the feature layer "
       "(W has k + 1 entries, the last for a constant feature)", min=1, max=MAX_WEIGHTS - 1),
    _p("activation", "String", "tanh", "Deep features: activation function", choices=ACTIVATIONS),
    _p("mc_samples", "Integer", 5, "sdmrac: number N of feature draws per step (5 as in the "
       "authors' code)", min=1, max=1000),
    _p("p_max", "Integer", 200, "Data buffer budget (points)", min=1, max=100000),
    _p("eps_tol", "Real", 0.1, "Kernel independence test threshold", min=0.0, max=1.0),
    _p("kernel_width", "Real", 0.5, "Bandwidth of the RBF kernel of the independence test "
       "(in the units of phi and p)", min=1e-6, max=1e6),
    _p("train_interval", "Real", 5.0, "Simulated time between training rounds", unit="s",
       min=1e-6, max=1e9),
    _p("train_steps", "Integer", 100, "Minibatch steps per training round", min=1, max=100000),
    _p("batch_size", "Integer", 100, "Minibatch size", min=1, max=100000),
    _p("learning_rate", "Real", 0.001, "Adam learning rate", min=1e-12, max=10.0),
    _p("l2_weight", "Real", 1e-4, "dmrac: L2 regularisation weight", min=0.0, max=1e6),
    _p("kl_weight", "Real", 1.0, "sdmrac: weight of the KL term of the ELBO", min=0.0, max=1e6),
    _p("prior_sigma", "Real", 1.0, "sdmrac: standard deviation of the Gaussian weight prior",
       min=1e-9, max=1e6),
    _p("noise_sigma", "Real", 0.3, "sdmrac: standard deviation of the Gaussian likelihood "
       "(in units of u_ad)", unit="rad/s2", min=1e-9, max=1e6),
    _p("training_precision", "String", "float32", "Floating-point format of the training "
       "rounds (the control step always runs in float64)", choices=PRECISIONS),
    _p("trainer", "String", "sync", "Where training runs: sync (inside doStep) or async (a "
       "worker process, or a thread where Python has no executable; the result is swapped in "
       "train_lag of simulated time after the round started, waiting for it if need be). Both "
       "are deterministic: a seed gives the same numbers on every host", choices=TRAINERS),
    _p("train_lag", "Real", 5.0, "trainer=async: simulated time from the start of a round to "
       "its swap-in, at the first communication point at or after it, where the step waits "
       "for the round if need be (the adaptation of W meanwhile is carried onto the trained "
       "head). The default equals the default train_interval: each round is swapped in as "
       "the next starts; a lag above train_interval skips the rounds falling due meanwhile",
       unit="s", min=0.0, max=1e9),
    _p("weights_file", "String", "", "Trained network to load at initialisation (empty: none)"),
    _p("save_weights_file", "String", "", "Where to save the trained network at terminate "
       "(empty: do not save)"),
)

_SPEC = {v.name: v for v in PARAMETERS}


@dataclass(frozen=True)
class ControllerConfig:
    """All settings of the adaptive controller (see :data:`PARAMETERS` for units and ranges)."""

    mode: str = "sdmrac"
    basis: str = "wing_rock"
    seed: int = 0
    omega_n: float = 2.0
    zeta: float = 0.5
    Kx_phi: float = 4.0
    Kx_p: float = 2.0
    kr: float = 4.0
    Gamma: float = 10.0
    W_max: float = 20.0
    proj_eps: float = 0.1
    rbf_grid: int = 5
    rbf_phi_max: float = 1.5
    rbf_p_max: float = 3.0
    hidden_sizes: str = "100,200"
    features: int = 10
    activation: str = "tanh"
    mc_samples: int = 5
    p_max: int = 200
    eps_tol: float = 0.1
    kernel_width: float = 0.5
    train_interval: float = 5.0
    train_steps: int = 100
    batch_size: int = 100
    learning_rate: float = 0.001
    l2_weight: float = 1e-4
    kl_weight: float = 1.0
    prior_sigma: float = 1.0
    noise_sigma: float = 0.3
    training_precision: str = "float32"
    trainer: str = "sync"
    train_lag: float = 5.0
    weights_file: str = ""
    save_weights_file: str = ""

    def __post_init__(self) -> None:
        for f in fields(self):
            problem = _SPEC[f.name].check(getattr(self, f.name))
            if problem:
                raise ConfigError(problem)
        self.hidden_layers()  # validates the layer list

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> "ControllerConfig":
        """Build from a ``{parameter: value}`` mapping; unknown names are an error."""
        unknown = sorted(set(values) - set(_SPEC))
        if unknown:
            raise ConfigError(f"unknown controller parameter(s): {', '.join(unknown)}")
        return cls(**{k: values[k] for k in values})

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def hidden_layers(self) -> tuple[int, ...]:
        """Hidden layer widths parsed from ``hidden_sizes`` (``""`` means none)."""
        text = self.hidden_sizes.strip()
        if not text:
            return ()
        try:
            sizes = tuple(int(s) for s in text.split(","))
        except ValueError:
            raise ConfigError(f"hidden_sizes = {self.hidden_sizes!r} is not a comma-separated "
                              f"list of integers") from None
        if any(s < 1 or s > 4096 for s in sizes):
            raise ConfigError(f"hidden_sizes = {self.hidden_sizes!r}: each layer width must be "
                              f"in [1, 4096]")
        return sizes

    @property
    def deep(self) -> bool:
        """Whether the mode uses learned deep features."""
        return self.mode in ("dmrac", "sdmrac")

    def gain_mismatch(self) -> float:
        """Largest deviation from the matching conditions for the double integrator.

        With ``phi_dot = p, p_dot = u + Delta`` (``A = [[0, 1], [0, 0]]``, ``B = [0, 1]^T``),
        matching ``A - B Kx = A_m`` and ``B kr = B_m`` needs ``Kx = (wn^2, 2 zeta wn)``
        and ``kr = wn^2``; any mismatch is left to the adaptive element.
        """
        wn2 = self.omega_n ** 2
        return max(abs(self.Kx_phi - wn2), abs(self.Kx_p - 2.0 * self.zeta * self.omega_n),
                   abs(self.kr - wn2))
