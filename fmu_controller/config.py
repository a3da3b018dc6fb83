"""Controller configuration: one typed object, and the FMU parameters it comes from.

Each field of :class:`ControllerConfig` declares one controller setting
(type from its annotation, default, unit, valid range, description):
:data:`SETTINGS` are the fields as variables, what users type (the command
line, experiments, sweep files); :data:`PARAMETERS` are the FMU variables the
controller FMU exposes, derived from the fields in their order, with two
differences so that every FMI host can set them (OMSimulator drops String
parameters, libcosim 0.11 drops Enumerations):

* a choice (``mode``, ``basis``, ...) is an Integer code, its position in the
  field's ``choices`` (:meth:`Variable.code_of`, :meth:`Variable.name_of`);
* ``hidden_sizes`` is the Integer widths ``hidden_1`` .. ``hidden_4`` (0: no
  layer); ``hidden_1`` takes its place, the others are appended at the end, so
  the value references of the variables before them stay.

:meth:`ControllerConfig.from_values` builds and checks a configuration from a
``{name: value}`` mapping in either form, so the FMU, the in-process loop and
the tests share one definition; :func:`cosim.names.fmu_values` turns settings
into the parameter values of a controller FMU, by the types its
modelDescription declares (an older build's String parameters take the names).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Mapping

from fmu_common.errors import SdmracError
from fmu_common.variables import Variable

from .modes import BASES, MODES, bases_description, mode_info, modes_description

TRAINERS = ("sync", "async")
ACTIVATIONS = ("tanh", "relu")
PRECISIONS = ("float32", "float64")
TARGETS = ("mrgen", "measured")
HEDGING = ("model", "measured", "off")
MODIFICATIONS = ("none", "sigma", "e")

#: Number of ``W_i`` outputs of the FMU; entries beyond the basis size read 0.
MAX_WEIGHTS = 32
#: Hidden layers the FMU's parameters ``hidden_1`` .. ``hidden_4`` can describe, and their widths.
MAX_HIDDEN_LAYERS = 4
MAX_LAYER_WIDTH = 4096
HIDDEN_NAMES = tuple(f"hidden_{i}" for i in range(1, MAX_HIDDEN_LAYERS + 1))


class ConfigError(SdmracError, ValueError):
    """A parameter is invalid; the message names it, its value and the valid range."""


def _param(default: Any, description: str, **fmu: Any) -> Any:
    """A configuration field and its FMU parameter: ``description`` and the ``Variable`` keywords
    ``unit``, ``min``, ``max``, ``choices``, ``variability`` (the FMI type comes from the field's
    annotation, the start value is ``default``)."""
    return field(default=default, metadata={"description": description, **fmu})


@dataclass(frozen=True)
class ControllerConfig:
    """All settings of the adaptive controller; each field is an FMU parameter of
    :data:`PARAMETERS`, declared here once with its unit, range and description."""

    mode: str = _param(
        "sdmrac", f"Controller: {modes_description()}", choices=MODES)
    basis: str = _param(
        "wing_rock", f"Fixed basis of mode mrac: {bases_description()}", choices=BASES)
    seed: int = _param(0, "Seed of the random draws and of the network initialisation",
                       min=0, max=2 ** 31 - 1)
    omega_n: float = _param(2.0, "Reference model natural frequency", unit="1/s",
                            min=1e-3, max=1e3)
    zeta: float = _param(0.5, "Reference model damping ratio", min=1e-3, max=10.0)
    Kx_phi: float = _param(4.0, "Feedback gain on phi in u = -Kx x + kr r - u_ad", unit="1/s2",
                           min=-1e6, max=1e6)
    Kx_p: float = _param(2.0, "Feedback gain on p in u = -Kx x + kr r - u_ad", unit="1/s",
                         min=-1e6, max=1e6)
    kr: float = _param(4.0, "Feed-forward gain on r in u = -Kx x + kr r - u_ad", unit="1/s2",
                       min=-1e6, max=1e6)
    Gamma: float = _param(10.0, "Adaptation rate of W_dot = Gamma Phi e^T P B (tunable during "
                          "the run)", min=1e-9, max=1e6, variability="tunable")
    W_max: float = _param(20.0, "Projection bound on |W|", min=1e-9, max=1e9)
    proj_eps: float = _param(0.1, "Projection tolerance: the projection acts for "
                             "|W| > W_max / sqrt(1 + proj_eps)", min=1e-6, max=1.0)
    rbf_grid: int = _param(5, "RBF basis: centres per axis (n x n grid plus bias)", min=2, max=5)
    rbf_phi_max: float = _param(1.5, "RBF basis: grid half-width in phi", unit="rad",
                                min=1e-6, max=100.0)
    rbf_p_max: float = _param(3.0, "RBF basis: grid half-width in p", unit="rad/s",
                              min=1e-6, max=100.0)
    hidden_sizes: str = _param(
        "100,200", "Deep features: comma-separated widths of the hidden layers before the "
        f"feature layer (each 1..{MAX_LAYER_WIDTH}, at most {MAX_HIDDEN_LAYERS} layers)")
    features: int = _param(10, "Deep features: width k of the feature layer (W has k + 1 "
                           "entries, the last for a constant feature)", min=1, max=MAX_WEIGHTS - 1)
    activation: str = _param("tanh", "Deep features: activation function", choices=ACTIVATIONS)
    mc_samples: int = _param(10, "sdmrac: number N of feature draws per step (the authors' code "
                             "used 5; 10 halves the Monte-Carlo jumps of u_ad_mean)", min=1, max=1000)
    p_max: int = _param(200, "Data buffer budget (points)", min=1, max=100000)
    eps_tol: float = _param(0.1, "Kernel independence test threshold", min=0.0, max=1.0)
    kernel_width: float = _param(0.5, "Bandwidth of the RBF kernel of the independence test "
                                 "(in the units of phi and p)", min=1e-6, max=1e6)
    targets: str = _param(
        "measured", "Deep features: training targets: mrgen (the network's own estimate W^T Phi(x), "
        "the paper's MRGeN) or measured (Delta estimated from the measured roll rate and the "
        "applied input over target_window)", choices=TARGETS)
    target_window: float = _param(
        0.1, "targets=measured: length of the window over which Delta is estimated as "
        "(p_end - p_start)/T - mean(applied input); longer averages sensor noise more", unit="s",
        min=1e-6, max=10.0)
    train_interval: float = _param(5.0, "Simulated time between training rounds", unit="s",
                                   min=1e-6, max=1e9)
    train_steps: int = _param(100, "Minibatch steps per training round", min=1, max=100000)
    batch_size: int = _param(100, "Minibatch size", min=1, max=100000)
    learning_rate: float = _param(0.001, "Adam learning rate", min=1e-12, max=10.0)
    l2_weight: float = _param(1e-4, "dmrac: L2 regularisation weight", min=0.0, max=1e6)
    kl_weight: float = _param(1e-4, "sdmrac: weight of the KL term of the ELBO (a tempered "
                              "posterior: 1 is exact Bayes for the buffer's few points)",
                              min=0.0, max=1e6)
    prior_sigma: float = _param(1.0, "sdmrac: standard deviation of the Gaussian weight prior",
                                min=1e-9, max=1e6)
    noise_sigma: float = _param(0.3, "sdmrac: standard deviation of the Gaussian likelihood "
                                "(in units of u_ad)", unit="rad/s2", min=1e-9, max=1e6)
    training_precision: str = _param(
        "float32", "Floating-point format of the feature network, in the training rounds and "
        "in the control step's feature evaluation (the adaptive law runs in float64)",
        choices=PRECISIONS)
    trainer: str = _param(
        "sync", "Where training runs: sync (inside doStep) or async (a worker process, or a "
        "thread where Python has no executable; the result is swapped in train_lag of "
        "simulated time after the round started, computed by the step itself if the worker "
        "is late). Both are deterministic: a seed gives the same numbers on every host",
        choices=TRAINERS)
    train_lag: float = _param(
        5.0, "trainer=async: simulated time from the start of a round to its swap-in, at the "
        "first communication point at or after it, where the step computes the round itself if "
        "the worker has not answered (the refit of the output weights at the swap keeps the "
        "adaptation made "
        "meanwhile). The default equals the default train_interval: each round is swapped in "
        "as the next starts; a lag above train_interval skips the rounds falling due "
        "meanwhile", unit="s", min=0.0, max=1e9)
    weights_file: str = _param("", "Trained network to load at initialisation (empty: none)")
    save_weights_file: str = _param("", "Where to save the trained network at terminate "
                                    "(empty: do not save)")
    # The actuator and pseudo-control hedging (appended: the value references above stay).
    hedging: str = _param(
        "model", "Pseudo-control hedging: the reference model is moved back by the part of the "
        "command the actuator does not deliver, so the adaptive law does not learn it as "
        "uncertainty. model: the actuator predicted by delta_a_limit, delta_a_rate_limit and "
        "delta_a_delay; measured: the input delta_a_applied (the actuator's output, e.g. the "
        "plant's delta_a_applied); off: no hedging", choices=HEDGING)
    delta_a_limit: float = _param(
        0.0, "The actuator's position limit: delta_a is clipped to [-delta_a_limit, "
        "delta_a_limit] (0: no limit)", unit="rad/s2", min=0.0, max=1e6)
    delta_a_rate_limit: float = _param(
        0.0, "The actuator's rate limit, an ideal rate limiter ramping inside the step, as the "
        "plant's; predicted by hedging = model, and used to reconstruct the actuator's path "
        "between two measurements with hedging = measured (0: no limit)", unit="rad/s3",
        min=0.0, max=1e9)
    delta_a_delay: float = _param(
        0.0, "The actuator's transport delay, predicted by hedging = model (0: none)", unit="s",
        min=0.0, max=10.0)
    modification: str = _param(
        "none", "Robust modification of the adaptive law: none; sigma (W_dot = Proj(Gamma (Phi "
        "e^T P B - sigma W)), sigma = modification_gain); e (W_dot = Proj(Gamma (Phi e^T P B - "
        "mu |e^T P B| W)), mu = modification_gain)", choices=MODIFICATIONS)
    draw_correlation_time: float = _param(
        0.05, "sdmrac: correlation time of the feature draws: each step's draw is a posterior "
        "draw, consecutive ones an Ornstein-Uhlenbeck process with this time constant, so the "
        "command's Monte-Carlo dither does not depend on the communication step (0: fresh, "
        "independent draws every step)", unit="s", min=0.0, max=1e3)
    modification_gain: float = _param(
        0.01, "sigma [1] or mu [s/rad] of the robust modification (modification = sigma or e)",
        min=0.0, max=1e6)
    swap_error_ratio: float = _param(
        0.5, "Deep modes: a training round that falls due waits while the tracking error "
        "|e| = |x - x_m| is above this multiple of its RMS over the last train_interval (a "
        "transient), so that trained features are not swapped in while the error rises; it "
        "waits at most one train_interval (0: rounds start when due)", min=0.0, max=1e6)

    def __post_init__(self) -> None:
        for f in fields(self):
            problem = _SPEC[f.name].check(getattr(self, f.name))
            if problem:
                raise ConfigError(problem)
        self.hidden_layers()  # validates the layer list

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> "ControllerConfig":
        """Build from a ``{name: value}`` mapping of settings or of the FMU's parameters (codes
        of choices, ``hidden_1`` .. ``hidden_4``; those not given take their start values);
        unknown names and out-of-range codes are an error."""
        unknown = sorted(set(values) - set(_SPEC) - set(HIDDEN_NAMES))
        if unknown:
            raise ConfigError(f"unknown controller parameter(s): {', '.join(unknown)}")
        settings = {k: v for k, v in values.items() if k not in HIDDEN_NAMES}
        if len(settings) < len(values):
            if "hidden_sizes" in settings:
                raise ConfigError("give hidden_sizes or hidden_1 .. hidden_4, not both")
            settings["hidden_sizes"] = hidden_sizes_text(
                [values.get(n, _FMU_SPEC[n].start) for n in HIDDEN_NAMES])
        for name, value in settings.items():
            if _SPEC[name].choices and not isinstance(value, str):
                try:
                    settings[name] = _FMU_SPEC[name].name_of(value)
                except ValueError as exc:
                    raise ConfigError(str(exc)) from None
        return cls(**settings)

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
        if any(s < 1 or s > MAX_LAYER_WIDTH for s in sizes):
            raise ConfigError(f"hidden_sizes = {self.hidden_sizes!r}: each layer width must be "
                              f"in [1, {MAX_LAYER_WIDTH}]")
        if len(sizes) > MAX_HIDDEN_LAYERS:
            raise ConfigError(f"hidden_sizes = {self.hidden_sizes!r}: at most "
                              f"{MAX_HIDDEN_LAYERS} hidden layers")
        return sizes

    @property
    def deep(self) -> bool:
        """Whether the mode uses learned deep features."""
        return mode_info(self.mode).deep

    def gain_mismatch(self) -> float:
        """Largest deviation from the matching conditions for the double integrator.

        With ``phi_dot = p, p_dot = u + Delta`` (``A = [[0, 1], [0, 0]]``, ``B = [0, 1]^T``),
        matching ``A - B Kx = A_m`` and ``B kr = B_m`` needs ``Kx = (wn^2, 2 zeta wn)``
        and ``kr = wn^2``; any mismatch is left to the adaptive element.
        """
        wn2 = self.omega_n ** 2
        return max(abs(self.Kx_phi - wn2), abs(self.Kx_p - 2.0 * self.zeta * self.omega_n),
                   abs(self.kr - wn2))


def hidden_sizes_text(widths: list[int]) -> str:
    """``hidden_sizes`` of the FMU's ``hidden_1`` .. ``hidden_4``: ``[100, 200, 0, 0]`` ->
    ``"100,200"``; a layer after an absent one (0) is an error."""
    for name, width in zip(HIDDEN_NAMES, widths):
        problem = _FMU_SPEC[name].check(width)
        if problem:
            raise ConfigError(problem)
    used = [int(w) for w in widths if w]
    if any(widths[len(used):]):
        raise ConfigError(f"{', '.join(f'{n} = {w}' for n, w in zip(HIDDEN_NAMES, widths))}: "
                          f"a hidden layer follows an absent one (0); give the layers first")
    return ",".join(str(w) for w in used)


def hidden_parameters(hidden_sizes: str) -> dict[str, int]:
    """The FMU's ``hidden_1`` .. ``hidden_4`` of a ``hidden_sizes`` text: ``"100,200"`` ->
    ``{"hidden_1": 100, "hidden_2": 200, "hidden_3": 0, "hidden_4": 0}``."""
    layers = ControllerConfig(hidden_sizes=hidden_sizes).hidden_layers()
    return dict(zip(HIDDEN_NAMES, (*layers, *(0,) * (MAX_HIDDEN_LAYERS - len(layers)))))


#: FMI type of a configuration field by its annotation.
_FMI_TYPES = {"str": "String", "int": "Integer", "float": "Real"}

#: The controller's settings, one per :class:`ControllerConfig` field, in field order: what
#: users type (choices by name, ``hidden_sizes`` as text).
SETTINGS: tuple[Variable, ...] = tuple(
    Variable(f.name, _FMI_TYPES[str(f.type)], "parameter", f.metadata["description"],
             start=f.default, **{k: v for k, v in f.metadata.items() if k != "description"})
    for f in fields(ControllerConfig))


def _fmu_parameter(setting: Variable) -> tuple[Variable, ...]:
    """The FMU parameter(s) of one setting (see the module docstring)."""
    if setting.choices:
        return (replace(setting, type="Integer", start=setting.code_of(setting.start), min=0,
                        max=len(setting.choices) - 1,
                        description=f"{setting.description}. Codes: {setting.choices_text}"),)
    if setting.name == "hidden_sizes":
        return (_hidden(1, _DEFAULT_WIDTHS[0]),)
    return (setting,)


def _hidden(layer: int, start: int) -> Variable:
    return Variable(f"hidden_{layer}", "Integer", "parameter",
                    f"Deep features: width of hidden layer {layer} before the feature layer "
                    f"(0: no such layer, nor any after it)", start=start, min=0, max=MAX_LAYER_WIDTH)


_SPEC = {v.name: v for v in SETTINGS}
_DEFAULT_WIDTHS = ControllerConfig().hidden_layers()

#: The controller's FMU parameters, one per :class:`ControllerConfig` field in field order
#: (``hidden_sizes`` as ``hidden_1``), then ``hidden_2`` .. ``hidden_4``.
PARAMETERS: tuple[Variable, ...] = (
    *(p for s in SETTINGS for p in _fmu_parameter(s)),
    *(_hidden(i, _DEFAULT_WIDTHS[i - 1] if i <= len(_DEFAULT_WIDTHS) else 0)
      for i in range(2, MAX_HIDDEN_LAYERS + 1)),
)

_FMU_SPEC = {v.name: v for v in PARAMETERS}
