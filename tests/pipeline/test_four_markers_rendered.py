"""A rendered 4 + 4 recording (issue 10, part 2): the virtual rig films a face with four skull and
four mandible markers (tests/data/marker_sets/face_4x4.toml), `jawlab process SESSION --markers`
reconstructs and processes it, and the jaw rotation is checked against an all-marker Kabsch fit
of each body written with scipy (Rotation.align_vectors, tests/pipeline/kabsch_oracle.py) on the reconstructed markers; the
pose against the rig's truth with all four markers per body and with three of them."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest

from capture.markerset import load_marker_set, marker_set_toml
from pipeline import cli, tables
from pipeline.files import parquet_metadata
from pipeline.synth_session import synthesize
from tests.conftest import RENDERED_SUBJECT, ROOT
from tests.pipeline.kabsch_oracle import align, procrustes

FOUR = ROOT / "tests/data/marker_sets/face_4x4.toml"
EXTRA = ("nose_bridge", "chin_left")  # the markers face_4x4.toml adds to data/markers.toml's six

# The shared rendered session's subject (tests/conftest.py: T1, 2 s at 100 Hz, rest 0.8 s, a clench
# and a grind) wearing the 4 + 4 set.
SUBJECT = 'marker_set = "face_4x4.toml"\n' + RENDERED_SUBJECT


def _oracle_rotation(markers, marker_set, rest):
    """(F, 3) deg, x-y-z Euler angles of the mandible in the skull frame, in the anatomical frame,
    from all of each body's markers: the rest frames' mean shape of all markers is the template,
    the marker set's positions fitted onto it place the anatomical frame. NaN where a marker is
    missing."""
    x = markers.positions[:, [markers.names.index(n) for n in marker_set.names]]
    full = np.isfinite(x).all(axis=(1, 2))
    shape = procrustes(x[rest & full], iterations=10)
    D = align(marker_set.positions, shape)  # anatomical frame -> the shape's coordinates
    skull = np.array([b == "skull" for b in marker_set.bodies])
    out = np.full((len(x), 3), np.nan)
    for f in np.flatnonzero(full):
        S, M = align(shape[skull], x[f, skull]), align(shape[~skull], x[f, ~skull])
        out[f] = (D.inv() * S.inv() * M * D).as_euler("xyz", degrees=True)
    return out


def _rms_per_dof(pose, truth):
    ok = np.isfinite(pose).all(axis=1)
    rms = np.sqrt(np.mean((pose[ok] - truth[ok]) ** 2, axis=0))
    return np.r_[rms[:3] * 1e3, np.degrees(rms[3:])]


@pytest.fixture(scope="module")
def four(tmp_path_factory):
    """The rendered 4 + 4 session processed with --markers (its digitised 4 + 4 set), and its
    markers.parquet processed again with --markers naming three of the four per body."""
    root = tmp_path_factory.mktemp("four_rendered")
    shutil.copyfile(FOUR, root / "face_4x4.toml")
    (root / "subject.toml").write_text(SUBJECT)
    session = root / "session"
    synthesize(root / "subject.toml", session)
    digitised = load_marker_set(session / "markers.toml")
    assert len(digitised) == 8 and digitised.layout == "digitised"
    shutil.copyfile(session / "markers.toml", root / "lab-4x4.toml")
    keep = [k for k, n in enumerate(digitised.names) if n not in EXTRA]
    three = replace(digitised, names=tuple(digitised.names[k] for k in keep),
                    bodies=tuple(digitised.bodies[k] for k in keep), positions=digitised.positions[keep],
                    diameters=digitised.diameters[keep])
    (root / "lab-3x3.toml").write_text(marker_set_toml(three, "three of the four markers per body"))
    out44, out33 = root / "out44", root / "out33"
    assert cli.main(["process", str(session), "--markers", str(root / "lab-4x4.toml"), "--out", str(out44)]) == 0
    assert cli.main(["process", str(out44 / "markers.parquet"), "--markers", str(root / "lab-3x3.toml"),
                     "--out", str(out33)]) == 0
    _, truth = tables.read_jaw_pose(session / "truth/jaw_pose.parquet")
    return root, session, digitised, truth, out44, out33


def _rest(out, markers):
    start, duration = json.loads(parquet_metadata(out / "markers.parquet")["rest_s"])
    t = markers.time_s - markers.time_s[0]
    return (t >= start) & (t < start + duration)


def test_four_and_four_equals_an_all_marker_kabsch_fit(four):
    root, session, digitised, truth, out44, _ = four
    markers = tables.read_markers(out44 / "markers.parquet")
    expected = _oracle_rotation(markers, digitised, _rest(out44, markers))
    _, raw = tables.read_jaw_pose(out44 / "jaw_pose_raw.parquet")
    both = np.isfinite(expected).all(axis=1) & np.isfinite(raw).all(axis=1)
    assert both.mean() > 0.85  # frames with all eight markers reconstructed
    rms = np.sqrt(np.mean((np.degrees(raw[both, 3:]) - expected[both]) ** 2, axis=0))
    print(f"\n4+4 vs an all-marker Kabsch fit (scipy), {both.sum()} frames, RMS deg: {rms}")
    assert (rms <= 0.01).all(), rms
    assert np.ptp(expected[both], axis=0)[1] > 8  # the mouth did open: not a trivial comparison
    assert "digitised on this subject" in parquet_metadata(out44 / "jaw_pose.parquet")["anatomical_frame"]
    # and against the rig's truth: the pipeline's target (0.2 mm / 0.1 deg RMS per DOF) with room
    error = _rms_per_dof(raw, truth)
    print("4+4 vs the truth, RMS mm mm mm deg deg deg:", error)
    # Measured 0.043 0.021 0.018 mm, 0.017 0.043 0.033 deg (mostly the anatomical frame's error from
    # the 0.3 mm digitising, about the same with three markers); pinned at 1.5x.
    assert (error <= 1.5 * np.array([0.043, 0.021, 0.018, 0.017, 0.043, 0.033])).all(), error


def test_three_of_the_four_markers(four):
    root, session, digitised, truth, out44, out33 = four
    markers = tables.read_markers(out44 / "markers.parquet")
    expected = _oracle_rotation(markers, digitised, _rest(out44, markers))
    assert set(json.loads(parquet_metadata(out33 / "markers.parquet")["ignored_markers"])) == set(EXTRA)
    _, raw = tables.read_jaw_pose(out33 / "jaw_pose_raw.parquet")
    both = np.isfinite(expected).all(axis=1) & np.isfinite(raw).all(axis=1)
    away = np.sqrt(np.mean((np.degrees(raw[both, 3:]) - expected[both]) ** 2, axis=0))
    error = _rms_per_dof(raw, truth)
    print(f"\n3+3 vs the 4+4 all-marker fit, RMS deg: {away}; vs the truth, RMS mm mm mm deg deg deg: {error}")
    # Measured: 3+3 is 0.0046 0.0235 0.0058 deg RMS off the 4+4 fit (a rigid face: the fourth marker
    # only averages the noise), and 0.056 0.023 0.018 mm, 0.020 0.041 0.035 deg off the truth, near
    # 4+4's (the anatomical frame's error dominates both); pinned at 1.5x.
    assert (away <= 1.5 * np.array([0.0046, 0.0235, 0.0058])).all(), away
    assert away.max() > 1e-4  # a different fit, not the same markers
    assert (error <= 1.5 * np.array([0.056, 0.023, 0.018, 0.020, 0.041, 0.035])).all(), error
