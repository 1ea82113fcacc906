"""`jawlab demo`: the whole chain on the sample, one demo.rrd.

The demo runs once per test session (`demo_output`, shared with test_viewer.py), as a user
runs it: from the wheel installed in a fresh venv (tests/installed.py), in an empty folder,
`jawlab demo --out d --seconds DEMO_SECONDS` (the three sample subjects shortened: the same
chain, less footage, so the tests stay quick); `make demo` runs them at full length. Its
files are checked against each other: each session copied into demo.rrd has as many rows
as the tables `jawlab process` wrote, the robot as many as replay.parquet, and every .rrd
verifies. The demo's last stage (writing demo.rrd) interrupted leaves it complete or absent.
"""

from __future__ import annotations

import json
import re
import shutil
import signal
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline import demo, tables
from pipeline.files import parquet_metadata
from pipeline.rerun_log.readback import read_rrd, timelines, verify
from tests import figures
from tests.installed import installed
from tests.pipeline.interrupt import interrupt_while_logging, pause_after

pytestmark = pytest.mark.slow  # one demo run, about 25-40 s on 2 cores, shared by all tests here

DEMO_SECONDS = figures.DEMO_SECONDS  # 2.5
_CACHE: dict = {}


def demo_output(tmp_path_factory) -> tuple[Path, str]:
    """Run `jawlab demo` once (installed, shortened subjects): its folder and what it printed."""
    if "run" not in _CACHE:
        inst = installed(tmp_path_factory)
        t0 = time.perf_counter()
        done = inst.run("demo", "--out", "d", "--seconds", str(DEMO_SECONDS), timeout=1800)
        _CACHE["seconds"] = time.perf_counter() - t0
        _CACHE["run"] = (done.returncode, inst.empty / "d", done.stdout, done.stderr)
    code, out, text, err = _CACHE["run"]
    assert code == 0, text + err
    return out, text


def demo_seconds(tmp_path_factory) -> float:
    """How long that one demo run took (s, wall), e.g. to spread interrupts over a run."""
    demo_output(tmp_path_factory)
    return _CACHE["seconds"]


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out, text = demo_output(tmp_path_factory)
    return out, text, read_rrd(out / "demo.rrd")


def _subjects(out: Path) -> list[str]:
    return sorted(p.name for p in (out / "processed").iterdir())


def test_demo_prints_the_pooled_table_beside_the_papers(demo_run):
    out, text, _ = demo_run
    assert "pooled over 3 sessions" in text
    assert "paper Table III" in text and "jawlab" in text
    assert "rerun d/demo.rrd" in text  # the folder as the user named it
    pooled = tables.read_workspace_csv(out / "workspace.csv")
    for name in _subjects(out):  # the pooled range holds every session's range
        one = tables.read_workspace_csv(out / "processed" / name / "workspace.csv")
        assert (pooled.loc["min"] <= one.loc["min"] + 1e-9).all() and (pooled.loc["max"] >= one.loc["max"] - 1e-9).all()


def test_every_recording_the_demo_wrote_verifies(demo_run):
    out, _, _ = demo_run
    files = sorted(out.rglob("*.rrd"))
    assert out / "demo.rrd" in files and out / "replay" / "replay.rrd" in files
    assert len([f for f in files if f.name == "process.rrd"]) == 3
    for f in files:
        ok, output = verify(f)
        assert ok, f"{f}: {output}"
    assert list(out.rglob(".*.part")) == []


def _recorded_text(path: Path) -> str:
    """What a file records, decoded: a recording's every component and property, a Parquet
    file's schema metadata and string columns, any other file's bytes."""
    if path.suffix == ".rrd":
        import rerun.chunk as rrc

        return " ".join(str(c.to_record_batch().to_pylist()) for c in rrc.RrdReader(str(path)).stream())
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        table = pq.read_table(path)
        return str(table.schema.metadata) + str([c.to_pylist() for c in table.columns if str(c.type) == "string"])
    return path.read_bytes().decode("utf-8", errors="replace")


def test_every_path_the_demo_records_names_its_folder(demo_run):
    """The demo is one set staged in a hidden folder: no file of it names that folder (metadata,
    provenance, manifests, reports, the recordings' panels); they name d/, where it ends up."""
    out, _, _ = demo_run
    files = [p for p in out.rglob("*") if p.is_file() and p.suffix != ".mp4"]
    assert len(files) > 60
    staged = [str(p.relative_to(out)) for p in files if ".jawlab-staging" in _recorded_text(p)]
    assert staged == []
    for name in _subjects(out):  # `jawlab demo --out d`: d/sessions/<name>, as the user named the folder
        assert f"d/sessions/{name}/session.toml [processing]" in _recorded_text(out / "processed" / name / "process.rrd")
        assert parquet_metadata(out / "processed" / name / "jaw_pose.parquet")["source"] == f"d/sessions/{name}"
    manifest = json.loads((out / ".jawlab-set.json").read_text())
    assert manifest["command"] == "demo" and "demo.rrd" in manifest["files"]
    assert all((out / f).is_file() for f in manifest["files"])


def test_every_warning_of_the_sessions_is_on_stderr(demo_run):
    """What each session's files record as warnings, the demo says on stderr, naming the session
    (the demo calls process() itself, which leaves the printing to the command)."""
    out, _, _ = demo_run
    err = _CACHE["run"][3]
    said = [line for line in err.splitlines() if line.startswith("jawlab demo: warning: ")]
    recorded = [f"jawlab demo: warning: {name}: {w}" for name in _subjects(out)
                for w in json.loads(parquet_metadata(out / "processed" / name / "jaw_pose.parquet")["warnings"])]
    assert recorded and said[:len(recorded)] == recorded


def test_demo_rrd_holds_each_session_as_processed(demo_run):
    out, _, e = demo_run
    assert timelines(out / "demo.rrd") == {"frame": "sequence", "time": "duration", "sim_time": "duration"}
    for name in _subjects(out):
        root = f"/subjects/{name}"
        markers = tables.read_markers(out / "processed" / name / "markers.parquet")
        assert e[f"{root}/world/markers"].num_rows == markers.n_frames
        pose = pd.read_parquet(out / "processed" / name / "jaw_pose.parquet")
        np.testing.assert_allclose(e[f"{root}/jaw/translation/filtered"].array("Scalars:scalars"),
                                   pose[["x_mm", "y_mm", "z_mm"]].to_numpy(), rtol=1e-12)
        session = out / "sessions" / name
        cams = sorted(p.stem for p in (session / "videos").glob("*.mp4"))
        assert cams
        for cam in cams:
            video = e[f"{root}/world/cameras/{cam}/image/video"]
            assert bytes(video.static["AssetVideo:blob"][0]) == (session / "videos" / f"{cam}.mp4").read_bytes()
            assert video.num_rows == markers.n_frames
            det = e[f"{root}/world/cameras/{cam}/image/detections"]
            assert det.num_rows == markers.n_frames
        assert e[f"{root}/world/mandible/mesh/mandible"].static


def test_demo_rrd_robot_replays_the_first_subjects_chewing_in_step(demo_run):
    out, _, e = demo_run
    table = pd.read_parquet(out / "replay" / "replay.parquet")
    force = e["/robot/force"]
    assert force.num_rows == len(table)
    np.testing.assert_allclose(force.array("Scalars:scalars"), table[["force_ref_n", "force_n"]].to_numpy())
    t_capture, _ = tables.read_jaw_pose(out / "trajectory" / "jaw_pose.parquet")  # what the robot replayed
    # on the capture's timeline the robot starts with the chewing it replays
    assert force.times("time")[0] * 1e-9 == pytest.approx(t_capture[0], abs=1e-6)
    assert (force.times("time") - force.times("sim_time")).std() < 1  # one constant offset (ns)
    assert "/workspace/pooled" in e


def test_demo_rrd_draws_the_scenarios_robot(demo_run, tmp_path):
    # a scenario with its own robot file: demo.rrd draws that robot, not data/robot.toml's
    from replay.robot import load_robot

    out, _, _ = demo_run
    robot_file = tmp_path / "robot.toml"
    robot_file.write_text((demo.DATA_DIR / "robot.toml").read_text().replace("radius_m = 0.12 ", "radius_m = 0.13 ", 1))
    scenario = tmp_path / "scenario.toml"
    scenario.write_text(f'robot_file = "{robot_file}"\n' + demo.DEMO_SCENARIO.read_text())
    first = _subjects(out)[0]
    path = demo._write_demo_rrd(tmp_path / "demo.rrd", [(first, out / "processed" / first)], scenario,
                                out / "replay", out / "trajectory", "table")
    joints = np.array(read_rrd(path)["/robot/base/joints"].static["Points3D:positions"], dtype=float)
    expected = load_robot(robot_file).base_points
    assert not np.allclose(expected, load_robot().base_points)
    np.testing.assert_allclose(joints.reshape(-1, 3), expected, atol=1e-6)


CHILD = pause_after("pipeline.rerun_log.compose:log_text", """
    from pathlib import Path
    from pipeline import demo
    out = Path(sys.argv[1])
    names = sorted(p.name for p in (out / "processed").iterdir())
    demo._write_demo_rrd(out / "demo.rrd", [(n, out / "processed" / n) for n in names], demo.DEMO_SCENARIO,
                         out / "replay", out / "trajectory", "pooled table")
""")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_demo_interrupted_while_writing_demo_rrd(demo_run, tmp_path, sig):
    out, _, _ = demo_run
    copy = tmp_path / "demo"
    shutil.copytree(out, copy, ignore=shutil.ignore_patterns("sessions"))
    (copy / "demo.rrd").unlink()  # a first run: absent before, absent after
    run = interrupt_while_logging(CHILD, [str(copy)], sig, (copy, ".demo.rrd.*.part"))
    assert run.parts_seen
    assert run.returncode != 0
    assert not (copy / "demo.rrd").exists()
    if sig != signal.SIGKILL:
        assert list(copy.glob(".*.part")) == []


def test_the_robot_replays_the_longest_stretch_with_a_pose(demo_run):
    out, text, _ = demo_run
    from pipeline.gaps import gap_runs

    name = re.search(r"\[replay of (\S+)'s chewing", text).group(1)
    t, pose = tables.read_jaw_pose(out / "trajectory" / "jaw_pose.parquet")
    t_all, pose_all = tables.read_jaw_pose(out / "processed" / name / "jaw_pose.parquet")
    a = int(np.searchsorted(t_all, t[0]))
    np.testing.assert_allclose(pose, pose_all[a:a + len(t)], rtol=1e-12)
    assert np.isfinite(pose).all()
    for other in _subjects(out):
        _, p = tables.read_jaw_pose(out / "processed" / other / "jaw_pose.parquet")
        assert max(b - a for a, b in gap_runs(np.isfinite(p).all(axis=1))) <= len(t)


def test_demo_refuses_a_bad_duration_before_writing_anything(tmp_path, capsys):
    from pipeline.cli import main

    assert main(["demo", "--out", str(tmp_path / "d"), "--seconds", "0"]) == 2
    assert "--seconds 0: must be a positive number" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize("figure", figures.DEMO_FIGURES, ids=["figure_calibration", "figure_pose", "figure_workspace"])
def test_demo_figure_within_its_pin_and_in_the_readme(demo_run, figure):
    """The sample sessions' README rows (calibration beside the true rig, jaw pose and workspace
    beside the truth) at about 1.5x what this demo measures (tests/figures.py)."""
    out, _, _ = demo_run
    figures.check(figure, figure.measure(out), figures.PINS_DEMO)
