"""The compiled kernels (capture.jit) against their references: OpenCV's undistortion,
capture.camera's projection, the per-window method of capture.detect, the general
tracking step; and a rendered session tracked both ways."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from capture.detect import FIELDS
from capture.fast_step import FastStepSetup, search_windows
from capture.jit import AVAILABLE
from capture.markerset import load_marker_set
from capture.reconstruct import track_videos
from capture.windows import BLOB, BLOBS, MIXED, NONE, window_blobs
from tests.capture.synthetic import draw_discs, make_rig

pytestmark = pytest.mark.skipif(not AVAILABLE, reason="numba is not installed: only the numpy paths run")


def test_undistortion_is_opencvs():
    from capture.fast_step_kernel import undistort_point

    rng = np.random.default_rng(50)
    for seed in range(3):
        cam = make_rig(3, seed=seed)[seed]
        cam.dist = np.array([-0.25, 0.12, 0.002, -0.001, -0.02])   # stronger than any rig of ours
        pixels = rng.uniform([0, 0], [1280, 720], (400, 2))
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
        ref = cv2.undistortPoints(pixels.reshape(-1, 1, 2), cam.K, cam.dist, criteria=criteria).reshape(-1, 2)
        got = np.array([undistort_point(u, v, cam.K, cam.dist) for u, v in pixels])
        # 1e-12 in normalised coordinates is ~1e-9 px
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)


def test_window_blobs_as_the_per_window_method(config):
    # the kernel against the per-window method (capture.detect.window_rows, OpenCV contours
    # and moments), window by window
    from capture.detect import window_rows

    rng = np.random.default_rng(51)
    images, points, radius = [], [], []
    for k in range(3):
        # markers in pairs that touch or nearly, lone ones, some by the image's edges, glints, faint spots
        centres = rng.uniform([14, 14], [1266, 706], (40, 2))
        centres[20:30] = np.clip(centres[:10] + rng.uniform(6, 14, (10, 2)), 14, [1266, 706])
        image = draw_discs((720, 1280), centres, rng.uniform(3, 9), level=rng.uniform(120, 240), gradient=60, seed=k)
        for _ in range(5):
            x, y = rng.integers(0, 1280), rng.integers(0, 720)
            cv2.line(image, (int(x), int(y)), (int(x) + 40, int(y) + 10), 235, 3, cv2.LINE_AA)
            cv2.circle(image, (int(rng.integers(0, 1280)), int(rng.integers(0, 720))), 6, 70, -1, cv2.LINE_AA)
        # pieces of awkward shapes (rings, arcs opening any way, a spiral's turns) about some
        # markers: the fills' runs must meet again around holes and bends
        shapes = np.random.default_rng(100 + k)
        for x, y in centres[30:40].astype(int):
            r = int(shapes.integers(7, 20))
            cv2.ellipse(image, (int(x), int(y)), (r, r), 0, int(shapes.integers(0, 360)),
                        int(shapes.integers(200, 360)), 230, int(shapes.integers(2, 4)), cv2.LINE_AA)
        images.append(image)
        # windows a few px to tens of px off the markers, radii from 5 to 95 px (sizes mixed in one frame)
        points.append(np.vstack([centres, rng.uniform([0, 0], [1280, 720], (20, 2))]) + rng.normal(0, 8, (60, 2)))
        radius.append(rng.uniform(5, 95, 60))
    points, radius = np.stack(points), np.stack(radius)
    marker_px = rng.uniform(3, 9, radius.shape)          # the expected image radius, near or off the true
    points[0, :3] = np.nan
    radius[1, 3] = np.nan
    radius[2, 4] = 400.0          # larger than the image: the per-window method
    blobs = window_blobs(images, points, radius, marker_px, config.detect)
    assert {NONE, BLOB, BLOBS, MIXED} <= set(blobs.status.ravel().tolist())
    many = 0
    for c, image in enumerate(images):
        for k in range(points.shape[1]):
            if not np.isfinite(points[c, k]).all() or not np.isfinite(radius[c, k]):
                assert blobs.status[c, k] == NONE
                continue
            if blobs.status[c, k] == MIXED:
                # only a window larger than the image is left to the reference
                assert 2 * np.ceil(radius[c, k]) + 1 > 720, (c, k)
                continue
            # every blob of the window (several in one piece, pieces beside noise or a piece cut
            # by the window's edge, blobs refused once cut out and measured again at
            # split_fraction), measured as the reference measures it
            ref = window_rows(image, config.detect, *points[c, k], radius[c, k], marker_px[c, k])
            n = blobs.count[c, k]
            assert n == len(ref), (c, k)
            got = blobs.all_rows[c, k, :n]
            np.testing.assert_allclose(got[np.lexsort(got.T[::-1])], np.array(sorted(ref)).reshape(n, len(FIELDS)),
                                       rtol=0, atol=1e-9)
            assert np.isnan(blobs.all_rows[c, k, n:]).all()
            many += n >= 2
    assert many >= 20


def test_whole_image_as_the_reference_detector(config):
    # the whole-image search with the pieces measured by the kernel against MarkerDetector
    # (capture.detect: the same pieces measured in numpy, each at the smallest fitting radius)
    from capture.detect import MarkerDetector
    from capture.windows import whole_image

    rng = np.random.default_rng(54)
    detector = MarkerDetector(config.detect)
    for k in range(3):
        centres = rng.uniform([14, 14], [1266, 706], (40, 2))
        centres[20:30] = np.clip(centres[:10] + rng.uniform(6, 14, (10, 2)), 14, [1266, 706])
        image = draw_discs((720, 1280), centres, rng.uniform(2.5, 12), level=rng.uniform(120, 240), gradient=60,
                           seed=k)
        for _ in range(5):
            x, y = rng.integers(0, 1280), rng.integers(0, 720)
            cv2.line(image, (int(x), int(y)), (int(x) + 40, int(y) + 10), 235, 3, cv2.LINE_AA)
            cv2.circle(image, (int(rng.integers(0, 1280)), int(rng.integers(0, 720))), 6, 70, -1, cv2.LINE_AA)
        ref = detector(image).rows.copy()
        got = whole_image(detector, image).rows
        assert len(ref) >= 30
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)      # the same blobs in the same order


def test_search_windows_project_as_the_camera_model(config):
    rig = make_rig(4, seed=52)
    setup = FastStepSetup.of(rig, config.track, 1e-3, 3.0)
    rng = np.random.default_rng(52)
    position = rng.uniform(-0.05, 0.05, (6, 3))
    velocity = rng.normal(0, 1e-3, (6, 3))
    age = np.array([0, 0, 1, 3, 0, 12])
    position[5] = [0.9, 0.0, 0.0]       # behind camera 0 (cameras sit 0.5 m out on the arc)
    ours = search_windows(setup, position, velocity, age, 20.0, compiled=True)
    ref = search_windows(setup, position, velocity, age, 20.0, compiled=False)
    for a, b in zip(ours, ref):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9)
    # the distorted projections are capture.camera's
    projected = rig.project(position + velocity)
    seen = np.isfinite(ours[1][..., 0])
    assert not seen.all()
    np.testing.assert_allclose(ours[1][seen], projected[seen], atol=1e-9)


def test_rendered_session_tracks_as_the_reference_paths(rendered_session, config):
    # the whole per-frame loop on real (rendered, AV1) videos: kernels vs the references
    # (the per-window method and the general tracking step)
    folder, truth = rendered_session.folder, rendered_session.truth
    rig = truth.rig
    marker_set = load_marker_set(folder / "markers.toml")
    paths = [folder / "videos" / f"{name}.mp4" for name in rig.names]
    ref_tracked = track_videos(paths, rig, marker_set, config, compiled=False)
    got_tracked = track_videos(paths, rig, marker_set, config, compiled=True)
    ref, got = ref_tracked.pixels, got_tracked.pixels
    # the labelled detections' measurements too (their quality)
    np.testing.assert_allclose(got_tracked.detections, ref_tracked.detections, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
    np.testing.assert_allclose(got[np.isfinite(got)], ref[np.isfinite(ref)], rtol=0, atol=1e-6)
    # and they are the markers' images
    seen = np.isfinite(got[..., 0])
    assert seen[truth.visible].mean() > 0.99 and not seen[~truth.visible].any()
    assert np.linalg.norm(got - truth.pixels, axis=-1)[seen].max() < 1.0


def test_fast_step_as_the_general_step(config, marker_set):
    # frames of a known motion through a 3-camera rig, each with what the fast step must
    # judge: a view missing, a view pulled a few px (dropped as far from the others, or
    # failing the reprojection limit), a marker moved off its body's shape or too far from
    # its prediction, one blob in two windows, markers not trusted or extrapolated. Where
    # the kernel takes a frame, the general step (MarkerTracker._step) must do the same.
    from capture.track import MarkerTracker, _State

    rig = make_rig(3, seed=53)
    shape = marker_set.positions - marker_set.positions.mean(axis=0)
    tracker = MarkerTracker(rig, marker_set, config.track, config.triangulate, 60.0, compiled=True)
    tracker.update(list(rig.project(shape)))          # identified on the exact shape
    assert tracker.identified
    rng = np.random.default_rng(53)
    n_markers = len(shape)
    outcomes = {"passed": 0, "refused": 0, "view dropped": 0}
    for trial in range(300):
        truth = shape + rng.normal(0, 2e-3, 3)
        step = rng.normal(0, 0.5e-3, (n_markers, 3))
        position = truth - step
        velocity = step + rng.normal(0, 0.1e-3, (n_markers, 3))
        age = np.where(rng.random(n_markers) < 0.15, rng.integers(1, 4, n_markers), 0)
        trusted = rng.random(n_markers) > 0.1
        centres = rig.project(truth) + rng.normal(0, 0.05, (3, n_markers, 2))
        kind = trial % 6
        m, c = rng.integers(n_markers), rng.integers(3)
        if kind == 1:
            centres[c, m] = np.nan
        elif kind == 2:
            centres[c, m] += rng.uniform(2, 9) * np.array([np.cos(a := rng.uniform(0, 6.3)), np.sin(a)])
        elif kind == 3:
            off = truth.copy()
            off[m] += rng.normal(0, 3e-3, 3)
            centres[:, m] = rig.project(off)[:, m]
        elif kind == 4 and rng.random() < 0.5:
            centres[c, (m + 1) % n_markers] = centres[c, m] + rng.uniform(-0.3, 0.3, 2)
        state = _State(position, velocity, age, np.zeros(len(tracker._bodies), dtype=int), trusted)
        fast_state, general_state = state.copy(), state.copy()
        tracker._planned = None
        got = tracker._step_clean(centres, fast_state)
        if got is None:
            outcomes["refused"] += 1
            continue
        outcomes["passed"] += 1
        views = tracker._views([cc[np.isfinite(cc[:, 0])] for cc in centres])
        ref = tracker._step(views, general_state)
        outcomes["view dropped"] += int((np.isnan(got) & np.isfinite(centres)).any())
        np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
        np.testing.assert_allclose(got[np.isfinite(got)], ref[np.isfinite(ref)], rtol=0, atol=1e-9)
        for name in ("position", "velocity"):   # m: 1e-9 mm
            np.testing.assert_allclose(getattr(fast_state, name), getattr(general_state, name), rtol=0, atol=1e-12)
        for name in ("age", "trusted", "lost"):
            np.testing.assert_array_equal(getattr(fast_state, name), getattr(general_state, name))
    assert min(outcomes.values()) >= 20, outcomes
