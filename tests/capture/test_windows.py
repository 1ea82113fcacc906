"""Detection in the windows around predicted markers (capture.windows) and the tracker's
fast step on them, against discs drawn at known centres, the per-window method
(capture.detect.MarkerDetector.windows) and the general tracking step."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from capture.detect import MarkerDetector
from capture.jit import AVAILABLE
from capture.track import MarkerTracker
from capture.windows import BLOB, BLOBS, NONE, window_blobs, window_detections
from tests.capture.synthetic import chewing_motion, draw_discs, make_rig, observe


def test_blobs_at_their_centres_and_as_the_per_window_method(config):
    rng = np.random.default_rng(40)
    images, points, radius, sizes, truth = [], [], [], [], []
    for k in range(3):
        # six markers well apart, at random sub-pixel positions
        centres = np.column_stack([80 + 190 * np.arange(6) + rng.uniform(-20, 20, 6), rng.uniform(60, 660, 6)])
        size = rng.uniform(4, 9)
        images.append(draw_discs((720, 1280), centres, size, level=rng.uniform(170, 240), gradient=40, seed=k))
        points.append(centres + rng.normal(0, 4, centres.shape))   # predictions a few px off
        radius.append(np.full(6, 32.0))
        sizes.append(np.full(6, size) * rng.uniform(0.8, 1.25, 6))   # the expected size, a little off
        truth.append(centres)
    points, radius, sizes = np.stack(points), np.stack(radius), np.stack(sizes)
    points[1, 5] = np.nan                                   # no window for one marker
    blobs = window_blobs(images, points, radius, sizes, config.detect)
    assert (blobs.status[np.isfinite(points[..., 0])] == BLOB).all() and blobs.status[1, 5] == NONE
    found = np.isfinite(points[..., 0])
    errors = np.linalg.norm(blobs.centres[found] - np.stack(truth)[found], axis=-1)
    assert np.sqrt(np.mean(errors ** 2)) < 0.05 and errors.max() < 0.15
    # the same blobs as the per-window method (OpenCV contours and moments), to rounding
    for c, image in enumerate(images):
        ok = found[c]
        ref = MarkerDetector(config.detect).windows(image, points[c, ok], radius[c, ok], sizes[c, ok])
        np.testing.assert_allclose(np.sort(ref.centres, axis=0), np.sort(blobs.centres[c, ok], axis=0), atol=1e-9)
        np.testing.assert_allclose(np.sort(ref.areas), np.sort(blobs.rows[c, ok, 2]))


def test_windows_holding_anything_else_as_the_per_window_method(config):
    # in one image: a lone marker, two touching markers, a marker cut by its window's edge
    # (its window is off to the side), a bright streak (a glint), an empty window, and a
    # faint spot (too little brighter than its surround): the kernel measures them all
    centres = np.array([[200.3, 200.6], [500.2, 300.4], [512.1, 300.9], [800.4, 400.2]])
    image = draw_discs((720, 1280), centres, 5.0, seed=3)
    cv2.line(image, (1000, 500), (1040, 512), 235, 3, cv2.LINE_AA)
    cv2.circle(image, (300, 600), 6, 42, -1, cv2.LINE_AA)     # 12 levels over the room: below min_contrast
    points = np.array([[[201.0, 199.0], [506.0, 300.0], [800.4 + 28.0, 400.0], [1020.0, 506.0],
                        [640.0, 100.0], [300.0, 600.0]]])
    radius = np.full((1, 6), 32.0)
    sizes = np.full((1, 6), 5.0)
    blobs = window_blobs([image], points, radius, sizes, config.detect)
    assert blobs.status[0].tolist() == [BLOB, BLOBS, NONE, NONE, NONE, NONE]
    np.testing.assert_allclose(blobs.centres[0, 0], centres[0], atol=0.1)
    # what is found in them all: the per-window method's detections
    got = window_detections([image], points, radius, sizes, blobs, config.detect)[0]
    ref = MarkerDetector(config.detect).windows(image, points[0], radius[0], sizes[0])
    np.testing.assert_allclose(np.sort(got.centres, axis=0), np.sort(ref.centres, axis=0), atol=1e-9)
    # the touching pair is split into its two markers; the glint and the cut marker are not markers
    d = np.linalg.norm(got.centres[:, None] - centres[None, :3], axis=-1)
    assert len(got) == 3 and d.min(axis=0).max() < 0.3


def window_contents(tracker, margin, centres):
    """What the windows of the tracker's plan hold of a frame's detections (n_c, 2) per camera:
    (C, M, 2) the one detection of each window (NaN if none) and whether any window holds more
    (the per-window method would look again), and each camera's detections in any window."""
    plan = tracker.search_plan(margin)
    if plan is None:
        return None
    n_cams, n_markers = plan.points.shape[:2]
    one = np.full((n_cams, n_markers, 2), np.nan)
    mixed = False
    inside_any = []
    for c in range(n_cams):
        d = centres[c]
        # a detection is in a window if its centre is within the window's radius of its point
        # (box centre, as the detector tests) and the blob (a point here) inside the square
        dist = np.linalg.norm(d[None] - plan.points[c][:, None], axis=-1)      # (M, n)
        inside = dist <= plan.radius[c][:, None]
        for m in range(n_markers):
            if inside[m].sum() == 1:
                one[c, m] = d[inside[m]][0]
            elif inside[m].sum() > 1:
                mixed = True
        inside_any.append(d[inside.any(axis=0)])
    return one, mixed, inside_any


@pytest.mark.skipif(not AVAILABLE, reason="numba is not installed: the fast step does not run")
@pytest.mark.parametrize("n_cams,seed", [(3, 41), (2, 42)])
def test_fast_step_labels_as_the_general_step(config, marker_set, n_cams, seed):
    # two trackers on the same observations: one given every detection of each frame
    # (update), the other only what its windows hold (update_windows when each window holds
    # one detection at most, else update with the windows' detections), as reconstruct does;
    rig = make_rig(n_cams, seed=seed)
    truth = chewing_motion(marker_set.positions, marker_set.bodies, 400, 60.0, seed=seed)
    obs = observe(rig, truth, occlusion_rate=0.01, spurious_per_frame=2.0, near_spurious_rate=0.03,
                  rest_frames=5, seed=seed)
    # a marker hidden from one camera with a reflection 8 px from it, alone in its window:
    # the fast step must leave that to the general one (the view disagrees with the others)
    m = marker_set.names.index("jaw_left")
    px_true = rig.project(truth)
    for f in range(200, 215):
        keep = obs.truth[f][0] != m
        obs.centres[f][0] = np.vstack([obs.centres[f][0][keep], px_true[0, f, m] + [8.0, 0.0]])
        obs.truth[f][0] = np.append(obs.truth[f][0][keep], -1)
    general = MarkerTracker(rig, marker_set, config.track, config.triangulate, 60.0)
    windowed = MarkerTracker(rig, marker_set, config.track, config.triangulate, 60.0, compiled=True)
    fast = 0
    margin = config.detect.search_margin_px
    for centres in obs.centres:
        general.update(centres)
        contents = window_contents(windowed, margin, centres)
        if contents is None:
            windowed.update(centres)
        elif contents[1]:
            windowed.update(contents[2])
        else:
            windowed.update_windows(contents[0])
            fast += 1
    assert fast > 0.2 * len(obs.centres)  # (reflections near markers send the others the general way)
    a, b = general.labelled_pixels(), windowed.labelled_pixels()
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    np.testing.assert_allclose(a[np.isfinite(a)], b[np.isfinite(b)], atol=1e-9)
    # and they are right: each labelled pixel is its marker's
    seen = np.isfinite(b[..., 0])
    assert (np.linalg.norm(b - px_true.transpose(1, 0, 2, 3), axis=-1)[seen] > 1.0).mean() < 0.005
