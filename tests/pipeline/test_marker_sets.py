"""Marker sets with any number of markers per body (issue 10, part 2), on a real C3D file: the
tennis serve of kineticstoolkit (gap-free, 50 Hz), with its four head markers as one body and
four thorax markers as the other, in a marker set without anatomical positions. The jaw
rotation `jawlab process --markers` gives is checked against an all-marker Kabsch fit of each
body written here with scipy (Rotation.align_vectors); with 3 of the 4 markers per body, the
figure it reaches is pinned."""

from __future__ import annotations

import json

import numpy as np
import pytest

from capture.c3d import read_c3d
from pipeline import cli, tables
from pipeline.files import parquet_metadata
from tests.pipeline.kabsch_oracle import align as _align
from tests.pipeline.kabsch_oracle import procrustes as _procrustes

SKULL = ["LFHD", "RFHD", "LBHD", "RBHD"]
MANDIBLE = ["C7", "CLAV", "STRN", "T10"]
# The neck is not a jaw, nor the thorax a bone: relax the rest check and the wrong-label gate
# (the comparison is with the same all-marker fit, which holds for any shape).
LOOSE = ["--rest", "auto", "--set", "rest.max_rms_mm=1", "--set", "bodies.max_fit_residual_mm=30"]


def _marker_set(skull, mandible) -> str:
    lines = ['reference_name = "the thorax markers\' centroid"']
    for body, names in (("skull", skull), ("mandible", mandible)):
        lines += [f'[[marker]]\nname = "{n}"\nbody = "{body}"' for n in names]
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def tennis(shared_data, tmp_path_factory):
    path = shared_data / "real/kineticstoolkit-c3d/kinematics_tennis_serve.c3d"
    folder = tmp_path_factory.mktemp("four")
    (folder / "ms44.toml").write_text(_marker_set(SKULL, MANDIBLE))
    (folder / "ms33.toml").write_text(_marker_set(SKULL[:3], MANDIBLE[:3]))
    traj = read_c3d(path, required=[f"Derrick:{n}" for n in SKULL + MANDIBLE])
    return path, folder, traj


def _oracle_rotation(traj, rest):
    x = traj.positions
    shape = _procrustes(x[rest])
    skull, mandible = shape[:4], shape[4:]
    rel = [(_align(skull, f[:4]).inv() * _align(mandible, f[4:])) for f in x]
    return np.degrees(np.array([r.as_euler("xyz") for r in rel]))


def test_four_and_four_equals_an_all_marker_kabsch_fit(tennis, capsys):
    path, folder, traj = tennis
    out = folder / "out44"
    assert cli.main(["process", str(path), "--markers", str(folder / "ms44.toml"), *LOOSE, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "no anatomical frame" in printed and "ignored: Derrick:LANK" in printed
    time_s, raw = tables.read_jaw_pose(out / "jaw_pose_raw.parquet")
    start, duration = json.loads(parquet_metadata(out / "markers.parquet")["rest_s"])
    t = traj.time_s - traj.time_s[0]
    rest = (t >= start) & (t < start + duration)
    expected = _oracle_rotation(traj, rest)
    ok = np.isfinite(raw).all(axis=1)
    assert ok.all()
    err = np.degrees(raw[:, 3:]) - expected
    rms = np.sqrt(np.mean(err ** 2, axis=0))
    print("4+4 vs all-marker Kabsch, RMS deg:", rms, "range of the motion deg:", np.ptp(expected, axis=0))
    assert (rms <= 0.01).all(), rms
    assert np.ptp(expected, axis=0).max() > 20  # the neck did turn: not a trivial comparison
    assert "no anatomical frame" in parquet_metadata(out / "jaw_pose.parquet")["anatomical_frame"]
    assert not (out / "muscles.parquet").exists()


def test_three_of_the_four_markers(tennis, capsys):
    path, folder, traj = tennis
    out = folder / "out33"
    assert cli.main(["process", str(path), "--markers", str(folder / "ms33.toml"), *LOOSE, "--out", str(out)]) == 0
    _, raw = tables.read_jaw_pose(out / "jaw_pose_raw.parquet")
    start, duration = json.loads(parquet_metadata(out / "markers.parquet")["rest_s"])
    t = traj.time_s - traj.time_s[0]
    expected = _oracle_rotation(traj, (t >= start) & (t < start + duration))
    rms = np.sqrt(np.nanmean((np.degrees(raw[:, 3:]) - expected) ** 2, axis=0))
    print("3+3 vs the 4+4 all-marker Kabsch fit, RMS deg:", rms)
    # Measured 3.21, 3.08, 6.10 deg: the thorax's skin markers are far from rigid (a serve bends it),
    # so the frame three of them span turns differently from the four's; pinned at 1.5x.
    assert (rms <= 1.5 * np.array([3.21, 3.08, 6.10])).all(), rms


def test_process_rrd_draws_no_bones_on_the_clusters_frames(tennis):
    """Without anatomical positions {H} and {M} are the clusters' frames: process.rrd carries the
    two frames and the markers but no bone mesh (the jaw model's would sit wrong there), and its
    report panel says why. The same run with the default six-marker set draws them (test_rerun_process)."""
    from pipeline.rerun_log.readback import read_rrd
    from pipeline.rerun_log.session import NO_ANATOMY_NOTE

    path, folder, _ = tennis
    out = folder / "rrd44"
    assert cli.main(["process", str(path), "--markers", str(folder / "ms44.toml"), *LOOSE, "--out", str(out)]) == 0
    entities = read_rrd(out / "process.rrd")
    assert [e for e in entities if "/mesh" in e] == []
    assert entities["/world/skull"].num_rows > 0 and entities["/world/mandible"].num_rows > 0
    assert entities["/world/markers"].num_rows > 0
    report = entities["/workspace/notes"].static["TextDocument:text"][0]
    assert NO_ANATOMY_NOTE in report
