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
