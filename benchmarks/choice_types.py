"""Which FMI hosts can set a choice parameter typed Integer, and which one typed Enumeration.

The controller FMU's ``mode`` is an Integer code (0 = baseline, 1 = mrac, ...).
This script also makes a copy of the FMU whose modelDescription declares
``mode`` as an Enumeration of the same codes (FMI 2.0; the binary is the same:
an FMI 2.0 Enumeration is set with ``fmi2SetInteger``), and asks each host to
run the controller alone for 0.1 s with ``mode`` set to 1 (mrac).  The mode took
effect when the FMU reports mrac's 6 weights (``n_weights``; the default
sdmrac has 11).  For each host and type it prints what happened:

* fmpy: ``simulate_fmu`` with ``start_values``;
* libcosim (libcosimpy): whether ``mode`` is in the slave's variable list, and
  the run with ``integer_initial_value``;
* Ecos (ecospy): a parameter set;
* OMSimulator: a Lua script with ``oms_setInteger`` before ``oms_instantiate``;
* fmusim: ``--start-value mode 1``;
* the FMI Compliance Checker: its warning and error counts (it sets no values).

    python benchmarks/choice_types.py [--build-dir build/fmus]

Needs the native hosts (``bash .ci/native-hosts``), libcosimpy and ecospy.
"""
from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cosim.cli_types import built_fmus  # noqa: E402
from fmu_controller.config import PARAMETERS  # noqa: E402
from tests import native_hosts  # noqa: E402

MODE = next(v for v in PARAMETERS if v.name == "mode")
MRAC = MODE.code_of("mrac")
STOP, H = 0.1, 0.01


def enumeration_copy(fmu: Path, out: Path) -> Path:
    """``fmu`` with ``mode`` declared as an Enumeration of its codes."""
    with zipfile.ZipFile(fmu) as z:
        files = {name: z.read(name) for name in z.namelist()}
    md = files["modelDescription.xml"].decode()
    items = "".join(f'<Item name="{name}" value="{code}"/>' for code, name in enumerate(MODE.choices))
    md = md.replace("</UnitDefinitions>", '</UnitDefinitions><TypeDefinitions><SimpleType name="Mode">'
                    f"<Enumeration>{items}</Enumeration></SimpleType></TypeDefinitions>", 1)
    md, n = re.subn(r'(<ScalarVariable name="mode"[^>]*>\s*)<Integer[^>]*/>',
                    rf'\1<Enumeration declaredType="Mode" start="{MODE.start}"/>', md)
    assert n == 1, "no Integer mode in the modelDescription"
    files["modelDescription.xml"] = md.encode()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in files.items():
            z.writestr(name, data)
    return out


def verdict(n_weights) -> str:
    return f"applied (n_weights = {n_weights})" if n_weights == 6 else f"NOT applied (n_weights = {n_weights})"


def with_fmpy(fmu: Path, tmp: Path) -> str:
    import fmpy
    result = fmpy.simulate_fmu(str(fmu), stop_time=STOP, output_interval=H, start_values={"mode": MRAC},
                               output=["n_weights"])
    return verdict(int(result["n_weights"][-1]))


def with_libcosim(fmu: Path, tmp: Path) -> str:
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave
    log_output_level(CosimLogLevel.WARNING)  # its default level prints ~60 debug lines per FMU
    ex = CosimExecution.from_step_size(step_size=round(H * 1e9))
    index = ex.add_local_slave(CosimLocalSlave(fmu_path=str(fmu), instance_name="controller"))
    refs = {v.name.decode(): v.reference for v in ex.slave_variables(index)}
    if "mode" not in refs:
        return "mode is not in the slave's variable list: it cannot be set"
    ex.integer_initial_value(index, refs["mode"], MRAC)
    observer = CosimObserver.create_last_value()
    ex.add_observer(observer)
    ex.step(round(STOP / H))
    return verdict(observer.last_integer_values(index, [refs["n_weights"]])[0])


def with_ecos(fmu: Path, tmp: Path) -> str:
    from cosim.ecos_runtime import import_ecospy
    ecospy = import_ecospy()
    structure = ecospy.EcosSimulationStructure()
    structure.add_model("controller", str(fmu))
    structure.add_parameter_set("start", {"controller::mode": MRAC})
    with ecospy.EcosSimulation(structure=structure, step_size=H) as sim:
        if not sim.init(parameter_set="start"):
            return f"init failed: {ecospy.EcosLib.get_last_error()}"
        sim.step_until(STOP)
        n = sim.get_integer("controller::n_weights")
        sim.terminate()
    return verdict(n)


def with_omsimulator(fmu: Path, tmp: Path) -> str:
    script = tmp / "choice.lua"
    script.write_text(f"""oms_setTempDirectory("{tmp}")
oms_newModel("m")
oms_addSystem("m.root", oms_system_wc)
oms_addSubModel("m.root.controller", "{fmu}")
oms_setFixedStepSize("m.root", {H!r})
oms_setStopTime("m", {STOP!r})
oms_setResultFile("m", "")
print("set: " .. oms_setInteger("m.root.controller.mode", {MRAC}))
oms_instantiate("m")
oms_initialize("m")
oms_simulate("m")
local value, status = oms_getInteger("m.root.controller.n_weights")
print("n_weights: " .. value)
oms_terminate("m")
oms_delete("m")
""")
    done = subprocess.run([str(native_hosts.omsimulator()), str(script)], cwd=tmp, capture_output=True,
                          text=True, timeout=300, env=native_hosts.clean_env(HOME=str(tmp)))
    found = re.search(r"n_weights: (\d+)", done.stdout)
    problems = [line for line in (done.stdout + done.stderr).splitlines() if line.startswith(("error", "warning"))]
    return (verdict(int(found[1])) if found else f"no result (rc {done.returncode})") + \
        (f"; {problems[0]}" if problems else "")


def with_fmusim(fmu: Path, tmp: Path) -> str:
    out = tmp / "fmusim.csv"
    done = subprocess.run([str(native_hosts.fmusim()), "--interface-type", "cs", "--stop-time", repr(STOP),
                           "--output-interval", repr(H), "--start-value", "mode", str(MRAC),
                           "--output-file", str(out), str(fmu)], capture_output=True, text=True,
                          timeout=300, env=native_hosts.clean_env())
    if done.returncode != 0:
        return f"failed (rc {done.returncode}): {(done.stdout + done.stderr).strip().splitlines()[-1:]}"
    table = native_hosts.read_csv(out)
    return verdict(int(table["n_weights"][-1]))


def with_checker(fmu: Path, tmp: Path) -> str:
    log = tmp / "checker.txt"
    subprocess.run([str(native_hosts.fmucheck()), "-k", "cs", "-h", repr(H), "-s", repr(STOP),
                    "-o", str(tmp / "checker.csv"), "-e", str(log), str(fmu)], capture_output=True,
                   text=True, timeout=300, env=native_hosts.clean_env(PATH="/usr/bin:/bin", HOME=str(tmp)))
    counts = re.findall(r"Checker reported:\s+(\d+) Warning\(s\)\s+(\d+) Error\(s\)", log.read_text())
    return (f"{counts[-1][0]} warning(s), {counts[-1][1]} error(s) (it sets no start values)" if counts
            else "no summary in its log")


HOSTS = {"fmpy": with_fmpy, "libcosim": with_libcosim, "Ecos": with_ecos, "OMSimulator": with_omsimulator,
         "fmusim": with_fmusim, "Compliance Checker": with_checker}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--build-dir", type=Path, default=None)
    args = parser.parse_args()
    controller = built_fmus(args.build_dir, 2, roles=["controller"])["controller"]
    with tempfile.TemporaryDirectory(prefix="choice-types-") as tmp:
        tmp = Path(tmp)
        variants = {"Integer": controller,
                    "Enumeration": enumeration_copy(controller, tmp / "SDMRACController.fmu")}
        print(f"mode = {MRAC} (mrac) set in each host, {STOP:g} s at h = {H:g} s")
        for host, run in HOSTS.items():
            for kind, fmu in variants.items():
                work = tmp / f"{host}-{kind}".replace(" ", "_")
                work.mkdir()
                try:
                    outcome = run(fmu, work)
                except Exception as exc:  # noqa: BLE001 - a host that fails is a finding, not a crash
                    outcome = f"failed: {type(exc).__name__}: {str(exc)[:200]}"
                print(f"{host:19s} {kind:12s} {outcome}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
