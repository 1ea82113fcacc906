"""`jawlab export`: a processed sample session as TRC, OpenSim .mot, C3D and CSV, read back by
OpenSim itself (the TRC and the motions), ezc3d and pandas, and processed again."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest

from capture.c3d import read_c3d
from capture.formats.trc import read_trc
from pipeline import cli, tables
from pipeline.export import MOT_COORDINATES
from pipeline.files import parquet_metadata


@pytest.fixture(scope="module")
def processed(rendered_session, tmp_path_factory):
    """The shared rendered session calibrated and processed, and exported (all four kinds)."""
    root = tmp_path_factory.mktemp("export")
    folder = root / "session"
    shutil.copytree(rendered_session.folder, folder)
    out = root / "out"
    assert cli.main(["process", str(folder), "--out", str(out)]) == 0
    assert cli.main(["export", str(out)]) == 0
    return out


def test_export_writes_one_set(processed):
    export = processed / "export"
    names = {"markers.trc", "jaw_pose.mot", "jaw_pose_raw.mot", "markers.c3d", "jaw_pose.csv",
             "jaw_pose_raw.csv", "muscles.csv", "export.json"}
    manifest = json.loads((export / ".jawlab-set.json").read_text())
    assert set(manifest["files"]) == names and manifest["command"] == "export"
    info = json.loads((export / "export.json").read_text())
    assert info["trc_missing"] == "nan" and info["dropped_frames"]["markers.trc"] == 0
    assert not [p for p in processed.iterdir() if ".jawlab-staging" in p.name]


def _opensim_vec3(path):
    import opensim

    table = opensim.TimeSeriesTableVec3(str(path))
    m = table.getMatrix()
    values = np.array([[[m.getElt(i, j)[k] for k in range(3)] for j in range(m.ncol())] for i in range(m.nrow())])
    return table, np.array(table.getIndependentColumn()), list(table.getColumnLabels()), values


def test_opensim_reads_the_trc_as_ours(processed):
    pytest.importorskip("opensim")
    markers = tables.read_markers(processed / "markers.parquet")
    table, time_s, names, values = _opensim_vec3(processed / "export" / "markers.trc")
    assert names == list(markers.names) and table.getTableMetaDataAsString("Units") == "mm"
    np.testing.assert_allclose(time_s, markers.time_s, atol=5e-7)
    np.testing.assert_array_equal(np.isnan(values), np.isnan(markers.positions))
    assert np.nanmax(np.abs(values * 1e-3 - markers.positions)) < 1e-9  # 6 decimals of mm


def test_opensim_reads_the_motion_as_ours(processed):
    opensim = pytest.importorskip("opensim")
    for stem in ("jaw_pose", "jaw_pose_raw"):
        time_s, pose = tables.read_jaw_pose(processed / f"{stem}.parquet")
        table = opensim.TimeSeriesTable(str(processed / "export" / f"{stem}.mot"))
        assert list(table.getColumnLabels()) == list(MOT_COORDINATES)
        assert table.getTableMetaDataAsString("inDegrees") == "yes"
        m = table.getMatrix()
        values = np.array([[m.getElt(i, j) for j in range(m.ncol())] for i in range(m.nrow())])
        np.testing.assert_allclose(np.array(table.getIndependentColumn()), time_s, atol=5e-7)
        ours = np.hstack([pose[:, :3], np.degrees(pose[:, 3:])])  # m and degrees
        np.testing.assert_array_equal(np.isnan(values), np.isnan(ours))
        assert np.nanmax(np.abs(values - ours) / np.maximum(np.abs(ours), 1e-3)) < 1e-9


def test_csv_for_spreadsheets(processed):
    time_s, pose = tables.read_jaw_pose(processed / "jaw_pose.parquet")
    table = pd.read_csv(processed / "export" / "jaw_pose.csv")
    assert list(table.columns) == list(tables.POSE_COLUMNS)
    np.testing.assert_allclose(tables.pose_from_columns(table), pose, rtol=1e-9, atol=1e-15)
    t, names, lengths = tables.read_muscles(processed / "muscles.parquet")
    m = pd.read_csv(processed / "export" / "muscles.csv")
    assert list(m.columns) == ["time_s", *names]
    np.testing.assert_allclose(m[list(names)].to_numpy() * 1e-3, lengths, rtol=1e-9)


def _process_again(markers, processed):
    """The stages run again on exported markers, with the marker set, rest segment and settings
    the original run recorded (what --markers/--rest/--config would give on the command line)."""
    from capture.markerset import parse_marker_set
    from pipeline import muscles
    from pipeline.paths import DATA_DIR
    from pipeline.process import process_markers
    from pipeline.process_config import load_processing_config, with_overrides

    path = processed / "markers.parquet"
    meta = parquet_metadata(path)
    marker_set = parse_marker_set(meta["marker_set_toml"], f"{path} (metadata 'marker_set_toml')")
    config = with_overrides(load_processing_config(), json.loads(meta.get("processing") or "{}"), "recorded")
    result = process_markers(markers, marker_set, muscles.load_muscles(DATA_DIR / "muscles.toml"), config,
                             "export", tuple(json.loads(meta["rest_s"])), "recorded")
    return result.pose_raw if hasattr(result, "pose_raw") else result.jaw.pose_raw  # the result's two layouts


@pytest.mark.parametrize("name", ["markers.trc", "markers.c3d"])
def test_exported_markers_processed_again_give_the_same_jaw_pose(processed, name):
    path = processed / "export" / name
    markers = read_trc(path).markers if name.endswith(".trc") else read_c3d(path)
    pose_raw = _process_again(markers, processed)
    # a TRC or C3D file carries no confidence (each seen sample weighs 1 in the body fits): the
    # same markers from markers.parquet, weighed so, give the pose to compare with
    recorded = tables.read_markers(processed / "markers.parquet")
    recorded.confidence = np.isfinite(recorded.positions).all(axis=-1).astype(float)
    original = _process_again(recorded, processed)
    assert np.isfinite(original).all()
    err = np.abs(pose_raw - original)
    assert err[:, :3].max() * 1e3 < 1e-3 and np.degrees(err[:, 3:]).max() < 1e-3, (err[:, :3].max() * 1e3,
                                                                                   np.degrees(err[:, 3:]).max())


def test_export_again_keeps_the_users_files(processed):
    (processed / "export" / "notes.txt").write_text("mine\n")
    assert cli.main(["export", str(processed), "--mot"]) == 0
    export = processed / "export"
    assert (export / "notes.txt").read_text() == "mine\n"
    assert (export / "jaw_pose.mot").is_file() and not (export / "markers.trc").exists()
    assert cli.main(["export", str(processed)]) == 0  # the whole set again, for the other tests' order
