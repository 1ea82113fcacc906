"""Marker detection against discs drawn at known sub-pixel centres."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from capture.detect import MarkerDetector, detect_markers, detect_stream
from tests.capture.synthetic import draw_discs


@pytest.fixture(scope="module")
def config(config):
    """The [detect] settings of tests/capture/conftest.py's configuration."""
    return config.detect


def spread_centres(rng, n, margin=40, min_gap=60.0):
    """n random centres in a 1280x720 image, at least min_gap apart."""
    out = []
    while len(out) < n:
        c = rng.uniform([margin, margin], [1280 - margin, 720 - margin])
        if all(np.hypot(*(c - o)) > min_gap for o in out):
            out.append(c)
    return np.array(out)


def match_errors(found, truth):
    d = np.linalg.norm(found[:, None] - truth[None], axis=-1)
    return d.min(axis=0), d.min(axis=1)


@pytest.mark.parametrize("radius", [2.5, 4.0, 6.0, 10.0])
def test_subpixel_centres(config, radius):
    rng = np.random.default_rng(int(radius * 10))
    errors = []
    for k in range(6):
        truth = spread_centres(rng, 8)
        image = draw_discs((720, 1280), truth, radius, level=rng.uniform(170, 240), noise=2.0,
                           gradient=40, seed=k)
        det = detect_markers(image, config)
        assert len(det) == len(truth)
        to_truth, _ = match_errors(det.centres, truth)
        errors.append(to_truth)
    errors = np.concatenate(errors)
    assert np.sqrt(np.mean(errors ** 2)) < 0.05
    assert errors.max() < 0.15


def test_motion_blurred_marker_is_found_at_its_mean_position(config):
    # a marker moving 6 px during the exposure: the average of 7 sub-exposure discs
    start = np.array([400.3, 300.7])
    path = start + np.linspace(0, 1, 7)[:, None] * np.array([6.0, 2.0])
    frames = [draw_discs((720, 1280), p[None], 5.0, noise=0.0, seed=0).astype(float) for p in path]
    image = np.clip(np.mean(frames, axis=0) + np.random.default_rng(1).normal(0, 2, (720, 1280)), 0, 255)
    det = detect_markers(image.astype(np.uint8), config)
    assert len(det) == 1
    assert np.linalg.norm(det.centres[0] - path.mean(axis=0)) < 0.1


def test_blobs_that_are_not_markers_are_rejected(config):
    rng = np.random.default_rng(5)
    markers = np.array([[200.2, 200.6], [900.7, 500.1]])
    image = draw_discs((720, 1280), markers, 5.0, seed=2)
    # a glint along an edge: a thin bright streak
    cv2.line(image, (500, 100), (620, 130), 235, 3, cv2.LINE_AA)
    # hot pixels: isolated single bright pixels
    for x, y in rng.integers([0, 0], [1280, 720], (20, 2)):
        image[y, x] = 255
    # a large bright patch (a lamp, a window): far bigger than any marker
    cv2.circle(image, (1100, 150), 45, 220, -1, cv2.LINE_AA)
    # a lit patch of skin (too big for a marker) with a faint spot on it (too little
    # brighter than the patch around it)
    cv2.circle(image, (300, 600), 30, 108, -1)
    cv2.circle(image, (300, 600), 6, 125, -1, cv2.LINE_AA)
    det = detect_markers(image, config)
    assert len(det) == 2
    to_truth, _ = match_errors(det.centres, markers)
    assert to_truth.max() < 0.1


def test_rgb_and_grey_agree(config):
    grey = draw_discs((720, 1280), np.array([[640.4, 360.3]]), 6.0, seed=3)
    rgb = np.repeat(grey[..., None], 3, axis=2)
    np.testing.assert_allclose(detect_markers(rgb, config).centres, detect_markers(grey, config).centres)


def test_empty_frame(config):
    det = detect_markers(np.full((720, 1280), 30, np.uint8), config)
    assert len(det) == 0 and det.centres.shape == (0, 2)


def test_stream_pulls_one_frame_at_a_time(config):
    pulled = []

    def frames():
        for k in range(1000):
            pulled.append(k)
            yield draw_discs((120, 160), np.array([[80.0 + k % 5, 60.0]]), 4.0, seed=k)

    stream = detect_stream(frames(), config)
    first = next(stream)
    second = next(stream)
    assert len(pulled) == 2  # nothing decoded ahead: memory does not grow with length
    assert abs(second.centres[0, 0] - first.centres[0, 0] - 1.0) < 0.1


def test_neighbouring_markers_do_not_pull_each_other(config):
    # two markers of radius 5 px whose blurred rims almost touch (gap 5 px): each centre
    # is computed from its own pixels only
    errors = []
    for k in range(8):
        a = np.array([400.3 + 0.13 * k, 300.6])
        b = a + 15.0 * np.array([np.cos(k), np.sin(k)])
        det = detect_markers(draw_discs((720, 1280), np.stack([a, b]), 5.0, seed=k), config)
        assert len(det) == 2
        errors.append(match_errors(det.centres, np.stack([a, b]))[0])
    assert np.max(errors) < 0.06


def test_windows_find_the_same_markers_as_the_whole_image(config):
    # a tracker's windows around predicted markers: a blob cut by a window's edge is left
    # to the window that holds it whole; blobs outside every window are not looked at
    rng = np.random.default_rng(12)
    truth = spread_centres(rng, 6, min_gap=40.0)
    others = spread_centres(np.random.default_rng(13), 4, min_gap=40.0)
    image = draw_discs((720, 1280), np.concatenate([truth, others]), 6.0, seed=4)
    detector = MarkerDetector(config)
    whole = detector(image)
    predicted = truth + rng.normal(0, 3, truth.shape)
    near = detector.windows(image, predicted, np.full(len(truth), 25.0), np.full(len(truth), 6.0))
    _, from_near = match_errors(near.centres, truth)
    assert len(near) == len(truth) and from_near.max() < 0.05
    # the same centres as the whole-image search (its threshold comes from another
    # estimate of the background: the cut through the blurred rim differs a little)
    d = np.linalg.norm(near.centres[:, None] - whole.centres[None], axis=-1).min(axis=1)
    assert d.max() < 0.01
    # a window that cuts a marker in half does not report the half
    half = detector.windows(image, truth[:1] + [14.0, 0.0], np.array([12.0]), np.array([6.0]))
    assert len(half) == 0


def test_touching_markers_are_split(config):
    # two markers of radius 5 px 12 px apart: their blurred rims merge into one outline at
    # the detection threshold; halfway to the peak they come apart
    errors = []
    for k in range(8):
        a = np.array([500.4 + 0.21 * k, 300.3])
        b = a + 12.0 * np.array([np.cos(0.7 * k), np.sin(0.7 * k)])
        det = detect_markers(draw_discs((720, 1280), np.stack([a, b]), 5.0, seed=k), config)
        assert len(det) == 2
        errors.append(match_errors(det.centres, np.stack([a, b]))[0])
    assert np.max(errors) < 0.3


def skin_image(rng, centres, radius, skin, marker, limited=False, seed=0):
    """Discs of level `marker` (above 255: saturated, clipped) on uniform skin of level `skin`,
    blurred like a lens (sigma 0.8 px), with read noise 1.8 and shot noise 0.04 per grey level
    (a camera's, as data/synth.toml's); `limited`: mapped to limited-range video (16-235)."""
    img = draw_discs((720, 1280), centres, radius, level=marker, background=skin, noise=0.0, seed=seed).astype(float)
    img = np.clip(img, 0, None)
    img += rng.standard_normal(img.shape) * np.sqrt(1.8 ** 2 + 0.04 * img)
    img = np.clip(img, 0, 255)
    if limited:
        img = 16 + img * 219 / 255
    return np.rint(img).astype(np.uint8)


# skin level, marker level (> 255 saturates), RMS and worst centre error (px) allowed (about
# 1.5x what was measured: docs/capture.md gives the figures)
SKIN_CASES = [(60, 180, 0.04, 0.09), (60, 400, 0.03, 0.06), (120, 240, 0.04, 0.09), (120, 400, 0.03, 0.07),
              (180, 250, 0.04, 0.09), (180, 400, 0.04, 0.09), (220, 250, 0.12, 0.30), (220, 400, 0.06, 0.15)]


@pytest.mark.parametrize("limited", [False, True], ids=["full-range", "limited-range"])
@pytest.mark.parametrize("skin,marker,rms_px,max_px", SKIN_CASES)
def test_markers_on_skin_of_any_level(config, skin, marker, rms_px, max_px, limited):
    # dark to light skin, markers saturated or not, full- or limited-range video: every
    # marker found, by the whole-image search and in its window, near its true centre
    rng = np.random.default_rng(skin + marker)
    errors = []
    for k in range(4):
        radius = rng.uniform(4.0, 9.0)
        truth = spread_centres(rng, 8, margin=50)
        image = skin_image(rng, truth, radius, skin, marker, limited, seed=k)
        whole = detect_markers(image, config)
        assert len(whole) == len(truth)
        near = MarkerDetector(config).windows(image, truth + rng.normal(0, 3, truth.shape), np.full(len(truth), 32.0),
                                              np.full(len(truth), radius) * rng.uniform(0.8, 1.25, len(truth)))
        assert len(near) == len(truth)
        errors += [match_errors(whole.centres, truth)[0], match_errors(near.centres, truth)[0]]
    errors = np.concatenate(errors)
    assert np.sqrt(np.mean(errors ** 2)) <= rms_px and errors.max() <= max_px
