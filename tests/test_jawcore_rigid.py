"""Batched Kabsch against scipy's align_vectors, a known motion, and a real marker cluster."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jawcore import rigid


def _random_motion(rng, template, n_frames, noise_sd=0.0):
    """A random rotation and translation per frame and the template they carry, seen with noise."""
    rotation = Rotation.random(n_frames, random_state=rng)
    translation = rng.normal(0, 0.1, (n_frames, 3))
    measured = np.einsum("fij,mj->fmi", rotation.as_matrix(), template) + translation[:, None]
    if noise_sd:
        measured += rng.normal(0, noise_sd, measured.shape)
    return rotation, translation, measured


def test_recovers_a_known_motion_exactly():
    rng = np.random.default_rng(1)
    template = rng.normal(0, 0.05, (5, 3))
    rot, trans, measured = _random_motion(rng, template, 200)
    R, t = rigid.kabsch(template, measured)
    assert np.abs(R - rot.as_matrix()).max() < 1e-12
    assert np.abs(t - trans).max() < 1e-12
    assert np.nanmax(rigid.rms_residual(template, measured, R, t)) < 1e-12


def test_weighted_fit_matches_scipy_align_vectors_with_noise_and_gaps():
    rng = np.random.default_rng(2)
    template = rng.normal(0, 0.04, (6, 3))
    rot, trans, measured = _random_motion(rng, template, 50, noise_sd=1e-3)
    measured[::3, 2] = np.nan  # a marker missing in every third frame
    weights = rng.uniform(0.2, 2.0, 6)
    R, t = rigid.kabsch(template, measured, weights)
    for f in range(50):
        seen = ~np.isnan(measured[f]).any(axis=1)
        w = weights[seen]
        a, b = template[seen], measured[f, seen]
        ca, cb = w @ a / w.sum(), w @ b / w.sum()
        ref, _ = Rotation.align_vectors(b - cb, a - ca, weights=w)  # maps a onto b
        assert np.abs(R[f] - ref.as_matrix()).max() < 1e-9
        assert np.abs(t[f] - (cb - ref.as_matrix() @ ca)).max() < 1e-9


def test_too_few_or_collinear_markers_give_nan_not_a_guess():
    template = np.array([[0, 0, 0], [0.05, 0, 0], [0, 0.04, 0], [0.02, 0.02, 0.03]], float)
    measured = np.repeat(template[None], 4, axis=0).copy()
    measured[1, 1:3] = np.nan          # 2 markers left
    measured[2, 2:] = np.nan           # 2 markers left
    measured[3] = [[0, 0, 0], [0.05, 0, 0], [0.1, 0, 0], [np.nan] * 3]  # collinear
    line = template.copy()
    line[2] = [0.1, 0, 0]
    R, t = rigid.kabsch(np.stack([template, template, template, line]), measured)
    assert np.isfinite(R[0]).all() and np.abs(R[0] - np.eye(3)).max() < 1e-12
    assert np.isnan(R[1:]).all() and np.isnan(t[1:]).all()


def test_reflection_is_never_returned():
    # A mirrored cloud: the best proper rotation, not a reflection.
    rng = np.random.default_rng(3)
    template = rng.normal(0, 0.05, (4, 3))
    measured = (template * [1, 1, -1])[None]
    R, _ = rigid.kabsch(template, measured)
    assert np.linalg.det(R[0]) == pytest.approx(1.0)


def test_one_frame_fit_matches_scipy_align_vectors():
    """kabsch_one (the tracker's per-frame fit): scipy's weighted fit on the markers seen, a NaN or
    infinite marker weighing nothing, a mirrored cloud giving a rotation, degenerate frames NaN."""
    rng = np.random.default_rng(4)
    template = rng.normal(0, 0.04, (5, 3))
    rot, trans, measured = _random_motion(rng, template, 40, noise_sd=1e-3)
    measured[::4, 1] = np.nan
    measured[1::4, 3, 0] = np.inf
    mirrored = (template * [1, 1, -1]) + rng.normal(0, 1e-3, template.shape)
    for f, points in enumerate([*measured, mirrored]):
        w = rng.uniform(0.2, 2.0, 5)
        R, t = rigid.kabsch_one(template, points, w)
        seen = np.isfinite(points).all(axis=1)
        a, b, ws = template[seen], points[seen], w[seen]
        ca, cb = ws @ a / ws.sum(), ws @ b / ws.sum()
        ref, _ = Rotation.align_vectors(b - cb, a - ca, weights=ws)
        assert np.abs(R - ref.as_matrix()).max() < 1e-9, f
        assert np.abs(t - (cb - ref.as_matrix() @ ca)).max() < 1e-9, f
        assert np.linalg.det(R) == pytest.approx(1.0)
    two = template.copy()
    two[2:] = np.nan
    line = np.array([[0, 0, 0], [0.05, 0, 0], [0.1, 0, 0]], float)
    for ref_, points in ((template, two), (line, line + 0.01)):
        R, t = rigid.kabsch_one(ref_, points, np.ones(len(points)))
        assert np.isnan(R).all() and np.isnan(t).all()
    with pytest.raises(ValueError):
        rigid.kabsch_one(template, template, -np.ones(5))


def test_mean_shape_recovers_the_template_from_noisy_moving_frames():
    rng = np.random.default_rng(4)
    template = rng.normal(0, 0.04, (4, 3))
    _, _, measured = _random_motion(rng, template, 400, noise_sd=2e-4)
    measured[rng.random((400, 4)) < 0.1] = np.nan
    shape = rigid.mean_shape(measured)
    d_true = np.linalg.norm(template[:, None] - template[None], axis=-1)
    d_est = np.linalg.norm(shape[:, None] - shape[None], axis=-1)
    assert np.abs(d_true - d_est).max() < 5e-5  # 2e-4 noise averaged over ~360 frames


def test_real_forearm_cluster_residual_matches_the_published_figure(shared_data):
    """kinematics_racing_static.c3d, ForearmR1..3: README gives 0.19 mm mean RMS residual.

    That figure is for a single-frame template (the first frame): its own noise adds to
    every frame's, so a mean-shape template, which averages it out, fits about 1/sqrt(2)
    as far from the data.
    """
    import ezc3d

    c3d = ezc3d.c3d(str(shared_data / "real/kineticstoolkit-c3d/kinematics_racing_static.c3d"))
    labels = list(c3d["parameters"]["POINT"]["LABELS"]["value"])
    points = c3d["data"]["points"][:3].transpose(2, 1, 0)
    cluster = points[:, [labels.index(f"ForearmR{i}") for i in (1, 2, 3)]]
    R, t = rigid.kabsch(cluster[0], cluster)
    mean_rms_mm = np.nanmean(rigid.rms_residual(cluster[0], cluster, R, t)) * 1e3
    assert mean_rms_mm == pytest.approx(0.19, abs=0.05)
    shape = rigid.mean_shape(cluster)
    R, t = rigid.kabsch(shape, cluster)
    shape_rms_mm = np.nanmean(rigid.rms_residual(shape, cluster, R, t)) * 1e3
    assert shape_rms_mm == pytest.approx(mean_rms_mm / np.sqrt(2), rel=0.1)
