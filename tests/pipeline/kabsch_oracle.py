"""An all-marker Kabsch fit written with scipy (Rotation.align_vectors), independent of
jawcore.rigid: the oracle the marker-set tests compare `jawlab process` with."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def align(template: np.ndarray, points: np.ndarray) -> Rotation:
    """Rotation (scipy) that carries template (K, 3) onto points (K, 3), both about their centroids."""
    rot, _ = Rotation.align_vectors(points - points.mean(0), template - template.mean(0))
    return rot


def procrustes(frames: np.ndarray, iterations: int = 5) -> np.ndarray:
    """Mean shape (K, 3) of (F, K, 3) frames, in the first frame's coordinates (generalised Procrustes)."""
    template = frames[0]
    for _ in range(iterations):
        back = [align(template, f).inv().apply(f - f.mean(0)) + template.mean(0) for f in frames]
        template = np.mean(back, axis=0)
    return template
