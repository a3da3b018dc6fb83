"""Opening untrusted FMU and SSP archives.

``zipfile.extractall`` already drops ``..`` and absolute parts of member
names, but silently; :func:`safe_extract` refuses such archives outright,
refuses symbolic links and oversize contents, and never writes outside the
target folder.  :func:`read_model_description` checks an FMU's
``modelDescription.xml`` with defusedxml (no DTD, no entity expansion, so no
"billion laughs" and no external entities) before fmpy parses it.
"""
from __future__ import annotations

import stat
import zipfile
from pathlib import Path, PurePosixPath

import defusedxml
import defusedxml.ElementTree as SafeET
import fmpy

from fmu_common.errors import SdmracError

#: Refuse archives that would unpack to more than this many bytes.
MAX_UNPACKED_BYTES = 2 * 1024 ** 3


class ArchiveError(SdmracError, ValueError):
    """The archive is not a valid zip file or contains an unsafe member."""


def safe_extract(archive: str | Path, target: str | Path) -> Path:
    """Extract ``archive`` into ``target`` after checking every member name; returns ``target``."""
    archive = Path(archive)
    target = Path(target).resolve()
    try:
        zf = zipfile.ZipFile(archive)
    except (zipfile.BadZipFile, OSError) as exc:
        raise ArchiveError(f"{archive}: not a readable zip archive ({exc})") from None
    with zf:
        total = 0
        for info in zf.infolist():
            name = info.filename
            parts = PurePosixPath(name.replace("\\", "/")).parts
            if (name.startswith(("/", "\\")) or ".." in parts or (parts and ":" in parts[0])):
                raise ArchiveError(f"{archive}: unsafe member name {name!r} (absolute or '..')")
            if stat.S_ISLNK(info.external_attr >> 16):
                raise ArchiveError(f"{archive}: member {name!r} is a symbolic link")
            dest = (target / name).resolve()
            if dest != target and target not in dest.parents:
                raise ArchiveError(f"{archive}: member {name!r} would be written outside {target}")
            total += info.file_size
            if total > MAX_UNPACKED_BYTES:
                raise ArchiveError(f"{archive}: unpacks to more than {MAX_UNPACKED_BYTES} bytes")
        target.mkdir(parents=True, exist_ok=True)
        zf.extractall(target)
    return target


def check_xml(data: bytes, what: str) -> None:
    """Refuse XML with a DTD or entity declarations; raise :class:`ArchiveError` naming ``what``."""
    try:
        SafeET.fromstring(data, forbid_dtd=True, forbid_entities=True, forbid_external=True)
    except defusedxml.DefusedXmlException as exc:
        raise ArchiveError(f"{what}: refused unsafe XML ({type(exc).__name__})") from None
    except SafeET.ParseError as exc:
        raise ArchiveError(f"{what}: not well-formed XML ({exc})") from None


def read_model_description(path: str | Path):
    """fmpy's model description of the FMU at ``path``, after the XML safety check."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as zf:
            data = zf.read("modelDescription.xml")
    except KeyError:
        raise ArchiveError(f"{path}: not an FMU (no modelDescription.xml)") from None
    except (zipfile.BadZipFile, OSError) as exc:
        raise ArchiveError(f"{path}: not a readable FMU archive ({exc})") from None
    check_xml(data, f"{path}: modelDescription.xml")
    try:
        return fmpy.read_model_description(str(path))
    except Exception as exc:  # noqa: BLE001 - fmpy raises plain Exception for invalid descriptions
        raise ArchiveError(f"{path}: invalid modelDescription.xml ({exc})") from None
