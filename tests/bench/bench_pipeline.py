"""Pipeline benchmarks: rigid-body pose fitting and smoothing of 100,000 frames.

Peers measured in the same run: a per-frame loop over scipy's Rotation.align_vectors
(on a slice, scaled to frames/s) for the pose fit, scipy.ndimage.uniform_filter1d for
the moving average (ours adds the shrinking edges and the NaN-gap handling).
"""

from __future__ import annotations

import statistics

import numpy as np
from scipy import ndimage
from scipy.spatial.transform import Rotation

from capture.markerset import load_marker_set
from pipeline import filters, jaw, rigid
from pipeline.paths import DATA_DIR
from tests.bench.common import Row, rate_row, run_times
from tests.pipeline import synthetic

N = 100_000


def _align_vectors_loop(template, measured):
    out = np.empty((len(measured), 3, 3))
    ca = template.mean(axis=0)
    for f, b in enumerate(measured):
        cb = b.mean(axis=0)
        out[f] = Rotation.align_vectors(b - cb, template - ca)[0].as_matrix()
    return out


def bench(repeats: int) -> list[Row]:
    rows = []
    marker_set = load_marker_set(DATA_DIR / "markers.toml")
    s = synthetic.make(marker_set, rate_hz=1000.0, seconds=N / 1000.0, noise_sd=1e-5)
    skull = marker_set.index("skull")
    template = marker_set.positions[skull]
    measured = s.positions[:, skull]
    loop_n = 5_000
    rows.append(rate_row(
        "batched Kabsch, 3 markers, 100k frames", lambda: rigid.kabsch(template, measured), N, "frames/s",
        repeats, peer_fn=lambda: _align_vectors_loop(template, measured[:loop_n]), peer_count=loop_n,
        peer_name="align_vectors loop"))

    templates = jaw.body_templates(s.positions, marker_set, jaw.rest_mask(s.time_s, 0.0, 0.45))

    def full_pose():
        poses = jaw.body_poses(s.positions, marker_set, templates)
        R, t = jaw.relative_transform(poses)
        return jaw.jaw_pose(R, t, marker_set.reference_point)

    def loop_pose():
        a = _align_vectors_loop(templates.skull, s.positions[:loop_n, skull])
        b = _align_vectors_loop(templates.mandible, s.positions[:loop_n, marker_set.index("mandible")])
        return a, b

    rows.append(rate_row(
        "jaw pose (skull + mandible fits, relative, Euler), 100k", full_pose, N, "frames/s", repeats,
        peer_fn=loop_pose, peer_count=loop_n, peer_name="2x align_vectors loop"))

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
    ours = [t * 1e3 for t in run_times(fn, repeats)]
    peer = [t * 1e3 for t in run_times(peer_fn, repeats)]
    return Row(task, statistics.median(ours), "ms", statistics.median(peer), peer_name, False, (min(ours), max(ours)))
