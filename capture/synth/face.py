"""Markers on a subject's face: the marker set placed with a per-subject error, moved by the head and jaw.

The face is an ellipsoid (centre, semi-axes, in the anatomical frame): it gives each
marker its skin normal (for the grazing-angle visibility test of the renderer) and
the outline of the face drawn behind the markers.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..markerset import MarkerSet


@dataclass(frozen=True)
class Face:
    """A subject's markers in the anatomical frame at rest, metres.

    names (M,), bodies (M,) "skull"/"mandible"; positions (M, 3) where the markers
    really sit (nominal + placement error); normals (M, 3) unit skin normals;
    radii (M,) marker radii; centre (3,), axes (3,) the face ellipsoid.
    """

    names: tuple[str, ...]
    bodies: tuple[str, ...]
    positions: np.ndarray
    normals: np.ndarray
    radii: np.ndarray
    centre: np.ndarray
    axes: np.ndarray

    @property
    def on_mandible(self) -> np.ndarray:
        return np.array([b == "mandible" for b in self.bodies])


def ellipsoid_normals(points: np.ndarray, centre: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Outward normals (..., 3) of the ellipsoid through each point (gradient of sum((p-c)^2/a^2))."""
    g = (np.asarray(points) - centre) / np.asarray(axes) ** 2
    return g / np.linalg.norm(g, axis=-1, keepdims=True)


def place_markers(marker_set: MarkerSet, placement_error_m: float, rng: np.random.Generator,
                  centre: np.ndarray, axes: np.ndarray) -> Face:
    """Put the marker set on a face: each marker off its nominal spot by N(0, error^2) per axis.

    The error is clipped at 2.5 sigma (an experimenter does not miss by more) and, like a
    real subject's, is unknown to the pipeline, which only has the nominal positions.
    """
    nominal = np.asarray(marker_set.positions, dtype=float)
    error = placement_error_m * np.clip(rng.standard_normal(nominal.shape), -2.5, 2.5)
    positions = nominal + error
    centre, axes = np.asarray(centre, float), np.asarray(axes, float)
    return Face(marker_set.names, marker_set.bodies, positions, ellipsoid_normals(positions, centre, axes),
                np.asarray(marker_set.diameters, float) / 2, centre, axes)


def digitise_markers(marker_set: MarkerSet, face: Face, digitising_error_m: float,
                     rng: np.random.Generator) -> MarkerSet:
    """The marker set as a lab measures it on this subject at set-up: where the markers
    really sit (face.positions) off by N(0, error^2) per axis, layout "digitised".

    This is an input the lab has (a probe or scan against anatomical landmarks), unlike
    the placement error itself; the truth stays with the rig.
    """
    error = digitising_error_m * rng.standard_normal(face.positions.shape)
    note = (f"virtual rig: the subject's true marker positions digitised with {digitising_error_m * 1e3:g} mm "
            "error per axis (sigma)")
    return replace(marker_set, positions=face.positions + error, layout="digitised", layout_note=note)


def marker_world(face: Face, head_R: np.ndarray, head_t: np.ndarray, jaw_R: np.ndarray,
                 jaw_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Marker centres and skin normals in the world, (N, M, 3) each.

    head_R (N, 3, 3), head_t (N, 3): skull (anatomical) -> world. jaw_R, jaw_t (N, ...):
    mandible at rest -> skull (motion.jaw_transform). Skull markers follow the head only.
    """
    mand = face.on_mandible
    p_skull = np.broadcast_to(face.positions, (len(head_R),) + face.positions.shape).copy()
    n_skull = np.broadcast_to(face.normals, p_skull.shape).copy()
    p_skull[:, mand] = np.einsum("nij,mj->nmi", jaw_R, face.positions[mand]) + jaw_t[:, None]
    n_skull[:, mand] = np.einsum("nij,mj->nmi", jaw_R, face.normals[mand])
    positions = np.einsum("nij,nmj->nmi", head_R, p_skull) + head_t[:, None]
    normals = np.einsum("nij,nmj->nmi", head_R, n_skull)
    return positions, normals
