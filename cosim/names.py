"""Parameter names a user types for the loop's FMUs, checked with a "did you mean" for typos.

The names come from the FMUs' own variable lists (:data:`fmu_controller.config.PARAMETERS`
and the plant's parameters), so the command line, the experiment specs and the FMUs agree.
"""
from __future__ import annotations

import difflib
from typing import Iterable, Mapping

from fmu_common.variables import Variable
from fmu_controller.config import PARAMETERS
from fmu_plant.plant_behaviour import VARIABLES as _PLANT_VARIABLES

#: The controller's parameters by name.
CONTROLLER_PARAMETERS: Mapping[str, Variable] = {v.name: v for v in PARAMETERS}
#: The plant's parameters by name.
PLANT_PARAMETERS: Mapping[str, Variable] = {v.name: v for v in _PLANT_VARIABLES
                                            if v.causality == "parameter"}


def did_you_mean(name: str, known: Iterable[str]) -> str:
    """``" (did you mean 'Gamma'?)"`` for the closest known name (difflib ratio >= 0.6), else ``""``.

    Case is ignored when matching, so ``gamma`` suggests ``Gamma``.
    """
    by_lower = {k.lower(): k for k in known}
    close = difflib.get_close_matches(name.lower(), by_lower, n=1)
    return f" (did you mean {by_lower[close[0]]!r}?)" if close else ""


def unknown_names(where: str, names: Iterable[str], known: Iterable[str]) -> str | None:
    """A one-line message naming the unknown ``names`` with suggestions, or ``None`` if all are known.

    ``"unknown controller parameter(s): Gama (did you mean 'Gamma'?)"``
    """
    known = list(known)
    unknown = sorted(set(names) - set(known))
    if not unknown:
        return None
    return f"unknown {where} parameter(s): " + ", ".join(n + did_you_mean(n, known) for n in unknown)
