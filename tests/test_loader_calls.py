"""The native loader (cosim/native/fmu_loader.c) on calls that crashed, hung or misled a host.

Each case runs in a driver process (``tests/fmi_call_driver.py``), so that a crash or a hang is
a failed test, not a dead test run.  The refusals themselves are rows of docs/fmi-statuses.md
(``tests/test_fmi_statuses.py``); here are the calls that must work, or must leave things as
they were.
"""
from __future__ import annotations

import os
import sys
import zipfile
from pathlib import Path

import pytest

from cosim.native_loader import loader_unavailable
from tests.fmi_call_driver import run_calls

pytestmark = pytest.mark.skipif(loader_unavailable() is not None, reason=str(loader_unavailable()))

H = 0.01


def start(version: int, t0: float = 0.0) -> list:
    return [["instantiate"], ["setup", t0], ["enter", t0], ["exit"]] if version == 2 else \
        [["instantiate"], ["enter", t0], ["exit"]]


def built(fmus, fmus3, version: int) -> dict:
    return fmus if version == 2 else fmus3


def ran(fmu, calls, **kwargs):
    run = run_calls([fmu], calls, **kwargs)
    assert run.ending == "done", (run.ending, run.stderr)
    return run.records


ODD_FOLDERS = ("Flügel äö", "wing#rock", "wing%20rock", "a%2Fb c")


@pytest.mark.parametrize("version", [2, 3])
def test_an_fmu_unpacked_in_a_folder_with_an_odd_name_instantiates_and_steps(fmus, fmus3, tmp_path,
                                                                            version):
    calls, resources = [], []
    for folder in ODD_FOLDERS:
        unpacked = tmp_path / folder
        with zipfile.ZipFile(built(fmus, fmus3, version)["plant"]) as z:
            z.extractall(unpacked)
        resources.append(unpacked / "resources")
        # FMI 2.0: percent-encoded as fmpy does it, and with the authority spelled out
        locations = [f"uri:{resources[-1]}", "file://localhost" + resources[-1].as_uri()[7:]] \
            if version == 2 else [f"{resources[-1]}/", str(resources[-1])]
        for location in locations:
            calls += [["instantiate", {"location": location}], *start(version)[1:], ["step", 0.0, H],
                      ["free"]]
    records = ran(tmp_path / ODD_FOLDERS[0], calls)
    assert all(r["status"] == "ok" for r in records if r["call"] < len(calls) and calls[r["call"]][0] != "free"), \
        [(calls[r["call"]], r["status"], r["messages"]) for r in records if r["status"] not in ("ok", None)]
    tmp = os.environ.get("TMPDIR", "")
    links = Path(tmp if tmp.startswith("/") else "/tmp").glob("sdmrac-fmu-*/resources")
    assert not set(resources) & {link.resolve() for link in links}  # removed at fmi*FreeInstance


@pytest.mark.parametrize("version", [2, 3])
def test_the_last_successful_time_after_a_discard_is_the_fmus_own(fmus, fmus3, version):
    """FMI 2.0 section 4.2.3 and FMI 3.0 fmi3DoStep: the time up to which the FMU computed."""
    refused = [["step", t, H] for t in (5.0, "nan", "inf")] + [["step", 1.0 + 2 * H, "nan"]]
    calls = start(version, 1.0) + [["step", 1.0, H], ["step", 1.0 + H, H]]
    for step in refused:
        calls += [step, ["last_time"]] if version == 2 else [step]
    records = ran(built(fmus, fmus3, version)["plant"], calls)
    after = records[len(start(version, 1.0)) + 2:]
    steps, answers = (after[0::2], after[1::2]) if version == 2 else (after, after)
    assert [r["status"] for r in steps] == ["discard"] * len(refused), steps
    assert [r["out"] for r in answers] == [1.0 + H + H] * len(refused)


def test_fmi3_a_start_time_that_is_not_finite_leaves_the_fmu_instantiated(fmus3):
    bad = ("nan", "inf", "-inf")
    calls = [c for t in bad for c in (["instantiate"], ["enter", t], ["enter", 2.0], ["exit"],
                                      ["step", 2.0, H], ["free"])]
    records = ran(fmus3["plant"], calls)
    assert [r["status"] for r in records] == ["ok", "error", "ok", "ok", "ok", None] * len(bad), records
    assert all("is not finite" in r["messages"][0][1] for r in records[1::6])


@pytest.mark.parametrize("version", [2, 3])
def test_a_refused_deserialization_keeps_the_hosts_state(fmus, fmus3, version):
    calls = start(version) + [["get_state", "live"], ["serialize", "live"], ["step", 0.0, H],
                              ["blob", "short", "truncated", "live"], ["deserialize", "short", "live"],
                              ["blob", "junk", "garbage", "live"], ["deserialize", "junk", "live"],
                              ["set_state", "live"], ["step", 0.0, H]]
    records = ran(built(fmus, fmus3, version)["plant"], calls)
    n = len(start(version))
    for refused in (records[n + 4], records[n + 6]):
        assert refused["status"] == "error" and refused["out"] == {"kept": True}, refused
    assert [r["status"] for r in records[n + 7:]] == ["ok", "ok"]  # the state still restores


@pytest.mark.parametrize("version", [2, 3])
def test_a_missing_package_is_an_error_that_names_it_and_the_interpreter(fmus, fmus3, version):
    """Issue 26: OMSimulator ended the process on pythonfmu's Fatal; pythonfmu3 hung."""
    records = ran(built(fmus, fmus3, version)["controller"], [["instantiate"], ["instantiate"]],
                  hide=["scipy"])
    for record in records:
        assert record["status"] == "NULL"
        assert [m[0] for m in record["messages"]] == ["error"]
        text = record["messages"][0][1]
        for part in ("No module named 'scipy'", sys.executable, "SDMRAC_FMU_PYTHON", "Install scipy"):
            assert part in text, text


@pytest.mark.parametrize("version", [2, 3])
def test_strings_that_are_not_utf8_are_refused_and_the_host_lives_on(fmus, fmus3, version):
    records = ran(built(fmus, fmus3, version)["plant"],
                  start(version) + [["set", "String", [9999], [{"hex": "ff"}]], ["gc"],
                                    ["step", 0.0, H], ["gc"]])
    n = len(start(version))
    assert records[n]["status"] == "error"
    assert [r["status"] for r in records[n + 1:]] == [None, "ok", None]
