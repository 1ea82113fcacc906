"""The marker set: names, the rigid body each marker is on, nominal positions.

Read from a TOML file (default `data/markers.toml`). Positions there are in the
jaw model's anatomical frame (+x left, +y posterior, +z superior, mm); here they
are converted to jawlab's frame (x anterior, y left, z superior) in metres.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError

BODIES = ("skull", "mandible")


def jaw_model_to_jawlab(points_mm: np.ndarray) -> np.ndarray:
    """Points (..., 3) in the jaw model's frame, mm, to jawlab's frame, metres.

    jawlab x (anterior) = -y_model, y (left) = x_model, z (superior) = z_model.
    """
    p = np.asarray(points_mm, dtype=float)
    return np.stack([-p[..., 1], p[..., 0], p[..., 2]], axis=-1) * 1e-3


@dataclass(frozen=True)
class MarkerSet:
    """Markers in a fixed order.

    names: (M,) marker names; bodies: (M,) "skull" or "mandible";
    positions: (M, 3) nominal positions in jawlab's anatomical frame, metres;
    diameters: (M,) marker diameters, metres; reference_point: (3,) the mandibular
    point whose translation the jaw pose reports, metres, same frame.
    """

    names: tuple[str, ...]
    bodies: tuple[str, ...]
    positions: np.ndarray
    diameters: np.ndarray
    reference_point: np.ndarray
    reference_name: str = "lower incisor"

    def __len__(self) -> int:
        return len(self.names)

    def index(self, body: str) -> np.ndarray:
        """Indices of the markers on `body`."""
        return np.array([i for i, b in enumerate(self.bodies) if b == body], dtype=int)


def load_marker_set(path: str | Path) -> MarkerSet:
    """Read and validate a marker-set TOML file."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from None
    if doc.get("units", "mm") != "mm" or doc.get("frame", "jaw-model") != "jaw-model":
        raise InputError(f"{path}: positions must be given in mm in the jaw-model frame")
    markers = doc.get("marker")
    if not isinstance(markers, list) or not markers:
        raise InputError(f"{path}: no [[marker]] entries")
    names, bodies, positions, diameters = [], [], [], []
    for i, m in enumerate(markers):
        try:
            name, body, pos = str(m["name"]), str(m["body"]), m["position"]
        except KeyError as exc:
            raise InputError(f"{path}: marker {i + 1} has no {exc.args[0]!r}") from None
        if body not in BODIES:
            raise InputError(f"{path}: marker '{name}' is on unknown body '{body}' (use {' or '.join(BODIES)})")
        if name in names:
            raise InputError(f"{path}: marker name '{name}' appears twice")
        if len(pos) != 3 or not all(isinstance(v, (int, float)) for v in pos):
            raise InputError(f"{path}: marker '{name}' position must be 3 numbers")
        diameter = float(m.get("diameter", 6.0))
        if not diameter > 0:
            raise InputError(f"{path}: marker '{name}' diameter must be positive")
        names.append(name)
        bodies.append(body)
        positions.append(pos)
        diameters.append(diameter)
    for body in BODIES:
        if bodies.count(body) < 3:
            raise InputError(f"{path}: the {body} needs at least 3 markers, found {bodies.count(body)}")
    ref = doc.get("reference_point")
    if ref is None or len(ref) != 3:
        raise InputError(f"{path}: 'reference_point' must be 3 numbers (mm, jaw-model frame)")
    return MarkerSet(
        names=tuple(names),
        bodies=tuple(bodies),
        positions=jaw_model_to_jawlab(np.array(positions)),
        diameters=np.array(diameters) * 1e-3,
        reference_point=jaw_model_to_jawlab(np.array(ref)),
        reference_name=str(doc.get("reference_name", "reference point")),
    )
