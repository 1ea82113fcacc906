"""jawlab installed from a wheel (tests/installed.py), used in an empty folder.

The wheel must hold every package of the checkout and every file of data/ (as jawcore's
package data); the installed commands must find their robot, controller, scenarios and
sample there, never in this checkout. `jawlab demo` from the wheel is the run that
test_demo.py and test_viewer.py check (tests/pipeline/test_demo.py:demo_output).
"""

from __future__ import annotations

import json
import re
import subprocess
import tomllib
import zipfile

import pytest

from tests.installed import ROOT, installed

pytestmark = pytest.mark.slow  # builds and installs a wheel, about 25 s once per run


@pytest.fixture(scope="module")
def inst(tmp_path_factory):
    return installed(tmp_path_factory)


def _tracked(*paths: str) -> list[str]:
    out = subprocess.run(["git", "ls-files", *paths], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return out.split()


def test_the_wheel_holds_every_package_and_every_data_file(inst):
    names = set(zipfile.ZipFile(inst.wheel).namelist())
    modules = [p for p in _tracked("jawcore", "jawlab", "capture", "replay", "pipeline") if p.endswith(".py")]
    assert modules and [m for m in modules if m not in names] == []
    data = _tracked("data")
    assert len(data) > 20
    assert [f for f in data if "jawcore/" + f not in names] == []
    assert not any(n.startswith(("tests/", "data/")) for n in names)


def test_version_is_the_projects(inst):
    expected = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    done = inst.run("--version")
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"jawlab {expected}"


def test_installed_jawlab_reads_its_data_from_the_wheel(inst):
    done = inst.python_code(
        "import jawlab, jawcore.paths as p; print(p.DATA_DIR); print(jawlab.__version__); "
        "print(sorted(n for n in jawlab.__all__ if getattr(jawlab, n) is None))")
    assert done.returncode == 0, done.stderr
    data_dir, version, missing = done.stdout.split("\n")[:3]
    assert data_dir.startswith(str(inst.venv)) and data_dir.endswith("jawcore/data")
    assert version == tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert missing == "[]"


def test_robot_from_the_wheel(inst):
    done = inst.run("robot")
    assert done.returncode == 0, done.stderr
    first = done.stdout.splitlines()[0]
    assert str(inst.venv) in first and "jawcore/data/robot.toml" in first, first


def test_replay_a_shipped_scenario_from_the_wheel(inst):
    """The fuzzy 10 N step (Fig. 13) from the installed scenario: it settles on the reference
    force (the physics says the fuzzy-tuned loop has no steady-state error)."""
    scenario = inst.python_code("import jawlab; print(jawlab.data_file('scenarios', 'fuzzy-10N.toml'))").stdout.strip()
    assert scenario.startswith(str(inst.venv))
    done = inst.run("replay", scenario, "--out", "r")
    assert done.returncode == 0, done.stderr
    metrics = json.loads((inst.empty / "r" / "metrics.json").read_text())
    assert abs(metrics["steady_state_error_n"]) < 0.01 and metrics["reference_force_n"] == 10.0
    assert {p.name for p in (inst.empty / "r").iterdir()} >= {"replay.parquet", "metrics.json", "replay.rrd"}


def readme_example() -> str:
    """The README's Python example that calls jawlab.process (its code block, verbatim)."""
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    return next(b for b in blocks if "jawlab.process(" in b)


def test_the_readme_python_example_equals_the_command_line(inst, tmp_path, marker_set):
    """The README's three lines, run with the installed jawlab on a C3D of a known chewing: the
    same workspace.csv as `jawlab process trial.c3d --set filter.window_samples=9` writes, the
    custom window used, and the opening the truth has (the synthetic jaw opens 18 mm at the incisor)."""
    from capture.c3d import write_c3d
    from capture.trajectories import MarkerTrajectories
    from pipeline import files, tables
    from tests.pipeline import synthetic

    example = readme_example()
    assert len(example.strip().splitlines()) == 3, example
    s = synthetic.make(marker_set, rate_hz=100.0, seconds=4.0, seed=7)
    write_c3d(tmp_path / "trial.c3d", MarkerTrajectories(marker_set.names, s.time_s, s.positions, rate_hz=100.0))
    done = inst.python_code(example + 'print("|", result.workspace.loc["min", "z_mm"], result.jaw.pose.shape)\n',
                            cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    z_min, shape = done.stdout.rsplit("|", 1)[1].split(None, 1)
    assert shape.strip() == f"({len(s.time_s)}, 6)"
    cli = inst.run("process", "trial.c3d", "--set", "filter.window_samples=9", "--out", "cli", cwd=tmp_path)
    assert cli.returncode == 0, cli.stderr
    lines = [[line for line in (tmp_path / d / "workspace.csv").read_text().splitlines() if not line.startswith("#")]
             for d in ("trial-out", "cli")]
    assert lines[0] == lines[1] and len(lines[0]) == 3
    assert "9 samples" in files.parquet_metadata(tmp_path / "trial-out" / "jaw_pose.parquet")["smoothing"]
    workspace = tables.read_workspace_csv(tmp_path / "trial-out" / "workspace.csv")
    assert float(z_min) == pytest.approx(workspace.loc["min", "z_mm"], abs=1e-4)
    assert workspace.loc["min", "z_mm"] == pytest.approx(-18.0, abs=0.3)
