"""Bad inputs, bad parameters and odd step sizes never crash the host or corrupt a run."""
from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim.archive import ArchiveError, read_model_description, safe_extract
from cosim.master import CoSimulation
from cosim.results import read_csv
from fmu_common.scenarios import get_scenario
from fmu_controller.config import ConfigError, ControllerConfig
from fmu_controller.controller import build_controller
from fmu_plant import wing_rock
from tests.fmi_driver import INIT_ERROR, REFUSED, Driven

PAPER = get_scenario("paper")


def _loop(fmus, params, name=""):
    ctrl = Driven(fmus["controller"], f"c{name}", params)
    plant = Driven(fmus["plant"], f"p{name}", {"phi0": PAPER.x0[0], "p0": PAPER.x0[1]})
    return ctrl, plant


def _gs_step(ctrl, plant, t, h):
    phi, p = plant.get("phi", "p")
    ctrl.set(phi=phi, p=p, r=PAPER.command(t))
    u = ctrl.get("delta_a")[0]
    plant.set(delta_a=u)
    assert ctrl.try_step(t, h) == "ok" and plant.try_step(t, h) == "ok"
    return phi, p, u


# ---------------------------------------------------------------- inputs
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e9])
@pytest.mark.parametrize("variable", ["phi", "p", "r"])
def test_bad_controller_input_is_discarded_and_leaves_the_state_untouched(fmus, variable, bad):
    ctrl, plant = _loop(fmus, {"mode": "mrac"})
    ref_c, ref_p = _loop(fmus, {"mode": "mrac"}, "ref")
    h = 0.01
    for k in range(300):
        _gs_step(ctrl, plant, k * h, h)
        _gs_step(ref_c, ref_p, k * h, h)
    held = ctrl.get("delta_a", "u_ad", "W_norm")
    ctrl.set(**{variable: bad})
    assert ctrl.get("delta_a", "u_ad", "W_norm") == held  # outputs held, finite
    assert ctrl.try_step(300 * h, h) == "discard"
    status, category, text = ctrl.messages[-1]
    assert status == "discard" and category == "logStatusDiscard"
    assert f"input {variable} = {bad!r}" in text
    for k in range(300, 600):  # the retried step and the rest behave as if nothing happened
        a = _gs_step(ctrl, plant, k * h, h)
        b = _gs_step(ref_c, ref_p, k * h, h)
        assert a == b
    for f in (ctrl, plant, ref_c, ref_p):
        f.close()


@pytest.mark.parametrize("bad", [math.nan, math.inf, -1e300])
def test_bad_plant_input_is_discarded_and_leaves_the_state_untouched(fmus, bad):
    plant = Driven(fmus["plant"], "p")
    before = plant.get("phi", "p", "Delta")
    plant.set(delta_a=bad)
    assert plant.try_step(0.0, 0.01) == "discard"
    assert "delta_a" in plant.messages[-1][2]
    assert plant.get("phi", "p", "Delta") == before
    plant.set(delta_a=0.5)
    assert plant.try_step(0.0, 0.01) == "ok"
    plant.close()


def test_plant_refuses_to_leave_its_validity_bound(fmus):
    plant = Driven(fmus["plant"], "p")
    plant.set(delta_a=1e5)
    statuses = [plant.try_step(k * 0.01, 0.01) for k in range(10)]
    assert "discard" in statuses
    phi, p = plant.get("phi", "p")
    assert abs(phi) <= wing_rock.PHI_LIMIT and abs(p) <= wing_rock.P_LIMIT
    assert any("validity bound" in m[2] for m in plant.messages)
    plant.close()


# ---------------------------------------------------------------- step sizes
@pytest.mark.parametrize("h", [0.0, -0.01, 1e9, math.nan])
@pytest.mark.parametrize("role", ["plant", "controller"])
def test_invalid_step_sizes_are_refused_with_a_message(fmus, role, h):
    f = Driven(fmus[role], role, {"mode": "mrac"} if role == "controller" else {})
    assert f.try_step(0.0, h) == "discard"
    assert "communication step size" in f.messages[-1][2]
    assert f.try_step(0.0, 0.01) == "ok"
    f.close()


def test_variable_step_sizes_match_the_inprocess_loop(fmus):
    rng = np.random.default_rng(3)
    steps = rng.uniform(0.002, 0.05, 800)
    ctrl, plant = _loop(fmus, {"mode": "mrac"})
    core = build_controller(ControllerConfig(mode="mrac"))
    x, t = PAPER.x0, 0.0
    for h in steps:
        phi, p, u = _gs_step(ctrl, plant, t, h)
        r = PAPER.command(t)
        u_ref = core.evaluate(*x, r).delta_a
        assert (phi, p, u) == (x[0], x[1], u_ref)
        core.advance(*x, r, h)
        x = wing_rock.integrate(wing_rock.PAPER_WEIGHTS, *x, u_ref, h)
        t += h
    ctrl.close()
    plant.close()


# ---------------------------------------------------------------- parameters
@pytest.mark.parametrize("params,fragment", [
    ({"Gamma": 0.0}, "Gamma = 0.0 is out of range; valid range [1e-09, 1e+06]"),
    ({"Gamma": -3.0}, "Gamma = -3.0 is out of range"),
    ({"W_max": 0.0}, "W_max = 0.0 is out of range"),
    ({"p_max": 0}, "p_max = 0 is out of range; valid range [1, 100000]"),
    ({"mc_samples": 0}, "mc_samples = 0 is out of range"),
    ({"mode": 9}, "mode = 9 is out of range; valid range one of the codes 0 = baseline, 1 = mrac, "
                  "2 = dmrac, 3 = sdmrac"),
    ({"features": 0}, "features = 0 is out of range"),
    ({"hidden_1": 100, "hidden_2": 0, "hidden_3": 8}, "a hidden layer follows an absent one (0)"),
    ({"hidden_1": 5000}, "hidden_1 = 5000 is out of range; valid range [0, 4096]"),
    ({"train_interval": -1.0}, "train_interval = -1.0 is out of range"),
    ({"omega_n": math.nan}, "omega_n = nan is not finite"),
])
def test_invalid_controller_parameters_are_rejected_at_initialization(fmus, params, fragment):
    ctrl = Driven(fmus["controller"], "c", {"mode": "mrac", **params})
    errors = [m for m in ctrl.messages if m[0] == "error"]
    assert errors and errors[0][1] == "logStatusError" and fragment in errors[0][2]
    assert ctrl.init_status == INIT_ERROR
    assert ctrl.try_step(0.0, 0.01) == "discard"  # refuses to run; the host stays alive
    ctrl.close()


def test_a_refused_parameter_is_an_error_status_at_initialization_in_both_fmi_versions(fmus, fmus3):
    for built in (fmus, fmus3):
        bad = Driven(built["controller"], "c", {"mode": "mrac", "Gamma": 0.0})
        good = Driven(built["controller"], "d", {"mode": "mrac"})
        assert (bad.init_status, good.init_status) == (INIT_ERROR, "ok")
        assert [m[0] for m in bad.messages].count("error") == 1  # logged once, and passed on
        assert bad.try_step(0.0, 0.01) == "discard" and good.try_step(0.0, 0.01) == "ok"
        bad.close()
        good.close()


@pytest.mark.parametrize("params,fragment", [
    ({"max_step": 0.0}, "max_step = 0.0 is out of range"),
    ({"W0": math.inf}, "W0 = inf is not finite"),
    ({"phi0": 50.0}, "phi0 = 50.0 is out of range"),
])
def test_invalid_plant_parameters_are_rejected_at_initialization(fmus, params, fragment):
    plant = Driven(fmus["plant"], "p", params)
    assert any(m[0] == "error" and fragment in m[2] for m in plant.messages)
    assert plant.init_status == INIT_ERROR
    assert plant.try_step(0.0, 0.01) == "discard"
    plant.close()


def test_tunable_gamma_changes_mid_run_and_bad_values_keep_the_previous(fmus):
    ctrl = Driven(fmus["controller"], "c", {"mode": "mrac"})
    core = build_controller(ControllerConfig(mode="mrac"))
    gammas = [None, None, -5.0, None, 1000.0, None]  # None: keep; -5 must be refused
    for k, gamma in enumerate(gammas):
        if gamma is not None:
            assert ctrl.try_set(Gamma=gamma) == ("ok" if gamma > 0 else REFUSED)
            if gamma > 0:
                core.retune(Gamma=gamma)
        ctrl.set(phi=0.1, p=0.0, r=0.0)
        ctrl.step(k * 0.01, 0.01)
        core.advance(0.1, 0.0, 0.0, 0.01)
        assert ctrl.get("W_norm")[0] == core.W_norm
    assert ("error", "logStatusError", "fmi2SetReal: Gamma = -5.0 is out of range; valid range "
            "[1e-09, 1e+06]; the previous value 10.0 is kept") in ctrl.messages
    assert core.W_norm > 1e-3  # Gamma = 1000 acted
    ctrl.close()


def test_a_retuned_configuration_has_one_owner():
    core = build_controller(ControllerConfig(mode="dmrac", hidden_sizes="8", features=4))
    core.retune(Gamma=3.0)
    assert core.config.Gamma == 3.0
    assert core.learner.config is core.config and core.learner.trainer.config is core.config
    with pytest.raises(ConfigError, match="W_max cannot change during a run"):
        core.retune(W_max=5.0)
    with pytest.raises(ConfigError, match="Gamma = -1.0 is out of range"):
        core.retune(Gamma=-1.0)
    assert core.config.Gamma == 3.0 and core.learner.config is core.config
    core.close()


def test_fixed_parameter_cannot_change_after_initialization(fmus):
    ctrl = Driven(fmus["controller"], "c", {"mode": "mrac"})
    assert ctrl.try_set(zeta=0.9) == REFUSED
    assert ctrl.messages[-1] == ("error", "logStatusError", "fmi2SetReal: zeta is a fixed parameter; "
                                 "it cannot be changed after initialization (the value 0.5 is kept)")
    ctrl.close()


# ---------------------------------------------------------------- logging
def test_logging_can_be_turned_off_and_filtered_by_category_but_errors_always_reach_the_host(fmus):
    """Debug logging (on/off, categories) filters every message except errors, which are not
    debug messages: a host that turned logging off still learns why a call returned Error."""
    params = {"mode": "mrac", "Gamma": -1.0}
    noisy = Driven(fmus["controller"], "c", params)
    off = Driven(fmus["controller"], "c", params, logging_on=False)
    only_discard = Driven(fmus["controller"], "c", params, categories=["logStatusDiscard"])
    only_events = Driven(fmus["controller"], "c", {"mode": "dmrac", "hidden_sizes": "8",
                                                    "features": 4}, categories=["logEvents"])
    for f in (noisy, off, only_discard, only_events):
        for k in range(501):
            f.try_step(k * 0.01, 0.01)
    assert {m[1] for m in noisy.messages} == {"logStatusError", "logStatusDiscard"}
    assert [m[1] for m in off.messages] == ["logStatusError"]
    assert {m[1] for m in only_discard.messages} == {"logStatusError", "logStatusDiscard"}
    assert only_events.messages and {m[1] for m in only_events.messages} == {"logEvents"}
    for f in (noisy, off, only_discard, only_events):
        f.close()


# ---------------------------------------------------------------- archives
def _zip(path, members):
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return path


@pytest.mark.parametrize("member", ["../evil.txt", "/tmp/evil_abs.txt", "a/../../evil.txt", "C:/evil.txt"])
def test_archives_with_escaping_member_names_are_refused(tmp_path, member):
    target = tmp_path / "x" / "out"
    bad = _zip(tmp_path / "bad.fmu", {"modelDescription.xml": "<a/>", member: "boom"})
    with pytest.raises(ArchiveError, match="unsafe member name"):
        safe_extract(bad, target)
    assert not (tmp_path / "x" / "evil.txt").exists() and not target.exists()


def test_symbolic_links_in_archives_are_refused(tmp_path):
    path = tmp_path / "link.fmu"
    with zipfile.ZipFile(path, "w") as zf:
        info = zipfile.ZipInfo("resources/link")
        info.external_attr = (0o120777 << 16)
        zf.writestr(info, "/etc/passwd")
    with pytest.raises(ArchiveError, match="symbolic link"):
        safe_extract(path, tmp_path / "out")


def test_entity_expansion_in_model_description_is_refused(fmus, tmp_path):
    bomb = ('<?xml version="1.0"?><!DOCTYPE lolz [<!ENTITY lol "lol">'
            '<!ENTITY lol2 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">]>'
            '<fmiModelDescription fmiVersion="2.0" modelName="&lol2;" guid="x"/>')
    src = zipfile.ZipFile(fmus["plant"])
    members = {n: src.read(n) for n in src.namelist() if n != "modelDescription.xml"}
    members["modelDescription.xml"] = bomb
    bad = _zip(tmp_path / "bomb.fmu", members)
    with pytest.raises(ArchiveError, match="refused unsafe XML"):
        read_model_description(bad)
    with pytest.raises(ArchiveError, match="refused unsafe XML"):
        CoSimulation({"plant": bad}, parameters={"plant": {"delta_a": 0.0}})


def test_a_file_that_is_not_an_fmu_is_reported(tmp_path):
    junk = tmp_path / "junk.fmu"
    junk.write_bytes(b"not a zip")
    with pytest.raises(ArchiveError, match="not a readable FMU archive"):
        read_model_description(junk)


# ---------------------------------------------------------------- interrupts
@pytest.mark.slow
def test_ctrl_c_during_a_run_keeps_the_results_so_far(fmus, tmp_path):
    out = tmp_path / "int"
    proc = subprocess.Popen([sys.executable, "-m", "cosim.cli", "run", "--mode", "mrac",
                             "--stop-time", "20000", "--build-dir", str(fmus["plant"].parent),
                             "--out", str(out)], stderr=subprocess.PIPE, text=True)
    time.sleep(4.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130
    assert "stopped: interrupted by the user at t =" in err and "Traceback" not in err
    data = read_csv(out / "results.csv")
    assert 100 < len(data) < 2_000_001 and np.all(np.isfinite(data["plant.phi"]))
    assert "interrupted" in (out / "metadata.json").read_text()


def test_the_fmi2_scripts_namespace_survives_repeated_instantiation(fmus):
    """pythonfmu 0.7.0 releases a reference to the script's namespace at every fmi2Instantiate;
    ``class_finder_token``, called by the file it executes, takes it, so the count stays put."""
    first = Driven(fmus["plant"], "first")
    first.close()
    namespace = sys.modules[(Path(first.dir) / "resources" / "slavemodule.txt").read_text()].__dict__
    before = sys.getrefcount(namespace)
    for i in range(5):
        Driven(fmus["plant"], f"again{i}").close()
    assert sys.getrefcount(namespace) == before
