"""Jaw pose from markers against a known motion (tests/pipeline/synthetic.py)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jawcore.errors import InputError
from pipeline import jaw
from pipeline.rest import not_seen_at_rest
from tests.pipeline import synthetic


def _solve(marker_set, s, rest_s=0.45):
    templates = jaw.body_templates(s.positions, marker_set, jaw.rest_mask(s.time_s, 0.0, rest_s))
    poses = jaw.body_poses(s.positions, marker_set, templates)
    R, t = jaw.relative_transform(poses)
    return jaw.jaw_pose(R, t, marker_set.reference_point), templates, poses


def test_exact_markers_give_the_exact_pose_and_skull_frame(marker_set):
    s = synthetic.make(marker_set, placement_sd=0.0, noise_sd=0.0, seconds=4)
    pose, templates, poses = _solve(marker_set, s)
    assert np.abs(pose - s.pose).max() < 1e-9
    assert np.abs(poses.skull_R - s.skull_R).max() < 1e-9
    assert np.abs(poses.skull_t - s.skull_t).max() < 1e-9
    assert templates.anatomy_rms_m < 1e-9


def test_misplaced_markers_keep_the_rotation_angle_and_a_zero_rest_pose(marker_set):
    # Placement error moves the estimated anatomical frame, which conjugates the rotation:
    # its angle is unchanged, and rest is zero by construction.
    s = synthetic.make(marker_set, placement_sd=3e-3, noise_sd=0.0, seconds=4, seed=3)
    pose, templates, _ = _solve(marker_set, s)
    angle = lambda p: Rotation.from_euler("xyz", p[:, 3:]).magnitude()
    assert np.abs(angle(pose) - angle(s.pose)).max() < 1e-9
    rest = s.time_s < 0.45
    assert np.abs(pose[rest]).max() < 1e-9
    placed_rms = np.sqrt(np.mean(np.sum((s.placed - marker_set.positions) ** 2, 1)))
    assert 0.3 * placed_rms < templates.anatomy_rms_m <= placed_rms + 1e-9
    # Each body's template is the subject's own marker geometry (distances preserved).
    d = lambda q: np.linalg.norm(q[:, None] - q[None], axis=-1)
    assert np.abs(d(templates.skull) - d(s.placed[marker_set.index("skull")])).max() < 1e-9


def test_pose_accuracy_with_head_motion_and_noise(marker_set):
    s = synthetic.make(marker_set, placement_sd=1e-3, noise_sd=1e-5, seconds=6, seed=5)
    pose, _, poses = _solve(marker_set, s)
    err = pose - s.pose
    rms = np.sqrt(np.mean(err ** 2, axis=0))
    assert (rms[:3] * 1e3 <= 0.2).all(), rms[:3] * 1e3
    assert (np.degrees(rms[3:]) <= 0.1).all(), np.degrees(rms[3:])
    # Residuals are the noise: 3 markers, 6 DOF -> sqrt(3 * (3*3 - 6) / (3*3)) * sd per marker RMS.
    assert np.nanmean(poses.skull_rms_m) == pytest.approx(1e-5, rel=0.3)


def test_round_trip_pose_to_transform(marker_set):
    s = synthetic.make(marker_set, seconds=2)
    R, t = jaw.pose_to_transform(s.pose, marker_set.reference_point)
    assert np.abs(jaw.jaw_pose(R, t, marker_set.reference_point) - s.pose).max() < 1e-12


def test_opening_is_a_positive_rotation_about_y(marker_set):
    # The incisor moves down and back when the mandible turns +ry about a hinge behind it.
    hinge = np.array([-0.08, 0.0, 0.08])  # behind and above the incisor (jawlab frame)
    R = Rotation.from_euler("xyz", [[0, np.radians(10), 0]]).as_matrix()
    t = hinge - R[0] @ hinge
    pose = jaw.jaw_pose(R, t[None], marker_set.reference_point)
    assert pose[0, 0] < 0 and pose[0, 2] < 0 and pose[0, 4] > 0


def test_skull_markers_missing_for_a_stretch_give_nan_there_and_are_reported(marker_set):
    s = synthetic.make(marker_set, noise_sd=1e-5, seconds=4)
    skull = marker_set.index("skull")
    s.positions[300:360, skull[0]] = np.nan  # two skull markers left: no skull pose
    pose, _, _ = _solve(marker_set, s)
    assert np.isnan(pose[300:360]).all()
    assert np.isfinite(pose[:300]).all() and np.isfinite(pose[360:]).all()
    stretches = jaw.missing_stretches(pose, s.time_s)
    assert stretches == [(pytest.approx(s.time_s[300]), pytest.approx(s.time_s[359]), 60)]


def test_bad_marker_input_is_one_clear_error(marker_set):
    with pytest.raises(InputError, match=r"session\.c3d: has no markers chin, jaw_left of the marker set"):
        jaw.check_markers(["forehead_center", "forehead_left", "forehead_right", "jaw_right"], marker_set, "session.c3d")
    s = synthetic.make(marker_set, seconds=2)
    s.positions[:200, 4] = np.nan
    with pytest.raises(InputError, match="jaw_left not seen in the rest segment"):
        jaw.body_templates(s.positions, marker_set, jaw.rest_mask(s.time_s, 0, 0.45), "x")


def test_a_marker_missing_in_some_rest_frames_is_seen_at_rest(marker_set):
    # seen in most of the rest segment, lost in a few of its frames (an occluder): not "never seen"
    s = synthetic.make(marker_set, seconds=2)
    s.positions[10:13, 4] = np.nan
    rest = jaw.rest_mask(s.time_s, 0, 0.45)
    assert not_seen_at_rest(s.positions, rest, marker_set.names) == []
    templates = jaw.body_templates(s.positions, marker_set, rest, "x")
    assert np.isfinite(templates.mandible).all()


def test_a_wrong_label_is_dropped_not_fitted(marker_set):
    s = synthetic.make(marker_set, noise_sd=1e-5, seconds=3)
    templates = jaw.body_templates(s.positions, marker_set, jaw.rest_mask(s.time_s, 0.0, 0.45))
    bad = s.positions.copy()
    jl = marker_set.names.index("jaw_left")
    # Another blob, 12 mm in front. (Three markers only show a wrong one through the shape of
    # their triangle: a shift out of its plane changes the shape to second order only.)
    bad[200:240, jl] += [0.012, 0.0, 0.0]
    cleaned, dropped = jaw.reject_inconsistent(bad, marker_set, templates, 1e-3)
    mandible = marker_set.index("mandible")
    # Three markers cannot say which is wrong: the mandible is dropped there, the skull kept.
    assert dropped[200:240][:, mandible].all() and not dropped[:200].any() and not dropped[240:].any()
    assert not dropped[:, marker_set.index("skull")].any()
    poses = jaw.body_poses(cleaned, marker_set, templates)
    assert np.isnan(poses.mandible_R[200:240]).all() and np.isfinite(poses.mandible_R[240:]).all()
    # Without the check the fit is wrong by far more than the noise.
    R, t = jaw.relative_transform(jaw.body_poses(bad, marker_set, templates))
    wrong = jaw.jaw_pose(R, t, marker_set.reference_point)[200:240] - s.pose[200:240]
    assert np.abs(np.degrees(wrong[:, 3:])).max() > 1.0


def test_with_four_markers_only_the_wrong_one_is_dropped(marker_set):
    import dataclasses

    extra = np.array([[0.06, 0.03, 0.02]])  # a fourth mandible marker (jawlab frame, m)
    ms4 = dataclasses.replace(
        marker_set, names=marker_set.names + ("jaw_extra",), bodies=marker_set.bodies + ("mandible",),
        positions=np.vstack([marker_set.positions, extra]), diameters=np.r_[marker_set.diameters, 6e-3])
    s = synthetic.make(ms4, noise_sd=1e-5, seconds=3)
    templates = jaw.body_templates(s.positions, ms4, jaw.rest_mask(s.time_s, 0.0, 0.45))
    bad = s.positions.copy()
    bad[100:120, 4] += [0.0, 0.012, 0.0]
    cleaned, dropped = jaw.reject_inconsistent(bad, ms4, templates, 1e-3)
    assert dropped[100:120, 4].all() and dropped.sum() == 20
    R, t = jaw.relative_transform(jaw.body_poses(cleaned, ms4, templates))
    pose = jaw.jaw_pose(R, t, ms4.reference_point)
    without = s.positions.copy()
    without[100:120, 4] = np.nan  # as if that marker had not been seen there
    R, t = jaw.relative_transform(jaw.body_poses(without, ms4, templates))
    assert np.allclose(pose, jaw.jaw_pose(R, t, ms4.reference_point), atol=1e-12)


def test_digitised_positions_place_the_anatomical_frame_exactly(marker_set):
    # The same misplaced markers: with the nominal layout the frame tilts and rx, rz pick up part
    # of the opening; with where the markers really sit (a digitised marker set) the pose is exact.
    import dataclasses

    s = synthetic.make(marker_set, placement_sd=2e-3, noise_sd=0.0, seconds=4, seed=8)
    nominal, templates, _ = _solve(marker_set, s)
    assert np.degrees(np.abs(nominal - s.pose)[:, [3, 5]]).max() > 0.05
    digitised = dataclasses.replace(marker_set, positions=s.placed, layout="digitised")
    pose, templates, _ = _solve(digitised, s)
    assert np.abs(pose - s.pose).max() < 1e-9 and templates.anatomy_rms_m < 1e-9
