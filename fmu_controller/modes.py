"""The controller's modes and fixed bases: one table each, from which every list of modes is derived.

A new mode is a row of :data:`MODE_TABLE` (and its code path in
:mod:`fmu_controller.controller`); the FMU's ``mode`` parameter, the CLI's
choices, the experiments' seed rules, the comparison's contenders, the
benchmarks and the tests take their lists from here.

Columns of a mode:

* ``adaptive``: it has an adaptive element ``u_ad = W^T Phi(x)`` with the
  Lyapunov law (``baseline`` has none: ``u_ad = 0``);
* ``deep``: its features ``Phi`` are a network trained between steps on the
  data buffer (otherwise a fixed basis, chosen by the ``basis`` parameter);
* ``bayesian``: the network is Bayesian, with ``mc_samples`` feature draws
  per step and the spread of ``W^T Phi_i`` as the confidence band;
* ``random``: the seed changes the run (network initialisation, feature
  draws); a mode that is not random runs once per plant condition.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Mode:
    """One controller mode (see the module docstring for the columns)."""

    name: str
    label: str
    summary: str
    adaptive: bool
    deep: bool
    bayesian: bool
    random: bool

    @property
    def uses_basis(self) -> bool:
        """Whether the ``basis`` parameter chooses its features (adaptive, not deep)."""
        return self.adaptive and not self.deep


@dataclass(frozen=True)
class Basis:
    """A fixed basis of the modes that use one."""

    name: str
    label: str
    summary: str


MODE_TABLE: tuple[Mode, ...] = (
    Mode("baseline", "baseline", "linear baseline, u_ad = 0",
         adaptive=False, deep=False, bayesian=False, random=False),
    Mode("mrac", "MRAC", "classic MRAC on a fixed basis",
         adaptive=True, deep=False, bayesian=False, random=False),
    Mode("dmrac", "DMRAC", "deep features",
         adaptive=True, deep=True, bayesian=False, random=True),
    Mode("sdmrac", "S-DMRAC", "Bayesian deep features",
         adaptive=True, deep=True, bayesian=True, random=True),
)

BASIS_TABLE: tuple[Basis, ...] = (
    Basis("wing_rock", "oracle basis", "the oracle regressor [1, phi, p, |phi|p, |p|p, phi^3]"),
    Basis("rbf", "RBF basis", "a Gaussian grid plus bias"),
)

MODES: tuple[str, ...] = tuple(m.name for m in MODE_TABLE)
BASES: tuple[str, ...] = tuple(b.name for b in BASIS_TABLE)
DEEP_MODES: tuple[str, ...] = tuple(m.name for m in MODE_TABLE if m.deep)
ADAPTIVE_MODES: tuple[str, ...] = tuple(m.name for m in MODE_TABLE if m.adaptive)
DETERMINISTIC_MODES: tuple[str, ...] = tuple(m.name for m in MODE_TABLE if not m.random)
DEFAULT_BASIS = BASES[0]

_BY_NAME = {m.name: m for m in MODE_TABLE}
_BASIS_BY_NAME = {b.name: b for b in BASIS_TABLE}


def mode_info(name: str) -> Mode:
    """The row of mode ``name``; ``KeyError`` naming the known modes for an unknown one."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise KeyError(f"unknown mode {name!r}; known: {', '.join(MODES)}") from None


def mode_label(name: str, basis: str = DEFAULT_BASIS) -> str:
    """A mode's label for tables and figures, with its basis for the modes that use one."""
    mode = mode_info(name)
    if mode.uses_basis:
        return f"{mode.label} ({_BASIS_BY_NAME[basis].label})"
    return mode.label


def modes_description() -> str:
    """``"baseline (linear baseline, u_ad = 0), mrac (...), ..."``: the modes for help texts."""
    return ", ".join(f"{m.name} ({m.summary})" for m in MODE_TABLE)


def bases_description() -> str:
    """The fixed bases for help texts."""
    return " or ".join(f"{b.name} ({b.summary})" for b in BASIS_TABLE)
