"""Weights files in a Python without torch, and a failed save, through the controller FMU."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from contextlib import nullcontext
from pathlib import Path

import pytest
from fmpy.fmi1 import FMICallException

from tests.fmi_driver import INIT_ERROR

ROOT = Path(__file__).resolve().parent.parent

#: A host in which ``import torch`` fails (a meta-path finder refuses it), driving the FMU with
#: ``parameter = path`` set: the statuses of its calls and its error messages, as JSON.
HOST_SCRIPT = textwrap.dedent("""
    import importlib.abc, json, sys

    class NoTorch(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == "torch" or name.startswith("torch."):
                raise ImportError(f"No module named {name!r} (blocked)")
            return None

    sys.meta_path.insert(0, NoTorch())
    from fmpy.fmi1 import FMICallException
    from tests.fmi_driver import STATUS, Driven

    def status(call, *args, **kwargs):
        try:
            call(*args, **kwargs)
        except FMICallException as exc:
            return STATUS[exc.status]
        return "ok"

    fmu_path, parameter, path = sys.argv[1:4]
    c = Driven(fmu_path, "c", {"mode": "sdmrac", "hidden_sizes": "16,16", parameter: path},
               initialize=False)
    c.fmu.enterInitializationMode()
    out = {"exit_init": status(c.fmu.exitInitializationMode)}
    out["errors_at_init"] = [text for level, _, text in c.messages if level == "error"]
    c.set(phi=0.1, p=0.0, r=0.0)
    out["delta_a"] = c.get("delta_a")[0]
    out["do_step"] = c.try_step(0.0, 0.01)
    out["terminate"] = status(c.fmu.terminate)
    out["free"] = status(c.fmu.freeInstance)
    out["fatal"] = [text for level, _, text in c.messages if level == "fatal"]
    other = Driven(fmu_path, "other", {"mode": "mrac"})  # the process carries on
    out["other_step"] = other.try_step(0.0, 0.01)
    other.close()
    print(json.dumps(out))
""")


def _drive_without_torch(fmus, parameter: str, path: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", HOST_SCRIPT, str(fmus["controller"]), parameter,
                           path], capture_output=True, text=True, env=env, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("parameter", ["weights_file", "save_weights_file"])
def test_without_torch_initialisation_logs_an_error_naming_the_parameter_and_nothing_is_fatal(
        fmus, tmp_path, parameter):
    """exitInitializationMode returns Error with the reason logged, every step is refused
    (Discard), terminate and free work, nothing is Fatal."""
    path = tmp_path / "net.pt"
    if parameter == "weights_file":
        path.write_bytes(b"present, but unreadable without torch")
    out = _drive_without_torch(fmus, parameter, str(path))
    assert len(out["errors_at_init"]) == 1
    message = out["errors_at_init"][0]
    assert f"{parameter} = {str(path)!r}" in message and "install torch" in message
    assert out["exit_init"] == INIT_ERROR and out["delta_a"] == 0.0
    assert out["do_step"] == "discard"
    assert (out["terminate"], out["free"], out["other_step"]) == ("ok", "ok", "ok")
    assert out["fatal"] == []
    assert not path.exists() or parameter == "weights_file"


def test_a_save_that_fails_at_terminate_is_logged_as_an_error_and_the_instance_is_freed(
        fmus, tmp_path):
    pytest.importorskip("torch", reason="saving a network needs torch (pip install torch==2.13.0)")
    from tests.fmi_driver import Driven

    folder = tmp_path / "out"
    folder.mkdir()
    c = Driven(fmus["controller"], "c", {"mode": "dmrac", "hidden_sizes": "16,16",
                                         "save_weights_file": str(folder / "net.pt")})
    c.set(phi=0.1, p=0.0, r=0.0)
    assert c.try_step(0.0, 0.01) == "ok"
    folder.rmdir()  # the target folder disappears during the run
    with pytest.raises(FMICallException, match="status 3") if INIT_ERROR == "error" else nullcontext():
        c.fmu.terminate()  # Error, through the native loader (pythonfmu alone returns OK)
    errors = [text for level, _, text in c.messages if level == "error"]
    assert len(errors) == 1 and errors[0].startswith("save_weights_file: could not save")
    c.fmu.freeInstance()
    again = Driven(fmus["controller"], "again", {"mode": "mrac"})
    assert again.try_step(0.0, 0.01) == "ok"
    again.close()
