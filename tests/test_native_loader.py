"""The native loader's build inputs: the Python an FMU records for native hosts."""
from __future__ import annotations

from cosim.native_loader import loader_digest, recorded_interpreter


def test_python_and_python3_of_one_venv_record_the_same_interpreter(tmp_path):
    """``python -m ...`` and a console script (``#!.../python3``) build identical FMUs: links
    within the venv's folder are followed, the link out of it (to the base Python) is not."""
    base = tmp_path / "base"
    base.mkdir()
    (base / "python3.11").write_text("")
    venv = tmp_path / "venv" / "bin"
    venv.mkdir(parents=True)
    (venv / "python3").symlink_to(base / "python3.11")
    (venv / "python").symlink_to("python3")
    (venv / "python3.11").symlink_to("python3")
    assert {recorded_interpreter(str(venv / n)) for n in ("python", "python3", "python3.11")} == {
        str(venv / "python3")}
    assert recorded_interpreter(str(base / "python3.11")) == str(base / "python3.11")
    assert loader_digest(str(venv / "python")) != loader_digest(str(venv / "python3"))
    assert loader_digest() == loader_digest(recorded_interpreter())
