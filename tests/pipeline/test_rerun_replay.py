"""`jawlab replay` writes replay.rrd: read back (strict mode on while logging), its robot
entities match replay.parquet of the same run row for row, it verifies, and an interrupted
run leaves it complete or absent."""

from __future__ import annotations

import io
import signal
from contextlib import redirect_stdout

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from pipeline import cli
from pipeline.rerun_log.readback import read_rrd, timelines, verify
from tests.pipeline.interrupt import interrupt_while_logging, pause_after


@pytest.fixture(scope="module")
def replayed(tmp_path_factory, data_dir):
    out = tmp_path_factory.mktemp("replay_rrd") / "out"
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert cli.main(["replay", str(data_dir / "scenarios" / "fuzzy-10N.toml"), "--out", str(out)]) == 0
    return out, buf.getvalue(), read_rrd(out / "replay.rrd"), pd.read_parquet(out / "replay.parquet")


def test_replay_rrd_verifies_and_is_announced(replayed):
    out, stdout, _, _ = replayed
    ok, output = verify(out / "replay.rrd")
    assert ok, output
    assert f"rerun {out / 'replay.rrd'}" in stdout
    assert timelines(out / "replay.rrd") == {"sim_time": "duration"}


def test_series_match_replay_parquet_row_for_row(replayed):
    _, _, e, table = replayed
    n = len(table)
    legs = [f"leg_length_{i}_mm" for i in range(1, 7)]
    forces = [f"leg_force_{i}_n" for i in range(1, 7)]
    for path, cols in (("/robot/leg_lengths", legs), ("/robot/leg_forces", forces),
                       ("/robot/z", ["ref_z_mm", "mod_z_mm", "z_mm"]), ("/robot/force", ["force_ref_n", "force_n"]),
                       ("/robot/gain", ["gain"])):
        series = e[path]
        assert series.num_rows == n, path
        np.testing.assert_allclose(series.array("Scalars:scalars"), table[cols].to_numpy(), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(series.times("sim_time") * 1e-9, table["time_s"], atol=1e-9)


def test_platform_and_legs_in_3d(replayed, data_dir):
    from replay.robot import load_robot

    _, _, e, table = replayed
    robot = load_robot(data_dir / "robot.toml")
    platform = e["/robot/platform"]
    rows = platform.num_rows
    step = round(len(table) / rows)
    sel = table.iloc[::step]
    assert len(sel) == rows
    np.testing.assert_allclose(np.array(platform.column("Transform3D:translation")).reshape(-1, 3),
                               sel[["x_mm", "y_mm", "z_mm"]].to_numpy() * 1e-3, atol=1e-7)
    R = Rotation.from_quat(np.array(platform.column("Transform3D:quaternion")).reshape(-1, 4)).as_matrix()
    expected = Rotation.from_euler("xyz", np.radians(sel[["rx_deg", "ry_deg", "rz_deg"]].to_numpy())).as_matrix()
    np.testing.assert_allclose(R, expected, atol=1e-6)
    strips = np.array(e["/robot/legs"].column("LineStrips3D:strips"))
    drawn = np.linalg.norm(strips[:, :, 1] - strips[:, :, 0], axis=-1) * 1e3
    np.testing.assert_allclose(drawn, sel[[f"leg_length_{i}_mm" for i in range(1, 7)]].to_numpy(), atol=1e-3)
    np.testing.assert_allclose(e["/robot/base/joints"].static["Points3D:positions"], robot.base_points, atol=1e-7)
    surface = e["/robot/contact_surface"].static["Boxes3D:centers"][0][2]
    from pipeline.files import parquet_metadata

    out = replayed[0]
    assert surface == pytest.approx(float(parquet_metadata(out / "replay.parquet")["surface_z_m"]), abs=1e-6)


CHILD = pause_after("pipeline.rerun_log.robot:log_robot_run")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_interrupted_replay_keeps_the_earlier_recording(replayed, tmp_path, data_dir, sig):
    import shutil

    out = tmp_path / "out"
    shutil.copytree(replayed[0], out)
    before = (out / "replay.rrd").read_bytes()
    run = interrupt_while_logging(CHILD, ["replay", str(data_dir / "scenarios" / "fuzzy-10N.toml"), "--out", str(out)],
                                  sig, (tmp_path, ".out.*.jawlab-staging/.replay.rrd.*.part"))
    assert run.parts_seen
    assert run.returncode != 0
    assert (out / "replay.rrd").read_bytes() == before
    assert verify(out / "replay.rrd")[0]
    if sig != signal.SIGKILL:  # the staged set is gone; the earlier set untouched
        assert list(out.glob(".*.part")) == [] and list(tmp_path.glob(".out.*")) == []
