"""Tracking and identity against a known 3D motion seen through known cameras.

Observations are the true markers projected by capture.camera (with noise), with
runs of occlusion and spurious points; every labelled detection is checked against
the true marker it came from.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from capture.identify import candidate_points, epipolar_distances, fundamental_matrix, match_shape
from capture.track import MarkerTracker
from capture.triangulate import triangulate
from tests.capture.synthetic import chewing_motion, make_rig, observe


def run_tracker(rig, marker_set, config, centres, rate_hz):
    tracker = MarkerTracker(rig, marker_set, config.track, config.triangulate, rate_hz)
    for frame in centres:
        tracker.update(frame)
    return tracker


def score(rig, config, truth_positions, visible, labelled):
    """Fraction of (frame, marker) seen by >= 2 cameras whose 3D point is the right marker,
    the 3D RMS error there (m), and the fraction of labelled 2D points that are not their marker."""
    n_frames, n_cams, n_markers = labelled.shape[:3]
    tri = triangulate(rig, labelled.transpose(1, 0, 2, 3).reshape(n_cams, -1, 2), config.triangulate)
    points = tri.points.reshape(n_frames, n_markers, 3)
    error = np.linalg.norm(points - truth_positions, axis=-1)
    need = visible.sum(axis=1) >= 2
    correct = (error < 2e-3) & need  # a wrong label is centimetres off; noise is 0.1 mm
    px_true = rig.project(truth_positions).transpose(1, 0, 2, 3)  # (F, C, M, 2)
    off = np.linalg.norm(labelled - px_true, axis=-1)
    labelled_any = np.isfinite(off)
    wrong_2d = (off[labelled_any] > 1.0).mean()
    rms = np.sqrt(np.nanmean(error[need] ** 2))
    return correct.sum() / need.sum(), rms, wrong_2d


CASES = [
    # cameras, rate, seed, occlusion starts per frame, spurious per frame, near-marker reflections
    (4, 60, 1, 0.01, 2.0, 0.03),
    (4, 30, 2, 0.02, 3.0, 0.05),
    (3, 60, 3, 0.02, 3.0, 0.05),
    (3, 50, 105, 0.04, 3.0, 0.05),
    (2, 60, 4, 0.005, 2.0, 0.03),
    (2, 30, 5, 0.01, 3.0, 0.05),
]


@pytest.mark.parametrize("n_cams,rate,seed,occlusion,spurious,near", CASES)
def test_labels_through_occlusions_and_reflections(config, marker_set, n_cams, rate, seed, occlusion, spurious, near):
    n_frames = 600
    rig = make_rig(n_cams, seed=seed)
    truth = chewing_motion(marker_set.positions, marker_set.bodies, n_frames, rate, seed=seed)
    obs = observe(rig, truth, occlusion_rate=occlusion, spurious_per_frame=spurious,
                  near_spurious_rate=near, rest_frames=5, seed=seed)
    assert (obs.visible.sum(axis=1) < 2).any()  # the case does hide markers from all but one view
    tracker = run_tracker(rig, marker_set, config, obs.centres, rate)
    labelled = tracker.labelled_pixels()
    assert labelled.shape == (n_frames, n_cams, len(marker_set), 2)
    correct, rms, wrong_2d = score(rig, config, truth, obs.visible, labelled)
    assert correct >= 0.995
    assert rms <= 0.2e-3
    assert wrong_2d < 0.005


def test_frames_before_identification_are_tracked_backwards(config, marker_set):
    n_frames = 200
    rig = make_rig(3, seed=8)
    truth = chewing_motion(marker_set.positions, marker_set.bodies, n_frames, 60, rest_s=1.0, seed=8)
    obs = observe(rig, truth, occlusion_rate=0.0, spurious_per_frame=1.0, seed=8)
    # the chin is hidden from two cameras for the first 20 frames: identification needs it
    for f in range(20):
        for c in (0, 1):
            keep = obs.truth[f][c] != marker_set.names.index("chin")
            obs.centres[f][c] = obs.centres[f][c][keep]
            obs.visible[f, c, marker_set.names.index("chin")] = False
    tracker = run_tracker(rig, marker_set, config, obs.centres, 60)
    labelled = tracker.labelled_pixels()
    correct, rms, wrong_2d = score(rig, config, truth, obs.visible, labelled)
    assert correct == 1.0 and wrong_2d == 0.0
    # the other markers are labelled from the very first frame
    forehead = marker_set.names.index("forehead_left")
    assert np.isfinite(labelled[:20, :, forehead]).all()


def test_no_identification_without_the_marker_set(config, marker_set):
    rig = make_rig(3, seed=9)
    rng = np.random.default_rng(9)
    # six points that are not the marker set's shape (a random cloud the same size)
    cloud = rng.uniform(-0.06, 0.06, (50, 6, 3))
    obs = observe(rig, cloud, occlusion_rate=0.0, spurious_per_frame=0.0, seed=9)
    tracker = run_tracker(rig, marker_set, config, obs.centres, 60)
    assert not tracker.identified
    assert np.isnan(tracker.labelled_pixels()).all()


def test_fundamental_matrix_agrees_with_opencv(marker_set):
    rig = make_rig(2, distortion=False, seed=10)
    X = np.random.default_rng(10).uniform(-0.1, 0.1, (60, 3))
    ua, ub = rig[0].project(X), rig[1].project(X)
    F_cv, _ = cv2.findFundamentalMat(ua, ub, cv2.FM_8POINT)
    F = fundamental_matrix(rig[0], rig[1])
    np.testing.assert_allclose(F / np.linalg.norm(F) * np.sign(F[2, 2]),
                               F_cv / np.linalg.norm(F_cv) * np.sign(F_cv[2, 2]), atol=1e-6)
    d = epipolar_distances(F, ua, ub)
    assert np.diag(d).max() < 1e-6          # true correspondences lie on their epipolar lines
    assert np.median(d[~np.eye(60, dtype=bool)]) > 5  # others mostly do not


def test_identification_finds_the_shape_among_ghosts_and_reflections(config, marker_set):
    rig = make_rig(2, seed=11)
    truth = chewing_motion(marker_set.positions, marker_set.bodies, 1, 60, seed=11)
    obs = observe(rig, truth, occlusion_rate=0.0, spurious_per_frame=6.0, near_spurious_rate=0.5, seed=11)
    tracker = MarkerTracker(rig, marker_set, config.track, config.triangulate, 60)
    views = tracker._views(obs.centres[0])
    cfg = config.track
    cands = candidate_points(rig, views.uv, views.xn, cfg.epipolar_px, cfg.merge_mm * 1e-3)
    assert len(cands.points) > len(marker_set)  # ghosts: pairs that happen to be epipolar-consistent
    match = match_shape(cands.points, marker_set.positions, cfg.identify_tol_mm * 1e-3, cfg.scale_range)
    assert match is not None and match.n_matched == len(marker_set)
    found = cands.points[match.assignment]
    assert np.linalg.norm(found - truth[0], axis=1).max() < 0.5e-3
