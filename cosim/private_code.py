"""Make a built FMU's Python code private to it: every bundled package under one private name.

pythonfmu (pythonfmu3) bundles the FMU script, the project packages and
itself into ``resources/`` under their own names, and at instantiation imports
the script by the name in ``resources/slavemodule.txt``; Python keeps the
first module of a name, so a second build of other sources loaded in the same
process would run the first one's code.  :func:`privatize` rewrites such an FMU
in place:

* every package in ``resources/`` moves into the package ``PRIVATE``
  (:func:`fmu_common.provenance.private_name` of the build's digest), with
  every absolute import of a bundled package, and every string constant that
  is exactly such a module name (e.g. ``python -m`` of a worker), rewritten by
  :func:`rewrite_source` (the other lines stay as they were, so tracebacks
  keep their line numbers);
* ``slavemodule.txt`` names the script inside it, ``PRIVATE.<package>.<script>``;
* pythonfmu reads the file ``resources/<that name>.py``, but does not import it:
  pythonfmu 0.7.0 executes it at each instantiation in the script module's
  namespace to find the slave class, pythonfmu3 0.3.4 matches a ``class``
  line in it.  It becomes :func:`finder_source`, so no instantiation creates
  a class (:func:`fmu_common.fmi2_adapter.class_finder_token`).

At run time :func:`fmu_common.provenance.attach` keeps ``sys.path`` as it was.
"""
from __future__ import annotations

import ast
import io
import os
import re
import tempfile
import tokenize
import zipfile
from pathlib import Path

from fmu_common.errors import SdmracError

RESOURCES = "resources/"
SLAVE_MODULE_FILE = RESOURCES + "slavemodule.txt"


class PrivateCodeError(SdmracError, ValueError):
    """A bundled source cannot be moved under the private package name."""


def rewrite_source(source: str, packages: set[str], private: str, where: str = "<source>") -> str:
    """``source`` with its imports of ``packages`` (top-level names) and the string constants
    naming one of their modules rewritten to ``private.<name>``; relative imports are kept.

    ``import a.b`` without ``as`` (it binds ``a``) is refused: write ``from a import b``.
    """
    tree = ast.parse(source, where)
    tokens = list(tokenize.generate_tokens(io.StringIO(source).readline))
    lines = source.splitlines(keepends=True)
    edits: list[tuple[int, int, int, str]] = []  # (line, start column, end column, text)

    def column(lineno: int, byte_offset: int) -> int:  # ast gives UTF-8 byte offsets
        return len(lines[lineno - 1].encode()[:byte_offset].decode())

    def ours(name: str | None) -> bool:
        return name is not None and name.partition(".")[0] in packages

    in_fstrings = {id(n) for node in ast.walk(tree) if isinstance(node, ast.JoinedStr)
                   for n in ast.walk(node)}
    module_name = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and ours(node.module):
            row, col = _module_token(tokens, node.lineno, column(node.lineno, node.col_offset))
            top = node.module.partition(".")[0]
            edits.append((row, col, col + len(top), f"{private}.{top}"))
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if not ours(alias.name):
                    continue
                if alias.asname is None and "." in alias.name:
                    raise PrivateCodeError(
                        f"{where}:{node.lineno}: 'import {alias.name}' binds "
                        f"{alias.name.partition('.')[0]!r}, which cannot be moved under a private "
                        f"package name; write 'from {alias.name.rpartition('.')[0]} import "
                        f"{alias.name.rpartition('.')[2]}' or add 'as NAME'")
                edits.append((alias.lineno, column(alias.lineno, alias.col_offset),
                              column(alias.end_lineno, alias.end_col_offset),
                              f"{private}.{alias.name} as {alias.asname or alias.name}"))
        elif (isinstance(node, ast.Constant) and isinstance(node.value, str)
              and id(node) not in in_fstrings and ours(node.value)
              and module_name.fullmatch(node.value)):
            if node.end_lineno != node.lineno:
                raise PrivateCodeError(f"{where}:{node.lineno}: the module name {node.value!r} "
                                       f"spans several lines; write it as one string")
            edits.append((node.lineno, column(node.lineno, node.col_offset),
                          column(node.end_lineno, node.end_col_offset),
                          repr(f"{private}.{node.value}")))
    for row, start, end, text in sorted(edits, reverse=True):
        line = lines[row - 1]
        lines[row - 1] = line[:start] + text + line[end:]
    return "".join(lines)


def _module_token(tokens: list[tokenize.TokenInfo], row: int, col: int) -> tuple[int, int]:
    """Where the module name of the ``from`` statement at ``(row, col)`` starts."""
    seen_from = False
    for tok in tokens:
        if tok.start < (row, col):
            continue
        if seen_from and tok.type == tokenize.NAME:
            return tok.start
        seen_from = seen_from or (tok.type == tokenize.NAME and tok.string == "from")
    raise PrivateCodeError(f"no module name after 'from' at line {row}")  # ast parsed it: unreachable


def finder_source(private: str, module: str, class_name: str, fmi_version: int) -> str:
    """The file pythonfmu (2) or pythonfmu3 (3) reads to find the slave class ``class_name``
    of the private module ``module`` (see the module docstring)."""
    head = (f"# Read by pythonfmu{'' if fmi_version == 2 else '3'} at each instantiation to find "
            f"the slave class of the module\n# {module} (slavemodule.txt); not imported.\n")
    if fmi_version == 2:
        return (head + f"from {private}.fmu_common.fmi2_adapter import class_finder_token\n\n"
                f"{class_name} = class_finder_token(globals())\n")
    return head + f"class {class_name}(Fmi3Slave):  # noqa: F821\n    pass\n"


def privatize(fmu: Path, private: str, package: str, script: str, class_name: str,
              fmi_version: int) -> None:
    """Rewrite the pythonfmu(3)-built ``fmu`` in place: its code under ``private`` (module
    docstring); ``package``/``script`` name the script module, ``class_name`` its slave class."""
    with zipfile.ZipFile(fmu) as z:
        entries = [(info, z.read(info)) for info in z.infolist()]
    names = {info.filename for info, _ in entries}
    packages = {name[len(RESOURCES):].partition("/")[0] for name in names
                if name.startswith(RESOURCES) and name.endswith("/__init__.py")
                and name.count("/") == 2}
    # The script's module is in its package's private copy, or directly in the private package
    # when its folder is not bundled (e.g. a benchmark's script beside the project packages).
    module = f"{private}.{package}.{script}" if package in packages else f"{private}.{script}"
    # pythonfmu leaves the script out of its package's copy and puts it beside the packages.
    moved = {f"{RESOURCES}{script}.py": f"{RESOURCES}{module.replace('.', '/')}.py"}
    if f"{RESOURCES}{package}/{script}.py" in names:
        raise PrivateCodeError(f"{fmu.name}: two copies of the script {script}.py")
    added = {
        f"{RESOURCES}{private}/__init__.py":
            f'"""The Python code of the FMU {class_name}, private to its build."""\n'.encode(),
        SLAVE_MODULE_FILE: module.encode(),
        f"{RESOURCES}{module}.py": finder_source(private, module, class_name, fmi_version).encode(),
    }
    with tempfile.TemporaryDirectory(prefix="sdmrac-private-") as tmp:
        rewritten = Path(tmp) / fmu.name
        with zipfile.ZipFile(rewritten, "w", zipfile.ZIP_DEFLATED) as z:
            for info, data in entries:
                inner = info.filename[len(RESOURCES):]
                if info.filename == SLAVE_MODULE_FILE:
                    continue
                if info.filename in moved or (info.filename.startswith(RESOURCES)
                                              and inner.partition("/")[0] in packages):
                    if inner.endswith(".py"):
                        data = rewrite_source(data.decode(), packages, private, inner).encode()
                    info = _renamed(info, moved.get(info.filename, f"{RESOURCES}{private}/{inner}"))
                z.writestr(info, data)
            for name, data in added.items():
                info = zipfile.ZipInfo(name, date_time=entries[0][0].date_time)
                info.external_attr = 0o644 << 16
                info.compress_type = zipfile.ZIP_DEFLATED
                z.writestr(info, data)
        os.replace(rewritten, fmu)


def _renamed(info: zipfile.ZipInfo, name: str) -> zipfile.ZipInfo:
    copy = zipfile.ZipInfo(name, date_time=info.date_time)
    copy.external_attr = info.external_attr
    copy.compress_type = zipfile.ZIP_DEFLATED
    return copy
