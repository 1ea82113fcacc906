"""Muscles in Rerun: each a line from its origin (skull) to its insertion (mandible) that moves
with the mandible and is coloured by its length change, and its length over time.

Entities (under `root`):
  world/muscles                LineStrips3D per frame (one strip per muscle), labelled
  muscles/length               Scalars (F, K) mm, one line per muscle
  muscles/length_change        Scalars (F, K) percent of the rest length
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import rerun as rr

from ..rigid import apply
from .capture import entity
from .common import capture_indexes, diverging_colors, log_series_style, palette


def muscle_endpoints(origins: np.ndarray, insertions: np.ndarray, skull_R: np.ndarray, skull_t: np.ndarray,
                     mandible_R: np.ndarray, mandible_t: np.ndarray) -> np.ndarray:
    """World endpoints (F, K, 2, 3) of K muscles: origins (K, 3) in the skull frame and
    insertions (K, 3) in the mandible frame (m), carried by the bodies' poses (F, 3, 3), (F, 3)."""
    o = apply(skull_R, skull_t, origins)
    i = apply(mandible_R, mandible_t, insertions)
    return np.stack([o, i], axis=2)


def log_muscles(rec: rr.RecordingStream, names: Sequence[str], endpoints: np.ndarray, lengths_mm: np.ndarray,
                frames: np.ndarray, time_s: np.ndarray, rest_mm: np.ndarray | None = None,
                root: str = "/") -> None:
    """K muscles over F frames: endpoints (F, K, 2, 3) m in the world, lengths (F, K) mm.

    The colour is the change from `rest_mm` (default: the first frame with a length),
    red lengthening and blue shortening, full colour at the largest change seen.
    """
    lengths_mm = np.asarray(lengths_mm, dtype=float)
    if rest_mm is None:
        rest_mm = np.array([col[np.isfinite(col)][0] if np.isfinite(col).any() else np.nan
                            for col in lengths_mm.T])
    change_pct = 100.0 * (lengths_mm - rest_mm) / rest_mm
    scale = float(np.nanmax(np.abs(change_pct))) if np.isfinite(change_pct).any() else 1.0
    n_frames, n_muscles = lengths_mm.shape
    indexes = capture_indexes(frames, time_s)
    endpoints = np.asarray(endpoints, dtype=float)
    valid = np.isfinite(endpoints).all(axis=(2, 3))
    rows, inst = np.nonzero(valid)
    rec.send_columns(
        entity(root, "world/muscles"),
        indexes=indexes,
        columns=rr.LineStrips3D.columns(
            strips=endpoints[rows, inst],
            colors=diverging_colors(change_pct[rows, inst], scale),
            labels=np.asarray(names, dtype=object)[inst],
            radii=np.full(len(rows), 0.0012, np.float32),
        ).partition(valid.sum(axis=1)),
    )
    rec.log(entity(root, "world/muscles"), rr.LineStrips3D.from_fields(show_labels=False), static=True)
    colors = palette(n_muscles)
    log_series_style(rec, entity(root, "muscles/length"), names, colors)
    rec.send_columns(entity(root, "muscles/length"), indexes=indexes,
                     columns=rr.Scalars.columns(scalars=lengths_mm))
    log_series_style(rec, entity(root, "muscles/length_change"), names, colors)
    rec.send_columns(entity(root, "muscles/length_change"), indexes=indexes,
                     columns=rr.Scalars.columns(scalars=change_pct))
