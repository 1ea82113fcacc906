"""Pipeline benchmarks: rigid-body pose fitting and smoothing of 100,000 frames.

Peers measured in the same run: the textbook batched Kabsch in plain numpy (centroids, one
einsum for the covariances, one batched SVD, the reflection sign: what anyone would write
in a few lines, without our weights, NaN handling and collinearity guard) for the pose
fit, scipy.ndimage.uniform_filter1d for the moving average (ours adds the shrinking edges
and the NaN-gap handling). The peer's rotations are checked against ours before timing.
"""

from __future__ import annotations

import statistics

import numpy as np
from scipy import ndimage

from capture.markerset import load_marker_set
from jawcore import rigid
from pipeline import filters, jaw
from pipeline.paths import DATA_DIR
from tests.bench.common import Row, rate_row, run_times_pair
from tests.pipeline import synthetic

N = 100_000


def _numpy_kabsch(template: np.ndarray, measured: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plain batched Kabsch: template (M, 3), measured (F, M, 3) -> R (F, 3, 3), t (F, 3)."""
    ca = template.mean(axis=0)
    cb = measured.mean(axis=1)
    h = np.einsum("mi,fmj->fij", template - ca, measured - cb[:, None])
    u, _, vt = np.linalg.svd(h)
    v, ut = vt.transpose(0, 2, 1), u.transpose(0, 2, 1)
    d = np.sign(np.linalg.det(v @ ut))
    v[:, :, 2] *= d[:, None]
    rotation = v @ ut
    return rotation, cb - np.einsum("fij,j->fi", rotation, ca)


def _same_rotations(ours, peer) -> None:
    err = float(np.nanmax(np.abs(ours - peer)))
    if not err < 1e-9:
        raise AssertionError(f"the peer's rotations differ from ours by {err:g}: not the same computation")


def bench(repeats: int) -> list[Row]:
    rows = []
    marker_set = load_marker_set(DATA_DIR / "markers.toml")
    s = synthetic.make(marker_set, rate_hz=1000.0, seconds=N / 1000.0, noise_sd=1e-5)
    skull = marker_set.index("skull")
    template = marker_set.positions[skull]
    measured = s.positions[:, skull]
    _same_rotations(rigid.kabsch(template, measured)[0], _numpy_kabsch(template, measured)[0])
    rows.append(rate_row(
        "batched Kabsch, 3 markers, 100k frames", lambda: rigid.kabsch(template, measured), N, "frames/s",
        repeats, peer_fn=lambda: _numpy_kabsch(template, measured), peer_name="numpy batched SVD Kabsch"))

    templates = jaw.body_templates(s.positions, marker_set, jaw.rest_mask(s.time_s, 0.0, 0.45))
    mandible = marker_set.index("mandible")

    def full_pose():
        poses = jaw.body_poses(s.positions, marker_set, templates)
        R, t = jaw.relative_transform(poses)
        return jaw.jaw_pose(R, t, marker_set.reference_point)

    def peer_fits():
        return _numpy_kabsch(templates.skull, s.positions[:, skull]), \
            _numpy_kabsch(templates.mandible, s.positions[:, mandible])

    rows.append(rate_row(
        "jaw pose (skull + mandible fits, relative, Euler), 100k", full_pose, N, "frames/s", repeats,
        peer_fn=peer_fits, peer_name="2x numpy batched SVD Kabsch (fits only)"))

    pose = full_pose()
    rows.append(_time_row("moving average 200 samples, 100k x 6", lambda: filters.moving_average(pose, 200),
                          lambda: ndimage.uniform_filter1d(pose, 200, axis=0), repeats, "uniform_filter1d"))
    gappy = pose.copy()
    gappy[50_000:50_500] = np.nan
    rows.append(_time_row("moving average 200, 100k x 6 with a NaN gap", lambda: filters.moving_average(gappy, 200),
                          lambda: ndimage.uniform_filter1d(pose, 200, axis=0), repeats, "uniform_filter1d (no gap)"))
    rows.append(rate_row("zero-phase Butterworth (order 4), 100k x 6",
                         lambda: filters.butterworth(pose, 6.0, 1000.0, 4), N, "frames/s", repeats))
    return rows


def _time_row(task, fn, peer_fn, repeats, peer_name):
    """Milliseconds per call (lower is better), beside the peer's."""
    ours, peer = ([t * 1e3 for t in times] for times in run_times_pair(fn, peer_fn, repeats))
    return Row(task, statistics.median(ours), "ms", statistics.median(peer), peer_name, False, (min(ours), max(ours)))
