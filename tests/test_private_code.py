"""Each FMU build runs its own Python code, whatever else the process has loaded or imported."""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

from cosim.private_code import PrivateCodeError, finder_source, rewrite_source
from fmu_common.provenance import PRIVATE_PREFIX

ROOT = Path(__file__).resolve().parent.parent
HARNESS = ROOT / "tests" / "side_by_side.py"
PROJECT_PACKAGES = ("fmu_common", "fmu_controller", "fmu_plant", "fmu_command")
#: The visible change of the other build: the plant's phi and the controller's delta_a move.
CHANGES = {
    "fmu_plant/wing_rock.py": ("    return p, delta_a + uncertainty(W, phi, p)\n",
                               "    return p, delta_a + uncertainty(W, phi, p) + 0.5\n"),
    "fmu_controller/controller.py": ("self.config.kr * r - u_ad\n", "self.config.kr * r - u_ad + 0.25\n"),
}


def _environment(**changes: str) -> dict[str, str]:
    """This process's environment without ``PYTHONPATH`` (the tree under test), plus ``changes``."""
    return {**{k: v for k, v in os.environ.items() if k != "PYTHONPATH"}, **changes}


def run_loops(tmp_path: Path, loops: list[dict[str, Path]], steps: int = 150, **spec) -> dict:
    """:mod:`tests.side_by_side` in a fresh process, without this tree on ``PYTHONPATH``."""
    spec_file = tmp_path / f"spec-{len(list(tmp_path.glob('spec-*')))}.json"
    spec_file.write_text(json.dumps({"loops": [{k: str(v) for k, v in loop.items()} for loop in loops],
                                     "steps": steps, **spec}))
    done = subprocess.run([sys.executable, str(HARNESS), str(spec_file)], capture_output=True,
                          text=True, timeout=600, cwd=tmp_path, env=_environment())
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def changed_copy(destination: Path) -> Path:
    """A copy of the tree's packages with :data:`CHANGES` applied."""
    for name in ("cosim", *PROJECT_PACKAGES):
        shutil.copytree(ROOT / name, destination / name, ignore=shutil.ignore_patterns("__pycache__"))
    for name, (old, new) in CHANGES.items():
        text = (destination / name).read_text()
        assert text.count(old) == 1, f"{name} no longer has the line the test changes: {old!r}"
        (destination / name).write_text(text.replace(old, new))
    return destination


# ---------------------------------------------------------------------------- the rewrite
def test_imports_and_module_names_of_bundled_packages_move_under_the_private_name():
    source = textwrap.dedent('''\
        """Docstring naming fmu_common."""
        from __future__ import annotations
        import numpy, fmu_common as fc
        import fmu_plant
        from fmu_common.variables import (Variable,
                                          UNITS)
        from . import sibling
        from fmu_commonx import other
        WORKER = ["-m", "fmu_controller.training_worker", "fmu_controller is a package", f"fmu_plant"]
        def late():
            import fmu_plant.wing_rock as wr  # a comment stays
    ''')
    out = rewrite_source(source, {"fmu_common", "fmu_plant", "fmu_controller"}, "_p")
    assert out == textwrap.dedent('''\
        """Docstring naming fmu_common."""
        from __future__ import annotations
        import numpy, _p.fmu_common as fc
        import _p.fmu_plant as fmu_plant
        from _p.fmu_common.variables import (Variable,
                                          UNITS)
        from . import sibling
        from fmu_commonx import other
        WORKER = ["-m", '_p.fmu_controller.training_worker', "fmu_controller is a package", f"fmu_plant"]
        def late():
            import _p.fmu_plant.wing_rock as wr  # a comment stays
    ''')


def test_an_import_that_binds_the_top_level_package_is_refused():
    with pytest.raises(PrivateCodeError, match=r"x.py:2: 'import fmu_plant.wing_rock' binds 'fmu_plant'"):
        rewrite_source("import os\nimport fmu_plant.wing_rock\n", {"fmu_plant"}, "_p", "x.py")


def test_the_fmi3_class_finder_line_is_what_pythonfmu3_matches():
    # pythonfmu3 0.3.4's findClassName: the first line matching this regex names the class.
    pattern = r"^class (\w+)\(([^)]*\bFmi3Slave(?:Base)?\b[^)]*)\)\s*:"
    lines = finder_source("_p", "_p.fmu_plant.plant_fmu3", "WingRockPlant", 3).splitlines()
    assert [m[1] for m in map(re.compile(pattern).search, lines) if m] == ["WingRockPlant"]


# ---------------------------------------------------------------------------- the built FMUs
def test_every_fmu_carries_its_code_under_a_private_name_of_its_build(fmus, fmus3):
    names = set()
    for fmu in [*fmus.values(), *fmus3.values()]:
        with zipfile.ZipFile(fmu) as z:
            files = [f for f in z.namelist() if f.startswith("resources/")]
            module = z.read("resources/slavemodule.txt").decode()
        private = PRIVATE_PREFIX + fmu.with_suffix(".sha256").read_text()[:12]
        assert module.startswith(private + ".") and module.count(".") == 2
        outside = [f for f in files if f.endswith(".py") and not f.startswith(f"resources/{private}/")]
        assert outside == [f"resources/{module}.py"]  # the class finder's file only
        assert f"resources/{module.replace('.', '/')}.py" in files
        names.add(private)
    assert len(names) == 6


def test_an_fmu_imports_only_its_private_package_and_leaves_sys_path_as_it_was(fmus, fmus3, tmp_path):
    out = run_loops(tmp_path, [{"controller": fmus["controller"], "plant": fmus["plant"]},
                               {"controller": fmus3["controller"], "plant": fmus3["plant"]}], steps=5)
    assert not out["sys_path_grew"]
    ours = [m for m in out["new_modules"] if m.startswith(("fmu_", "pythonfmu")) or m.endswith("_fmu")]
    assert ours == [] and sum(m.startswith(PRIVATE_PREFIX) for m in out["new_modules"]) == 4


@pytest.mark.slow
def test_a_host_that_imported_another_version_first_gets_the_fmus_own_results(fmus, tmp_path):
    loop = {"controller": fmus["controller"], "plant": fmus["plant"]}
    alone = run_loops(tmp_path, [loop])
    other = changed_copy(tmp_path / "other")
    first = run_loops(tmp_path, [loop], first=[str(other)],
                      imports=["fmu_plant.wing_rock", "fmu_controller.controller", "fmu_common.slave_core",
                               "fmu_plant.plant_fmu", "fmu_controller.controller_fmu"])
    assert first["loops"] == alone["loops"]


@pytest.mark.slow
def test_two_instances_of_one_fmu_and_load_free_load_again_in_a_new_folder(fmus, tmp_path):
    loop = {"controller": fmus["controller"], "plant": fmus["plant"]}
    alone = run_loops(tmp_path, [loop])["loops"][0]
    assert run_loops(tmp_path, [loop, loop], together=True)["loops"] == [alone, alone]
    assert run_loops(tmp_path, [loop, loop], delete=True)["loops"] == [alone, alone]


def test_the_training_worker_starts_from_the_extraction_that_still_exists(fmus, tmp_path):
    """Load, free and delete an extraction, load from another folder: a module imported on demand
    and the async trainer's worker come from the folder that exists."""
    script = textwrap.dedent(f"""
        import importlib, shutil, sys
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave
        path = {str(fmus["controller"])!r}
        md = read_model_description(path)
        for i in range(2):
            folder = str(extract(path))
            fmu = FMU2Slave(guid=md.guid, unzipDirectory=folder, instanceName="c",
                            modelIdentifier=md.coSimulation.modelIdentifier)
            fmu.instantiate()
            fmu.freeInstance()
            if i == 0:
                shutil.rmtree(folder)
        module = open(folder + "/resources/slavemodule.txt").read().split(".")[0]
        # Imported on demand (by the deep modes' initialisation): found in the folder that exists.
        worker = importlib.import_module(module + ".fmu_controller.training_worker")
        assert worker._import_root() == folder + "/resources", worker._import_root()
        process = worker.WorkerProcess(sys.executable)
        process._process.stdin.close()  # no request: the worker ends once it has started
        assert process._process.wait(timeout=120) == 0, process._last_error_line()
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=300, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]


# ---------------------------------------------------------------------------- other builds
def build_in(tree: Path, out: Path) -> dict[int, dict[str, Path]]:
    """``{2: {role: FMU}, 3: ...}`` of the controller and plant built by ``tree``'s own
    ``sdmrac build`` into ``out``."""
    for version in (2, 3):
        subprocess.run([sys.executable, "-m", "cosim.cli", "build", "--fmi", str(version),
                        "--build-dir", str(out)], cwd=tree, env=_environment(PYTHONPATH=str(tree)),
                       check=True, capture_output=True, timeout=900)
    return {v: {role: out / f"{name}{'' if v == 2 else '-fmi3'}.fmu" for role, name in
                (("controller", "SDMRACController"), ("plant", "WingRockPlant"))} for v in (2, 3)}


@pytest.fixture(scope="module")
def other_build(tmp_path_factory) -> tuple[Path, dict[int, dict[str, Path]]]:
    """:func:`changed_copy` and its FMUs."""
    tree = changed_copy(tmp_path_factory.mktemp("other-tree"))
    return tree, build_in(tree, tmp_path_factory.mktemp("other-fmus"))


def _alone_and_together(tmp_path: Path, loops: list[dict[str, Path]], **spec) -> list[dict]:
    """Every loop gives in one process, in both orders, together and one after the other,
    exactly what it gives alone."""
    alone = [run_loops(tmp_path, [loop])["loops"][0] for loop in loops]
    for order in (loops, loops[::-1]):
        expected = alone if order is loops else alone[::-1]
        for together in (True, False):
            assert run_loops(tmp_path, order, together=together, **spec)["loops"] == expected, (
                f"order {[{k: v.name for k, v in loop.items()} for loop in order]}, together={together}")
    return alone


@pytest.mark.slow
def test_builds_of_other_sources_run_their_own_code_side_by_side(fmus, fmus3, other_build, tmp_path):
    tree, other_fmus = other_build
    ours = {2: fmus, 3: fmus3}
    loops = [{"controller": ours[2]["controller"], "plant": ours[2]["plant"]},
             {"controller": other_fmus[2]["controller"], "plant": other_fmus[2]["plant"]},
             {"controller": ours[3]["controller"], "plant": ours[3]["plant"]},
             {"controller": other_fmus[3]["controller"], "plant": other_fmus[3]["plant"]},
             {"controller": ours[2]["controller"], "plant": other_fmus[3]["plant"]},
             {"controller": other_fmus[2]["controller"], "plant": ours[3]["plant"]}]
    alone = _alone_and_together(tmp_path, loops)
    assert alone[0] != alone[1] and alone[2] != alone[3]  # the change is visible
    assert alone[0] == alone[2]  # FMI 2.0 and 3.0 of one build agree
    # The same after the other tree's packages were imported first, as an installed copy is.
    imports = ["fmu_plant.wing_rock", "fmu_controller.controller", "fmu_plant.plant_fmu"]
    assert run_loops(tmp_path, loops, first=[str(tree)], imports=imports)["loops"] == alone


#: Earlier revisions whose builds share the global package names: 47cdbf7 (the one the
#: issue names) and 17c4634 (the last one).
OLD = ("47cdbf7", "17c4634")


@pytest.fixture(scope="module", params=OLD)
def old_fmus(request, tmp_path_factory) -> dict[int, dict[str, Path]]:
    """The FMUs of an earlier revision, built by its own build."""
    revision = request.param
    if subprocess.run(["git", "-C", str(ROOT), "cat-file", "-e", f"{revision}^{{commit}}"]).returncode:
        pytest.skip(f"commit {revision} is not in this clone")
    tree = tmp_path_factory.mktemp(f"old-tree-{revision}")
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", revision], capture_output=True,
                             check=True)
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive.stdout, check=True)
    return build_in(tree, tmp_path_factory.mktemp(f"old-fmus-{revision}"))


@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3])
def test_fmus_of_an_earlier_revision_and_ours_each_run_their_own_code(fmus, fmus3, old_fmus,
                                                                      tmp_path, version):
    """The earlier build occupies the global names when loaded first, and finds them free when
    ours was."""
    ours = {2: fmus, 3: fmus3}
    loops = [{"controller": old_fmus[version]["controller"], "plant": old_fmus[version]["plant"]},
             {"controller": ours[2]["controller"], "plant": ours[2]["plant"]},
             {"controller": ours[3]["controller"], "plant": ours[3]["plant"]}]
    _alone_and_together(tmp_path, loops)
