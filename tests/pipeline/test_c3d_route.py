"""A C3D file and the session route agree (issue 10): the shared rendered session (100 Hz) processed
as a session with `--set filter.window_samples=9`; its reconstructed markers (markers.parquet)
written as a C3D file with a Vicon-style "T1:" label prefix (capture.c3d.write_c3d, ezc3d, mm),
and that processed with the session's marker set, once with `--rest 0,0.8 --set
filter.window_samples=9` and once with a `--config` file carrying the same settings. Each
C3D route's workspace must be the session route's within 0.3 mm / 0.1 deg; and the settings
they ran with are recorded as given (a layer that is not applied cannot pass by luck: the
paper's 200-sample window gives another workspace, checked too)."""

from __future__ import annotations

import json
import shutil
import tomllib

import numpy as np
import pytest

from capture.c3d import read_c3d, write_c3d
from capture.trajectories import MarkerTrajectories
from pipeline import cli, tables
from pipeline.files import parquet_metadata

CONFIG = """# a lab's processing settings for its 100 Hz recordings
[rest]
duration_s = 0.8
[filter]
window_samples = 9
"""


@pytest.fixture(scope="module")
def routes(rendered_session, tmp_path_factory):
    root = tmp_path_factory.mktemp("c3d_route")
    session = root / "session"
    shutil.copytree(rendered_session.folder, session)
    assert cli.main(["process", str(session), "--set", "filter.window_samples=9", "--out", str(root / "by_session")]) == 0
    markers = tables.read_markers(root / "by_session/markers.parquet")
    c3d = root / "trial.c3d"
    write_c3d(c3d, MarkerTrajectories(tuple(f"T1:{n}" for n in markers.names), markers.time_s, markers.positions,
                                      rate_hz=markers.rate_hz))
    (root / "lab.toml").write_text(CONFIG)
    ms = str(session / "markers.toml")
    runs = {
        "set": ["--rest", "0,0.8", "--set", "filter.window_samples=9"],
        "config": ["--config", str(root / "lab.toml")],
        "paper": ["--rest", "0,0.8"],
    }
    for name, options in runs.items():
        assert cli.main(["process", str(c3d), "--markers", ms, *options, "--out", str(root / f"by_c3d_{name}")]) == 0
    return root, markers, c3d


def _workspace(folder):
    return tables.read_workspace_csv(folder / "workspace.csv").to_numpy(dtype=float)


def test_the_c3d_holds_the_sessions_markers(routes):
    root, markers, c3d = routes
    back = read_c3d(c3d)
    assert back.names == tuple(f"T1:{n}" for n in markers.names)
    assert np.array_equal(np.isnan(back.positions), np.isnan(markers.positions))
    assert np.nanmax(np.abs(back.positions - markers.positions)) < 1e-6  # float32 mm


@pytest.mark.parametrize("route", ["set", "config"])
def test_the_c3d_route_gives_the_session_routes_workspace(routes, route):
    root, _, _ = routes
    session, by_c3d = _workspace(root / "by_session"), _workspace(root / f"by_c3d_{route}")
    diff = np.abs(by_c3d - session)
    print(f"\nC3D ({route}) vs session route, largest workspace difference: {diff[:, :3].max():.1e} mm, "
          f"{diff[:, 3:].max():.1e} deg")
    assert (diff[:, :3] <= 0.3).all() and (diff[:, 3:] <= 0.1).all(), diff
    meta = parquet_metadata(root / f"by_c3d_{route}" / "jaw_pose.parquet")
    assert tomllib.loads(meta["processing_settings"])["filter"]["window_samples"] == 9
    layers = json.loads(meta["processing_layers"])
    assert any(("lab.toml" if route == "config" else "--set") in layer for layer in layers), layers
    assert "moving average of 9 samples" in meta["smoothing"]
    rest = json.loads(parquet_metadata(root / f"by_c3d_{route}" / "markers.parquet")["rest_s"])
    assert rest == pytest.approx([0.0, 0.8])
    _, raw_session = tables.read_jaw_pose(root / "by_session/jaw_pose_raw.parquet")
    _, raw_c3d = tables.read_jaw_pose(root / f"by_c3d_{route}" / "jaw_pose_raw.parquet")
    assert np.array_equal(np.isnan(raw_c3d), np.isnan(raw_session))


def test_the_papers_window_gives_another_workspace(routes):
    """The comparison can fail: without the window setting the C3D route's workspace is not the session's."""
    root, _, _ = routes
    diff = np.abs(_workspace(root / "by_c3d_paper") - _workspace(root / "by_session"))
    print(f"\nC3D with the paper's 200-sample window vs session route with 9: {diff[:, :3].max():.2f} mm, "
          f"{diff[:, 3:].max():.2f} deg")
    assert diff[:, :3].max() > 1.0 and diff[:, 3:].max() > 1.0
