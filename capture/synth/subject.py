"""A subject description for the virtual rig: a subject file layered over data/synth.toml.

The subject file names the subject and its seed and overrides any key of
data/synth.toml (the one home of every default); an unknown key is an error with a
suggestion (jawcore.settings.layer). The merged document is then read key by key
(jawcore.settings.Section), every key required, so the renderer can trust its inputs.
Lengths in the files are mm, angles degrees; the spec holds SI units.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from jawcore.settings import Section, layer

from ..calibration import Board
from ..markerset import jaw_model_to_jawlab
from .render import Look

STROKES = ("clench", "grind", "model")


@dataclass(frozen=True)
class RigSpec:
    names: tuple[str, ...]
    width: int
    height: int
    distance_m: float
    azimuth_deg: np.ndarray
    elevation_deg: np.ndarray
    focal_px: np.ndarray
    principal_offset_px: np.ndarray
    distortion: np.ndarray


@dataclass(frozen=True)
class MotionSpec:
    kind: str                   # "cycles" or "jaw_model"
    rest_s: float
    period_s: float
    variability: float
    strokes: tuple[str, ...]
    sides: tuple[float, ...]
    open_fraction: float
    close_fraction: float
    condyle_m: np.ndarray
    clench_opening_rad: float
    clench_glide_m: np.ndarray  # forward, down
    grind_lateral_m: float
    grind_depth_m: float
    grind_opening_rad: float
    grind_roll_rad: float
    grind_yaw_rad: float
    grind_active_fraction: float
    jaw_model_folder: Path | None
    jaw_model_cycle_end_s: float


@dataclass(frozen=True)
class CutSpec:
    """A marker partly hidden in one view ([[render.cuts]]): the fraction of its disc behind
    a straight edge on the side `angle_rad` (image: 0 right, pi/2 down), of grey level
    `level_dn`; hidden `blink_s` = (on, off) seconds in turn, or always (None)."""

    marker: str
    camera: str
    fraction: float
    angle_rad: float
    level_dn: float
    blink_s: tuple[float, float] | None


@dataclass(frozen=True)
class SubjectSpec:
    """Everything the virtual rig needs to render one session (SI units)."""

    subject: str
    seed: int
    duration_s: float
    rate_hz: float
    codec: str
    placement_error_m: float
    digitise: bool              # write the subject's digitised marker set into the session
    digitising_error_m: float   # per axis, sigma: how well the set-up measured each marker
    face_centre_m: np.ndarray
    face_axes_m: np.ndarray
    max_view_angle_rad: float
    motion: MotionSpec
    head_translation_m: float
    head_rotation_rad: float
    head_frequencies_hz: np.ndarray
    head_pivot_m: np.ndarray
    rig: RigSpec
    look: Look
    occlusions_per_camera: int
    occlusion_s: np.ndarray
    static_reflections: int
    transient_reflections: int
    camera_gain: np.ndarray     # (C,) each camera's gain over the look's levels
    specular_at_m: np.ndarray   # (3,) the highlight's centre, jawlab anatomical frame
    cuts: tuple[CutSpec, ...]
    board: Board
    calibration_frames: int
    calibration_rate_hz: float
    calibration_hold_frames: int
    board_range_m: np.ndarray
    board_tilt_rad: float
    source: str = ""

    @property
    def n_frames(self) -> int:
        return int(round(self.duration_s * self.rate_hz))


def _per_camera(table: Section, key: str, n: int, width: int | None = None) -> np.ndarray:
    """A value given once for all cameras or once per camera, as (n,) or (n, width)."""
    value = table.raw(key)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise table.fail(key, f"must be numbers, got {value!r}") from None
    if isinstance(value, bool) or not np.isfinite(arr).all():
        raise table.fail(key, f"must be finite numbers, got {value!r}")
    if width is None:
        if arr.ndim == 0:
            return np.full(n, float(arr))
        if arr.shape != (n,):
            raise table.fail(key, f"must be one number or {n} (one per camera)")
        return arr
    if arr.shape == (width,):
        return np.tile(arr, (n, 1))
    if arr.shape != (n, width):
        raise table.fail(key, f"must be {width} numbers or {n} lists of {width}")
    return arr


def _jaw_model(points: list[float]) -> np.ndarray:
    return jaw_model_to_jawlab(np.asarray(points, dtype=float))


def _cut(entry: Section, cameras: list[str], look: Look) -> CutSpec:
    """One [[render.cuts]] entry, checked."""
    camera = entry.string("camera", choices=cameras)
    fraction = entry.number("fraction", low=0, high=0.6, low_open=True)
    blink = entry.numbers("blink_s", 2, low=0) if entry.has("blink_s") else None
    if blink is not None and blink[0] <= 0:
        raise entry.fail("blink_s", f"the time hidden must be positive, got {blink!r}")
    level = entry.number("level_dn", low=0, high=255) if entry.has("level_dn") else look.occluder_dn
    return CutSpec(entry.string("marker"), camera, fraction, np.radians(entry.number("angle_deg")), level,
                   tuple(blink) if blink is not None else None)


def merge_subject(defaults: Mapping, subject: Mapping, source: str) -> tuple[str, int, dict, dict]:
    """A subject document over the rig's defaults: (subject id, seed, merged settings, the
    subject's [processing] table). `subject` and `seed` are the subject file's own (the
    defaults have none); [processing] goes to the session (processing.toml's tables)."""
    doc = Section(source, subject)
    name = doc.string("subject")
    if not name:
        raise doc.fail("subject", "must not be empty")
    seed = doc.integer("seed", low=0)
    processing = doc.raw("processing", {})
    if not isinstance(processing, Mapping):
        raise doc.fail("processing", f"must be a table, got {processing!r}")
    rest = {k: v for k, v in subject.items() if k not in ("subject", "seed", "processing")}
    return name, seed, layer(defaults, rest, source), dict(processing)


def subject_spec(name: str, seed: int, doc: Mapping, source: str) -> SubjectSpec:
    """Read a merged subject document (`merge_subject`) strictly; `source` names it in errors.
    Relative paths (motion.jaw_model.folder) must already be absolute.

    Anatomical points (face.centre_mm, head.pivot_mm, motion.condyle_mm) are in the jaw
    model's frame, like data/markers.toml; face.axes_mm are the face ellipsoid's semi-axes
    along jawlab's x (anterior), y (left), z (up).
    """
    top = Section(source, doc)
    top.string("marker_set")      # resolved by the caller
    rig_t = top.section("rig")
    names = rig_t.strings("cameras")
    if not all(names):
        raise rig_t.fail("cameras", "camera names must not be empty")
    if len(names) < 2:
        raise rig_t.fail("cameras", f"the rig needs at least 2 cameras, found {len(names)}")
    if len(set(names)) != len(names):
        raise rig_t.fail("cameras", "camera names must be unique")
    n = len(names)
    width, height = rig_t.integer("width", low=2), rig_t.integer("height", low=2)
    if width % 2 or height % 2:
        raise rig_t.fail("width", "the width and height must be even (video encoding)")
    rig = RigSpec(tuple(names), width, height, rig_t.number("distance_m", low=0, low_open=True),
                  _per_camera(rig_t, "azimuth_deg", n), _per_camera(rig_t, "elevation_deg", n),
                  _per_camera(rig_t, "focal_px", n), _per_camera(rig_t, "principal_offset_px", n, 2),
                  _per_camera(rig_t, "distortion", n, 5))
    if np.any(rig.focal_px <= 0):
        raise rig_t.fail("focal_px", "must be positive")

    mo = top.section("motion")
    kind = mo.string("kind", choices=("cycles", "jaw_model"))
    strokes = mo.strings("strokes", nonempty=True)
    if any(s not in STROKES for s in strokes):
        raise mo.fail("strokes", f"must be a list of {', '.join(STROKES)}, got {strokes!r}")
    if kind == "jaw_model" and strokes != ["model"]:
        raise mo.fail("strokes", f"must be [\"model\"] with kind = \"jaw_model\", got {strokes!r}")
    sides = tuple(mo.numbers("sides"))
    if not sides or any(s not in (-1.0, 1.0) for s in sides):
        raise mo.fail("sides", "entries must be 1 (left) or -1 (right)")
    clench, grind, jm = mo.section("clench"), mo.section("grind"), mo.section("jaw_model")
    folder_name = jm.string("folder")
    folder = Path(folder_name) if "model" in strokes else None
    deg = np.radians
    positive = dict(low=0, low_open=True)
    motion = MotionSpec(
        kind, mo.number("rest_s", low=0), mo.number("period_s", **positive), mo.number("variability", low=0),
        tuple(strokes), sides, mo.number("open_fraction", **positive), mo.number("close_fraction", **positive),
        _jaw_model(mo.numbers("condyle_mm", 3)),
        deg(clench.number("opening_deg")), np.asarray(clench.numbers("glide_mm", 2)) * 1e-3,
        grind.number("lateral_mm") * 1e-3, grind.number("depth_mm") * 1e-3,
        deg(grind.number("opening_deg")), deg(grind.number("roll_deg")),
        deg(grind.number("yaw_deg")), grind.number("active_fraction", **positive),
        folder, jm.number("cycle_end_s", **positive),
    )
    if motion.open_fraction + motion.close_fraction > 1 or motion.grind_active_fraction > 1:
        raise mo.fail("open_fraction", "stroke fractions of a cycle must add up to at most 1")

    render = top.section("render")
    # Look's fields are [render] values of the same names, all numbers, blur_samples a count
    look = Look(**{f.name: (render.integer(f.name, low=1) if f.name == "blur_samples" else render.number(f.name))
                   for f in fields(Look)})
    cal = top.section("calibration")
    corners = cal.integers("inner_corners", 2)
    board = Board(corners[0], corners[1], cal.number("square_mm", **positive) * 1e-3,
                  cal.number("margin_squares", low=0))
    if board.columns < 3 or board.rows < 3 or board.columns == board.rows:
        raise cal.fail("inner_corners", "must be two different counts >= 3 (a square board has no unique "
                       "orientation)")
    face = top.section("face")
    session = top.section("session")
    duration = session.number("duration_s", **positive)
    if not motion.rest_s < duration:
        raise mo.fail("rest_s", f"must lie within the session (0 to {duration:g} s)")
    head = top.section("head")
    spec = SubjectSpec(
        subject=name, seed=seed, duration_s=duration,
        rate_hz=session.number("rate_hz", **positive), codec=session.string("codec", choices=("av1", "h264")),
        placement_error_m=face.number("placement_error_mm", low=0) * 1e-3,
        digitise=face.boolean("digitise"),
        digitising_error_m=face.number("digitising_error_mm", low=0) * 1e-3,
        face_centre_m=_jaw_model(face.numbers("centre_mm", 3)),
        face_axes_m=np.asarray(face.numbers("axes_mm", 3, low=0)) * 1e-3,
        max_view_angle_rad=deg(face.number("max_view_angle_deg", **positive)),
        motion=motion,
        head_translation_m=head.number("translation_mm", low=0) * 1e-3,
        head_rotation_rad=deg(head.number("rotation_deg", low=0)),
        head_frequencies_hz=np.asarray(head.numbers("frequencies_hz")),
        head_pivot_m=_jaw_model(head.numbers("pivot_mm", 3)),
        rig=rig, look=look,
        occlusions_per_camera=render.integer("occlusions_per_camera", low=0),
        occlusion_s=np.asarray(render.numbers("occlusion_s", 2, low=0)),
        static_reflections=render.integer("static_reflections", low=0),
        transient_reflections=render.integer("transient_reflections", low=0),
        camera_gain=_per_camera(render, "camera_gain", n),
        specular_at_m=_jaw_model(render.numbers("specular_at_mm", 3)),
        cuts=tuple(_cut(entry, names, look) for entry in render.sections("cuts")),
        board=board, calibration_frames=cal.integer("frames", low=1),
        calibration_rate_hz=cal.number("rate_hz", **positive),
        calibration_hold_frames=cal.integer("hold_frames", low=0),
        board_range_m=np.asarray(cal.numbers("range_mm", 3)) * 1e-3,
        board_tilt_rad=deg(cal.number("tilt_deg")),
        source=source,
    )
    top.finish()
    return spec
