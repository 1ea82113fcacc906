"""Robust multi-view estimates (capture.robust) against points projected through a known rig:
views biased by a known amount are found and dropped, or the marker falls back to its body."""

from __future__ import annotations

import numpy as np

from capture.detect import FIELDS
from capture.robust import (DROP_FALLBACK, DROP_INCONSISTENT, DROP_SHAPE, USED, RobustConfig,
                            expected_radius_px, robust_points, view_counts)
from capture.triangulate import undistort
from tests.capture.synthetic import make_rig

CONFIG = RobustConfig(shape_sigmas_ok=3.0, shape_sigmas_biased=8.0, shape_sigmas_two_view=24.0,
                      consistency_sigmas_down=3.0, consistency_sigmas_drop=5.0, min_noise_samples=30)
RADIUS_M = 0.003
NOISE_PX = 0.05


def _scene(n_points=600, n_cams=3, seed=0):
    """Points in front of a rig, their noisy projections and detection rows of clean discs."""
    rng = np.random.default_rng(seed)
    rig = make_rig(n_cams, seed=seed)
    points = rng.uniform(-0.04, 0.04, (n_points, 3))
    pixels = rig.project(points) + rng.normal(0, NOISE_PX, (n_cams, n_points, 2))
    radius = expected_radius_px(rig, points, np.full(n_points, RADIUS_M))
    rows = np.full((n_cams, n_points, len(FIELDS)), np.nan)
    rows[..., :2] = pixels
    rows[..., FIELDS.index("area")] = np.pi * (radius * rng.normal(1.1, 0.01, radius.shape)) ** 2
    rows[..., FIELDS.index("elongation")] = 1.0 + np.abs(rng.normal(0, 0.005, radius.shape))
    return rig, points, pixels, rows


def _solve(rig, pixels, rows):
    xn = undistort(rig, pixels)
    return robust_points(rig, xn, rows, np.full(pixels.shape[1], RADIUS_M), CONFIG)


def test_clean_views_are_all_used_and_the_noise_is_the_datas():
    rig, points, pixels, rows = _scene()
    got = _solve(rig, pixels, rows)
    # beyond 3 sigmas a few (about 1 % a test, Gaussian and Rayleigh tails) are down-weighted a
    # little; almost none is dropped
    assert (got.status == USED).mean() > 0.95
    assert (got.status >= DROP_INCONSISTENT).mean() < 0.003
    # the leave-one-out noise is that of the pixels (scaled by the geometry: larger, same order)
    assert np.all((got.noise_px > NOISE_PX) & (got.noise_px < 4 * NOISE_PX))
    error = np.linalg.norm(got.points - points, axis=1)
    assert np.sqrt(np.mean(error ** 2)) < 0.05e-3


def test_a_view_off_by_a_pixel_is_dropped_where_two_others_remain():
    rig, points, pixels, rows = _scene(seed=1)
    bad = np.arange(0, 600, 7)
    pixels[1, bad] += [0.7, -0.5]          # a marker partly hidden in camera 1: its centre off ~0.9 px
    rows[1, bad, :2] = pixels[1, bad]
    got = _solve(rig, pixels, rows)
    assert (got.status[1, bad] == DROP_INCONSISTENT).mean() > 0.95
    others = np.setdiff1d(np.arange(600), bad)
    assert (got.status[:, others] == DROP_INCONSISTENT).mean() < 0.01
    error = np.linalg.norm(got.points - points, axis=1)
    clean = np.linalg.norm(_solve(rig, *_scene(seed=1)[2:]).points - points, axis=1)
    # the biased views cost no more than 0.01 mm RMS over the clean case at those points
    assert np.sqrt(np.mean(error[bad] ** 2)) <= np.sqrt(np.mean(clean[bad] ** 2)) + 0.01e-3


def test_a_biased_shape_is_dropped_or_the_marker_falls_back_to_its_body():
    rig, points, pixels, rows = _scene(seed=2)
    area, elong = FIELDS.index("area"), FIELDS.index("elongation")
    cut = np.arange(0, 600, 5)
    rows[0, cut, area] *= 0.7               # 30 % of the disc hidden in camera 0
    rows[0, cut, elong] = 1.5
    two = np.setdiff1d(np.arange(1, 600, 11), cut)
    rows[0, two, area] *= 0.7               # ... and in camera 2 as well
    rows[0, two, elong] = 1.5
    rows[2, two, area] *= 0.7
    rows[2, two, elong] = 1.5
    got = _solve(rig, pixels, rows)
    assert (got.status[0, cut] == DROP_SHAPE).all()
    # two of three views biased: not triangulated from them; the one clean view is left for
    # capture.single_view (the body), the biased ones say why they were not used
    assert (got.status[[0, 2]][:, two] == DROP_FALLBACK).all() and np.isnan(got.points[two]).all()
    counts = view_counts(got.status, 1)
    assert counts[0, 0, DROP_SHAPE] == len(cut) and counts[0, 2, DROP_FALLBACK] == len(two)
    assert counts[0, 1, DROP_SHAPE] == counts[0, 1, DROP_FALLBACK] == 0   # the clean camera: nothing dropped



def test_a_marker_cut_in_two_of_three_views_is_not_triangulated_from_them():
    # forehead_left 20 % hidden in cam0 and cam1 (the rendered case of docs/capture.md): each cut
    # view's shape far off (z 37 and 46 there), its centre off by about a pixel in its own
    # direction. The leave-one-out check drops one of the three; the pair left holds a cut view
    # (a triangulation from it was 0.7 mm off there) and the marker falls back to its body.
    rig, points, pixels, rows = _scene(seed=3)
    area, elong = FIELDS.index("area"), FIELDS.index("elongation")
    two = np.arange(0, 600, 6)
    for cam, offset in ((0, [0.8, -0.4]), (1, [-0.6, 0.7])):
        pixels[cam, two] += offset
        rows[cam, two, :2] = pixels[cam, two]
        rows[cam, two, area] *= 0.7
        rows[cam, two, elong] = 1.3
    got = _solve(rig, pixels, rows)
    assert (got.shape_z[:2][:, two] > CONFIG.shape_sigmas_biased).all()
    assert (got.status[:, two] == DROP_INCONSISTENT).any(axis=0).all()   # the case: one view dropped first
    assert np.isnan(got.points[two]).all()
    assert not got.used[:2][:, two].any()
    others = np.setdiff1d(np.arange(600), two)
    assert (got.status[:, others] >= DROP_INCONSISTENT).mean() < 0.01
