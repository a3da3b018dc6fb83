"""Run specs, their keys, and the run store: round trip, index, what counts as done."""
from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from cosim.experiments.spec import SpecError, make_spec
from cosim.experiments.store import RunRecord, RunStore
from fmu_plant.wing_rock import PAPER_WEIGHTS

SHA = {"plant": "a" * 64, "controller": "b" * 64}


def test_key_is_stable_readable_and_ignores_how_numbers_are_written():
    spec = make_spec("sdmrac", 3, controller={"Gamma": 10, "features": 8}, W_scale=2)
    fields = {"W_scale": 2.0, "algorithm": "gauss-seidel", "controller": {"Gamma": 10.0, "features": 8},
              "mode": "sdmrac", "plant": {}, "scenario": "paper", "seed": 3, "step_size": 0.01,
              "stop_time": 100.0}
    digest = hashlib.sha256(json.dumps(fields, separators=(",", ":")).encode()).hexdigest()
    # Pinned: changing the key scheme silently orphans every stored result.
    assert spec.key == f"sdmrac-paper-seed3-{digest[:10]}" == "sdmrac-paper-seed3-3b82f13c0b"
    assert make_spec("sdmrac", 3, controller={"features": 8, "Gamma": 10.0}, W_scale=2.0).key == spec.key
    assert make_spec("sdmrac", 4, controller={"Gamma": 10, "features": 8}, W_scale=2).key != spec.key
    assert spec.controller == (("Gamma", 10.0), ("features", 8))
    assert make_spec(**json.loads(json.dumps(spec.as_dict()))) == spec  # the JSON entry rebuilds it


def test_spec_resolves_the_horizon_and_scales_the_plant_weights():
    spec = make_spec("mrac", W_scale=0.5, plant={"phi0": 0.1})
    assert spec.stop_time == 100.0
    values = spec.plant_values()
    assert [values[f"W{i}"] for i in range(6)] == [0.5 * w for w in PAPER_WEIGHTS]
    assert values["phi0"] == 0.1
    assert make_spec("mrac").plant_values() == {}
    assert spec.controller_values() == {"mode": "mrac", "seed": 0}


@pytest.mark.parametrize("kwargs,fragment", [
    ({"mode": "smrac"}, "unknown mode 'smrac'"),
    ({"mode": "mrac", "scenario": "nope"}, "unknown scenario 'nope'"),
    ({"mode": "mrac", "controller": {"Gama": 1.0}}, "unknown controller parameter(s): Gama (did you mean 'Gamma'?)"),
    ({"mode": "mrac", "step_size": 50.0, "stop_time": 100.0}, "communication step must be in (0, 10] s"),
    ({"mode": "mrac", "plant": {"W9": 1.0}}, "unknown plant parameter(s): W9"),
    ({"mode": "mrac", "controller": {"features": 2.5}}, "features = 2.5 must be an integer"),
    ({"mode": "mrac", "controller": {"seed": 2}}, "seed: a field of the run"),
    ({"mode": "mrac", "plant": {"W0": 1.0}, "W_scale": 2.0}, "either W_scale or plant weights"),
    ({"mode": "mrac", "stop_time": 10.005}, "not a positive whole multiple"),
    ({"mode": "mrac", "seed": -1}, "non-negative integer"),
])
def test_invalid_specs_are_refused_with_the_reason(kwargs, fragment):
    with pytest.raises(SpecError) as info:
        make_spec(**kwargs)
    assert fragment in str(info.value)


def test_out_of_range_values_are_left_to_the_fmu():
    assert make_spec("mrac", controller={"Gamma": -1}).controller == (("Gamma", -1.0),)


def _record(spec, status="ok"):
    data = np.zeros(3, dtype=[("time", "f8"), ("plant.phi", "f8")])
    data["time"] = [0.0, 0.5, 1.0]
    data["plant.phi"] = [0.1, 0.2, 0.3]
    return RunRecord(spec, status, data, {"rms_e_phi": 0.25, "band_quiet": float("nan")},
                     None if status == "ok" else "it broke", {"wall_time_s": 1.5, "fmu_sha256": SHA})


def test_a_stored_run_reads_back_exactly(tmp_path):
    store = RunStore(tmp_path)
    spec = make_spec("mrac", stop_time=1.0)
    store.save(_record(spec))
    back = RunStore(tmp_path).load(spec)  # a fresh store: from the file, not a cache
    assert back.status == "ok" and back.error is None
    assert np.array_equal(back.data, _record(spec).data) and back.data.dtype == _record(spec).data.dtype
    assert back.metrics["rms_e_phi"] == 0.25 and np.isnan(back.metrics["band_quiet"])
    assert back.info["wall_time_s"] == 1.5


def test_missing_corrupt_failed_and_foreign_runs_are_pending_diverged_ones_are_done(tmp_path):
    store = RunStore(tmp_path)
    specs = [make_spec("mrac", controller={"Gamma": g}, stop_time=1.0) for g in (1, 2, 3, 4, 5)]
    for spec, status in zip(specs, ("ok", "failed", "ok", "diverged")):
        store.save(_record(spec, status))
    data = store.path(specs[2]).read_bytes()
    store.path(specs[2]).write_bytes(data[: len(data) // 2])  # truncated
    fresh = RunStore(tmp_path)
    assert fresh.pending(specs, SHA) == [specs[1], specs[2], specs[4]]
    assert fresh.pending(specs[:1], {**SHA, "controller": "c" * 64}) == specs[:1]  # other FMUs
    index = json.loads(fresh.write_index(specs).read_text())
    assert index["counts"] == {"ok": 1, "diverged": 1, "failed": 1, "missing": 2}
    assert [r["status"] for r in index["runs"]] == ["ok", "failed", "missing", "diverged", "missing"]
    assert index["runs"][1]["error"] == "it broke"
    assert index["runs"][0]["metrics"]["band_quiet"] is None  # NaN as valid JSON
