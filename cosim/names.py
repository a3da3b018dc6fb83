"""Parameter names a user types for the loop's FMUs, checked with a "did you mean" for typos,
and their translation into the values an FMU build takes.

The names come from the FMUs' own variable lists (:data:`fmu_controller.config.SETTINGS`
and the plant's parameters), so the command line, the experiment specs and the FMUs agree.
Users give choices by name (``mode = "mrac"``) and ``hidden_sizes`` as text;
:func:`fmu_values` turns them into what an FMU declares: Integer codes and
``hidden_1`` .. ``hidden_4`` for this build, the names and the text for an older
build whose modelDescription declares Strings.
"""
from __future__ import annotations

import difflib
from typing import Any, Iterable, Mapping

from fmu_command.command_behaviour import SCENARIO
from fmu_common.variables import Variable
from fmu_controller.config import HIDDEN_NAMES, PARAMETERS, SETTINGS, hidden_parameters
from fmu_plant.plant_behaviour import VARIABLES as _PLANT_VARIABLES

#: The controller's settings by name (choices by name, ``hidden_sizes`` as text).
CONTROLLER_PARAMETERS: Mapping[str, Variable] = {v.name: v for v in SETTINGS}
#: The choice parameters of the loop's FMUs (Integer codes) by name (unique across the FMUs).
CHOICES: Mapping[str, Variable] = {v.name: v for v in (*PARAMETERS, SCENARIO) if v.choices}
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


def fmu_values(values: Mapping[str, Any], declared: Mapping[str, str]) -> dict[str, Any]:
    """``values`` of one FMU as users give them, as that FMU takes them: ``declared`` is
    ``{name: type}`` from its modelDescription.  A choice given by name becomes its code where
    the FMU declares it as a number (Integer, Int32, Enumeration); ``hidden_sizes`` becomes
    ``hidden_1`` .. ``hidden_4`` where the FMU has those.  ``ValueError`` for an unknown
    name of a choice (listing the choices) or a bad ``hidden_sizes``; other values pass."""
    out: dict[str, Any] = {}
    for name, value in values.items():
        choice = CHOICES.get(name)
        if name == "hidden_sizes" and name not in declared and HIDDEN_NAMES[0] in declared:
            out.update(hidden_parameters(str(value)))
        elif choice is not None and isinstance(value, str) and declared.get(name, "String") != "String":
            out[name] = choice.code_of(value)
        else:
            out[name] = value
    return out
