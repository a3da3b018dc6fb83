"""The committed outputs in docs/ were written by the FMUs of the sources in this tree.

``sdmrac paper`` and ``sdmrac compare`` head every Markdown table they write
with the digest of the FMU sources that ran (:func:`cosim.build.written_by`);
a change to ``fmu_plant/``, ``fmu_controller/`` or ``fmu_common/`` makes the
committed copy stale until the command is run again.
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from cosim.build import sources_digest, written_by

DOCS = Path(__file__).resolve().parent.parent / "docs"
OUTPUTS = {  # committed folder -> (command that writes it, its Markdown files)
    "paper": ("sdmrac paper", ("metrics.md", "verdicts.md")),
    "compare": ("sdmrac compare", ("tuning.md", "heldout.md", "actuators.md", "claims.md")),
}
STAMP = re.compile(r"<!-- written by `(?P<command>[^`]+)` with the FMUs of sources "
                   r"(?P<digest>[0-9a-f]{12}); regenerate, do not edit -->")


def test_the_stamp_names_the_command_and_the_current_sources():
    match = STAMP.fullmatch(written_by("sdmrac paper"))
    assert match and match["command"] == "sdmrac paper" and match["digest"] == sources_digest()


@pytest.mark.parametrize("folder", list(OUTPUTS))
def test_committed_outputs_are_those_of_the_current_sources(folder):
    command, files = OUTPUTS[folder]
    for name in files:
        path = DOCS / folder / name
        first = path.read_text().splitlines()[0]
        match = STAMP.fullmatch(first)
        assert match, f"{path.name}: no stamp on its first line (written by hand?)"
        assert match["command"] == command, path.name
        assert match["digest"] == sources_digest(), (
            f"docs/{folder}/{name} was written by the FMUs of sources {match['digest']}, the "
            f"sources are now {sources_digest()}: regenerate it with `{command} --out docs/{folder}`")


def test_the_digest_covers_the_c_kernels_sources(tmp_path):
    """A change to a kernel's ``.c`` or ``.h`` changes results, so it changes the digest that
    committed results record; compiled caches do not."""
    from fmu_common.provenance import package_digest

    (tmp_path / "native").mkdir()
    (tmp_path / "core.py").write_text("x = 1\n")
    (tmp_path / "native" / "kernel.c").write_text("int f(void) { return 1; }\n")
    (tmp_path / "native" / "kernel.h").write_text("int f(void);\n")
    before = package_digest(tmp_path)
    (tmp_path / "__pycache__").mkdir()
    (tmp_path / "__pycache__" / "core.cpython-311.pyc").write_bytes(b"\0")
    (tmp_path / "native" / "libkernel.so").write_bytes(b"\0")
    assert package_digest(tmp_path) == before
    for name in ("native/kernel.c", "native/kernel.h", "core.py"):
        path = tmp_path / name
        text = path.read_text()
        path.write_text(text + "/* changed */\n" if name.endswith((".c", ".h")) else text + "y = 2\n")
        assert package_digest(tmp_path) != before, name
        path.write_text(text)
        assert package_digest(tmp_path) == before
