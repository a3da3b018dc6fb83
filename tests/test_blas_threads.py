"""The controller FMU trains with one BLAS thread and leaves the host's thread counts as they were."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest
from threadpoolctl import ThreadpoolController, threadpool_limits

from fmu_controller import blas_threads

#: A plain fmpy host (no project import, no OPENBLAS_NUM_THREADS) that sets its own BLAS threads
#: to HOST and records the counts inside the controller's computations and before and after
#: each FMI call.
HOST_SCRIPT = textwrap.dedent("""
    import json, sys
    from threadpoolctl import ThreadpoolController, threadpool_limits
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    host_threads = int(sys.argv[2])
    threadpool_limits(host_threads, user_api="blas")

    def blas():
        return sorted({lib["num_threads"] for lib in ThreadpoolController().info()
                       if lib["user_api"] == "blas"})

    path = sys.argv[1]
    md = read_model_description(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="c")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.setString([vr["hidden_sizes"]], ["16,16"])
    fmu.setReal([vr["train_interval"]], [0.05])
    fmu.enterInitializationMode()
    calls = []  # (call, counts before, counts after)

    def call(name, *args, **kwargs):
        before = blas()
        getattr(fmu, name)(*args, **kwargs)
        calls.append((name, before, blas()))

    call("exitInitializationMode")
    threadpool_limits(host_threads, user_api="blas")  # also scipy's BLAS, loaded by the FMU
    # Watch from inside the FMU's own copy of the core (loaded from its resources): the
    # training round (its large products) and the plain control step.
    trainer = sys.modules["fmu_controller.training_schedule"].Trainer
    core = sys.modules["fmu_controller.controller"].AdaptiveController
    inside, plain = [], []
    for cls, name, seen in ((trainer, "start", inside), (core, "evaluate", plain)):
        def spy(*args, _orig=getattr(cls, name), _seen=seen, **kwargs):
            _seen.append(blas())
            return _orig(*args, **kwargs)
        setattr(cls, name, spy)
    for k in range(20):  # rounds from t = 0.15 s (the first measured point comes after 0.1 s)
        fmu.setReal([vr["phi"], vr["p"]], [0.1 * k, 0.2])
        call("getReal", [vr["delta_a"]])
        call("doStep", currentCommunicationPoint=k * 0.01, communicationStepSize=0.01)
    train_count = fmu.getInteger([vr["train_count"]])[0]
    call("terminate")
    fmu.freeInstance()
    print(json.dumps({"calls": calls, "inside": inside, "plain": plain,
                      "train_count": train_count}))
""")


@pytest.mark.parametrize("host_threads", [3, 1])
def test_fmu_calls_run_on_one_blas_thread_and_restore_the_hosts_count(fmus, host_threads):
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    proc = subprocess.run([sys.executable, "-c", HOST_SCRIPT, str(fmus["controller"]),
                           str(host_threads)], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    seen = json.loads(proc.stdout.strip().splitlines()[-1])
    assert seen["train_count"] >= 1  # the calls included a training round
    assert seen["inside"] and all(counts == [1] for counts in seen["inside"])
    # a step without a round runs no product OpenBLAS would thread: it does not pay the limit
    assert len(seen["plain"]) >= 20 and all(counts == [host_threads] for counts in seen["plain"])
    calls = seen["calls"]
    assert {name for name, _, _ in calls} == {"exitInitializationMode", "getReal", "doStep",
                                              "terminate"}
    assert all(before == after for _, before, after in calls), calls
    assert calls[-1][1] == [host_threads]  # the host's own setting was in force


@pytest.fixture
def two_host_threads():
    libs = ThreadpoolController().select(user_api="blas")
    if not libs.lib_controllers:
        pytest.skip("numpy has no BLAS that threadpoolctl can see")
    with threadpool_limits(2, user_api="blas"):
        yield libs


def _counts(libs) -> set[int]:
    return {lib.num_threads for lib in libs.lib_controllers}


def test_nested_and_repeated_limits_restore_the_count_only_at_the_last_exit(two_host_threads):
    assert _counts(two_host_threads) == {2}
    blas_threads.enter()
    blas_threads.enter()  # a second instance, or a nested callback
    assert _counts(two_host_threads) == {1}
    blas_threads.leave()
    assert _counts(two_host_threads) == {1}
    blas_threads.leave()
    assert _counts(two_host_threads) == {2}


def test_the_decorator_restores_the_count_when_the_method_raises(two_host_threads):
    @blas_threads.one_blas_thread
    def failing():
        assert _counts(two_host_threads) == {1}
        raise KeyError("x")

    with pytest.raises(KeyError):
        failing()
    assert _counts(two_host_threads) == {2}
