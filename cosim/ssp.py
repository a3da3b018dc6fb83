"""SSP 1.0 archives of the closed loop: export for other tools, and a hardened loader.

An archive (``.ssp``, a zip) holds ``SystemStructure.ssd`` and the three
FMUs under ``resources/``.  The SSD declares, per component, an
``ssd:Connector`` for every input and output and for every bound parameter
(libcosim and ecos refuse connections to undeclared connectors), the
connections, and the parameter values as inline ``ssd:ParameterBindings``.
The ``ssd:DefaultExperiment`` carries start and stop time and the OSP
``FixedStepAlgorithm`` annotation with the step size: libcosim reads its step
size only from there and crashes (segfault) on an SSD without it when no
step size is passed.  OMSimulator ignores that one and takes its master and
step from its own ``org.openmodelica`` annotation on the ``ssd:System``
(``oms:SimulationInformation/oms:FixedStepMaster``, the ``oms-ma`` master);
both are written.  libcosim and OMSimulator look the elements up by their
literal prefixes, so exactly ``ssd:``, ``ssc:``, ``ssv:``, ``osp:`` and
``oms:`` are written.  Every name in the SSD (system, components, connectors)
is an identifier, :data:`IDENTIFIER`: OMSimulator refuses others and aborts.

Parameter values are given as users give them (choices by name,
``hidden_sizes`` as text) and written as each FMU declares them
(:func:`cosim.names.fmu_values`): a choice as its Integer code, so the
binding carries the FMU's type and every host applies it.

Every component's ``ssv:ParameterSet`` is named :data:`PARAMETER_SET`:
libcosim applies each component's first binding by default, but ecos applies
only the sets named in ``init(parameter_set=...)`` / ``--parameterSet``, one
name for all components, so the shared name makes one switch apply them all.

The components are written in :data:`cosim.system.FMU_ORDER` (command,
controller, plant); :func:`load_ssp` returns them in document order, which
this project's master takes as its stepping order.

Loading treats the archive as untrusted: it is unpacked with
:func:`cosim.archive.safe_extract`, the SSD is parsed with ``defusedxml``
with DTDs, entity declarations and external references forbidden (the
standard library's expat expands internal entities, the "billion laughs"
attack, and an SSD never needs a DTD), its size is capped, and component
sources must be relative paths to files inside the archive.  SSP features
this loader does not implement (nested systems, external ``.ssv`` files,
parameter mappings, connection transformations, system-level connectors)
are refused instead of being ignored.
"""
from __future__ import annotations

import atexit
import io
import re
import shutil
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any, Mapping
from xml.etree.ElementTree import Element, ParseError, SubElement, register_namespace, tostring

import defusedxml
import defusedxml.ElementTree as SafeET
from fmpy import read_model_description

from fmu_common.errors import SdmracError
from fmu_common.scenarios import Scenario

from .archive import safe_extract
from .names import fmu_values
from .results import atomic_write_bytes
from .system import CONNECTIONS, FMU_ORDER, loop_parameters

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
    "oms": "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd",
}
for _prefix, _uri in NS.items():
    register_namespace(_prefix, _uri)

#: Name of every component's parameter set (ecos applies sets by name; see the module docstring).
PARAMETER_SET = "sdmrac"
SSD_NAME = "SystemStructure.ssd"
#: Refuse SSD files larger than this; the project's SSDs are about 20 kB.
MAX_SSD_BYTES = 16 * 1024 ** 2
_FMU_TYPE = "application/x-fmu-sharedlibrary"
_VALUE_TYPES = ("Real", "Integer", "Boolean", "String")
_VALUE_TAGS = {f"{{{NS['ssv']}}}{t}" for t in _VALUE_TYPES}
#: What a name in an exported SSD must match (OMSimulator's rule for its names).
IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
IDENTIFIER_RULE = "a letter followed by letters, digits or underscores ([A-Za-z][A-Za-z0-9_]*)"


def default_name(scenario: Scenario) -> str:
    """The system name of an exported loop of ``scenario``: ``sdmrac_paper``."""
    return f"sdmrac_{scenario.name}"


def name_problem(name: str) -> str | None:
    """Why ``name`` cannot name something in an exported SSD, or ``None``."""
    if IDENTIFIER.fullmatch(name):
        return None
    return f"{name!r} is not a valid SSP name: it must be {IDENTIFIER_RULE}"


class SspError(SdmracError, ValueError):
    """The SSP archive is malformed, unsafe or uses a feature that is not supported."""


@dataclass(frozen=True)
class Experiment:
    """The SSD's ``DefaultExperiment``: times and the fixed communication step [s]."""

    start_time: float
    stop_time: float | None
    step_size: float | None


def _q(prefixed: str) -> str:
    prefix, _, local = prefixed.partition(":")
    return f"{{{NS[prefix]}}}{local}"


def _xml_value(type_: str, value: Any) -> str:
    if type_ == "Real":
        return repr(float(value))  # shortest text that reads back to the same double
    if type_ == "Integer":
        return str(int(value))
    if type_ == "Boolean":
        return "true" if value else "false"
    return str(value)


# --------------------------------------------------------------------------- export
def export_ssp(path: str | Path, mode: str, scenario: Scenario,
               controller_params: Mapping[str, Any], plant_params: Mapping[str, Any],
               fmus: Mapping[str, str | Path], step_size: float,
               stop_time: float | None = None, name: str | None = None) -> Path:
    """Write the closed loop of ``scenario`` with controller ``mode`` as an SSP archive.

    ``controller_params`` and ``plant_params`` are extra parameter values by
    variable name (as for :func:`cosim.system.closed_loop`); ``fmus`` maps the
    roles ``command``, ``controller`` and ``plant`` to FMU files;
    ``stop_time`` defaults to the scenario's horizon; ``name`` (the system's, default
    :func:`default_name`) must be an identifier (:func:`name_problem`).  The archive is
    written atomically; returns its path.
    """
    name = default_name(scenario) if name is None else name
    problem = name_problem(name)
    if problem:
        raise SspError(problem)
    if not (step_size > 0):
        raise SspError(f"step size {step_size!r} must be a positive number")
    missing = [role for role in FMU_ORDER if role not in fmus]
    if missing:
        raise SspError(f"no FMU given for {', '.join(missing)}")
    paths = {role: Path(fmus[role]) for role in FMU_ORDER}
    for role, fmu in paths.items():
        if not fmu.is_file():
            raise SspError(f"FMU of {role} not found: {fmu}")
    parameters = loop_parameters(scenario, {"mode": mode, **controller_params}, plant_params)
    stop = scenario.stop_time if stop_time is None else stop_time
    ssd = _ssd(paths, parameters, start=0.0, stop=stop, step=step_size, name=name)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(SSD_NAME, ssd)
        for fmu in paths.values():
            zf.write(fmu, f"resources/{fmu.name}")
    return atomic_write_bytes(path, buf.getvalue())


def _ssd(paths: Mapping[str, Path], parameters: Mapping[str, Mapping[str, Any]], start: float,
         stop: float, step: float, name: str) -> bytes:
    """The ``SystemStructure.ssd`` document of the loop."""
    root = Element(_q("ssd:SystemStructureDescription"), version="1.0", name=name)
    system = SubElement(root, _q("ssd:System"), name=name)
    elements = SubElement(system, _q("ssd:Elements"))
    for role, fmu in paths.items():
        md = read_model_description(str(fmu))
        variables = {v.name: v for v in md.modelVariables}
        comp = SubElement(elements, _q("ssd:Component"), name=role, type=_FMU_TYPE,
                          source=f"resources/{fmu.name}")
        connectors = SubElement(comp, _q("ssd:Connectors"))
        try:
            values = fmu_values(parameters.get(role, {}), {n: v.type for n, v in variables.items()})
        except ValueError as exc:
            raise SspError(f"{role}: {exc}") from None
        for v in md.modelVariables:
            if v.causality in ("input", "output") or v.name in values:
                SubElement(SubElement(connectors, _q("ssd:Connector"), name=v.name, kind=v.causality),
                           _q(f"ssc:{v.type}"))
        unknown = sorted(set(values) - set(variables))
        if unknown:
            raise SspError(f"{role} ({fmu.name}) has no variable(s) {', '.join(unknown)}")
        if values:
            binding = SubElement(SubElement(comp, _q("ssd:ParameterBindings")), _q("ssd:ParameterBinding"))
            pset = SubElement(SubElement(binding, _q("ssd:ParameterValues")), _q("ssv:ParameterSet"),
                              version="1.0", name=PARAMETER_SET)
            plist = SubElement(pset, _q("ssv:Parameters"))
            for var, value in values.items():
                type_ = variables[var].type
                if type_ not in _VALUE_TYPES:
                    raise SspError(f"{role}.{var}: {type_} parameters cannot be exported")
                try:
                    text = _xml_value(type_, value)
                except (TypeError, ValueError):
                    raise SspError(f"{role}.{var} = {value!r} is not a valid {type_}") from None
                SubElement(SubElement(plist, _q("ssv:Parameter"), name=var), _q(f"ssv:{type_}"),
                           value=text)
    connections = SubElement(system, _q("ssd:Connections"))
    for src, dst in CONNECTIONS:
        (se, sc), (ee, ec) = src.split(".", 1), dst.split(".", 1)
        SubElement(connections, _q("ssd:Connection"), startElement=se, startConnector=sc,
                   endElement=ee, endConnector=ec)
    oms = SubElement(SubElement(system, _q("ssd:Annotations")), _q("ssc:Annotation"),
                     type="org.openmodelica")
    SubElement(SubElement(SubElement(oms, _q("oms:Annotations")), _q("oms:SimulationInformation")),
               _q("oms:FixedStepMaster"), description="oms-ma", stepSize=repr(float(step)))
    for el in root.iter():
        problem = name_problem(el.get("name")) if el.get("name") is not None else None
        if problem:
            raise SspError(f"{_local(el.tag)} {problem}")
    experiment = SubElement(root, _q("ssd:DefaultExperiment"), startTime=repr(float(start)),
                            stopTime=repr(float(stop)))
    annotation = SubElement(SubElement(experiment, _q("ssd:Annotations")), _q("ssc:Annotation"),
                            type="com.opensimulationplatform")
    SubElement(SubElement(annotation, _q("osp:Algorithm")), _q("osp:FixedStepAlgorithm"),
               baseStepSize=repr(float(step)))
    return tostring(root, encoding="UTF-8", xml_declaration=True)


# --------------------------------------------------------------------------- load
def load_ssp(path: str | Path, extract_to: str | Path | None = None
             ) -> tuple[dict[str, Path], list[tuple[str, str]], dict[str, dict[str, Any]], Experiment]:
    """Read an SSP archive: ``(fmus, connections, parameters, default_experiment)``.

    ``fmus`` maps component names to the unpacked FMU files (in document
    order), ``connections`` are ``("element.connector", "element.connector")``
    pairs and ``parameters`` the values of the inline parameter bindings per
    component, later bindings overriding earlier ones -- ready for
    :class:`cosim.master.CoSimulation`.  The archive is unpacked into
    ``extract_to``, by default a temporary folder removed when the process
    exits.
    """
    path = Path(path)
    if not path.is_file():
        raise SspError(f"SSP file not found: {path}")
    if extract_to is None:
        target = Path(tempfile.mkdtemp(prefix="sdmrac-ssp-"))
        atexit.register(shutil.rmtree, target, True)
    else:
        target = Path(extract_to)
    target = safe_extract(path, target)
    root = _parse(target / SSD_NAME, path)
    if root.tag != _q("ssd:SystemStructureDescription"):
        raise SspError(f"{path}: {SSD_NAME} is not an SSP 1.0 system structure description")
    system = _one(root, "ssd:System", path)
    if system.find("ssd:Connectors", NS) is not None:
        raise SspError(f"{path}: system-level connectors are not supported")
    fmus: dict[str, Path] = {}
    parameters: dict[str, dict[str, Any]] = {}
    for comp in _one(system, "ssd:Elements", path):
        if comp.tag != _q("ssd:Component"):
            raise SspError(f"{path}: element {_local(comp.tag)} is not supported (only ssd:Component)")
        name = _attr(comp, "name", path)
        if name in fmus:
            raise SspError(f"{path}: component name {name!r} is used twice")
        if comp.get("type", _FMU_TYPE) != _FMU_TYPE:
            raise SspError(f"{path}: component {name!r} has type {comp.get('type')!r}, not an FMU")
        fmus[name] = _source(target, _attr(comp, "source", path), name, path)
        parameters[name] = _bindings(comp, name, path)
    connections = []
    for conn in system.findall("ssd:Connections/ssd:Connection", NS):
        if any(child.tag != _q("ssc:Annotations") for child in conn):
            raise SspError(f"{path}: connection transformations are not supported")
        ends = [_attr(conn, a, path)
                for a in ("startElement", "startConnector", "endElement", "endConnector")]
        connections.append((f"{ends[0]}.{ends[1]}", f"{ends[2]}.{ends[3]}"))
    return fmus, connections, parameters, _experiment(root, path)


def _parse(ssd: Path, archive: Path) -> Element:
    if not ssd.is_file():
        raise SspError(f"{archive}: no {SSD_NAME} at the top of the archive")
    if ssd.stat().st_size > MAX_SSD_BYTES:
        raise SspError(f"{archive}: {SSD_NAME} is larger than {MAX_SSD_BYTES} bytes")
    try:
        return SafeET.parse(str(ssd), forbid_dtd=True).getroot()
    except defusedxml.DefusedXmlException as exc:
        raise SspError(f"{archive}: {SSD_NAME} refused: {exc}") from None
    except ParseError as exc:
        raise SspError(f"{archive}: {SSD_NAME} is not well-formed XML ({exc})") from None


def _local(tag: str) -> str:
    return tag.rpartition("}")[2]


def _one(parent: Element, prefixed: str, archive: Path) -> Element:
    found = parent.find(prefixed, NS)
    if found is None:
        raise SspError(f"{archive}: {SSD_NAME} has no {prefixed}")
    return found


def _attr(el: Element, name: str, archive: Path) -> str:
    value = el.get(name)
    if not value:
        raise SspError(f"{archive}: {_local(el.tag)} without the attribute {name!r}")
    return value


def _source(root: Path, source: str, component: str, archive: Path) -> Path:
    """The FMU file of a component: a relative path inside the unpacked archive."""
    rel = PurePosixPath(source)
    if ":" in source or rel.is_absolute() or ".." in rel.parts:
        raise SspError(f"{archive}: component {component!r}: source {source!r} must be a relative "
                       f"path inside the archive")
    fmu = (root / rel).resolve()
    if root.resolve() not in fmu.parents or not fmu.is_file():
        raise SspError(f"{archive}: component {component!r}: {source!r} is not a file in the archive")
    return fmu


def _bindings(comp: Element, component: str, archive: Path) -> dict[str, Any]:
    values: dict[str, Any] = {}
    for binding in comp.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        if binding.get("source"):
            raise SspError(f"{archive}: component {component!r}: external parameter files "
                           f"(source={binding.get('source')!r}) are not supported")
        if binding.get("prefix") or binding.find("ssd:ParameterMapping", NS) is not None:
            raise SspError(f"{archive}: component {component!r}: parameter prefixes and mappings "
                           f"are not supported")
        for par in binding.findall("ssd:ParameterValues/ssv:ParameterSet/ssv:Parameters/ssv:Parameter", NS):
            name = _attr(par, "name", archive)
            typed = [c for c in par if c.tag in _VALUE_TAGS]
            if len(typed) != 1 or typed[0].get("value") is None:
                raise SspError(f"{archive}: parameter {component}.{name} needs one value element "
                               f"ssv:{', ssv:'.join(_VALUE_TYPES)} with a 'value' attribute")
            values[name] = _value(_local(typed[0].tag), typed[0].get("value"),
                                  f"{component}.{name}", archive)
    return values


def _value(type_: str, text: str, ref: str, archive: Path) -> Any:
    try:
        if type_ == "Real":
            return float(text)
        if type_ == "Integer":
            return int(text)
    except ValueError:
        raise SspError(f"{archive}: parameter {ref}: {text!r} is not a valid {type_}") from None
    if type_ == "Boolean":
        if text not in ("true", "false", "1", "0"):
            raise SspError(f"{archive}: parameter {ref}: {text!r} is not a valid Boolean")
        return text in ("true", "1")
    return text


def _experiment(root: Element, archive: Path) -> Experiment:
    exp = root.find("ssd:DefaultExperiment", NS)
    if exp is None:
        return Experiment(0.0, None, None)
    algo = exp.find("ssd:Annotations/ssc:Annotation/osp:Algorithm/osp:FixedStepAlgorithm", NS)
    try:
        return Experiment(float(exp.get("startTime", "0")),
                          float(exp.get("stopTime")) if exp.get("stopTime") else None,
                          float(algo.get("baseStepSize")) if algo is not None else None)
    except (TypeError, ValueError):
        raise SspError(f"{archive}: DefaultExperiment has an invalid time or step size") from None
