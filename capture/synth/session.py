"""Render a whole synthetic session: face videos and board footage per camera, and the truth.

`render_session(spec, marker_set, folder)` writes `folder/videos/<cam>.mp4` and
`folder/calibration/<cam>.mp4` and returns the truth (`SessionTruth`); writing
session.toml and the truth tables is the pipeline's job (capture does not import it).

World frame: the calibration board's frame in the first calibration frame (origin
at its first inner corner, x along its rows, y down its columns, z into the board),
as capture.calibration fixes it. The first `hold_frames` board frames hold that
pose, square to the rig, in the middle of the volume, where every camera sees it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

from jawcore.errors import InputError

from ..camera import Rig
from ..markerset import MarkerSet
from ..trajectories import MarkerTrajectories
from ..video import VideoWriter
from . import motion as mo
from .face import Face, digitise_markers, ellipsoid_normals, marker_world, place_markers
from .render import (NoiseSource, compose, draw_board, draw_cuts, draw_discs, ellipse_shape, face_layer, gain_map,
                     over_room, pixel_rays, room_layer, shift_layer, specular_layer, sphere_discs)
from .rig import build_rig, move_rig
from .subject import SubjectSpec


@dataclass
class SessionTruth:
    """What the virtual rig knows. F frames, C cameras, M markers, B board frames.

    time_s (F,); markers: true 3D centres (world, m), n_views = cameras that truly see
    each marker; jaw_pose (F, 6) m/rad (DESIGN.md convention, about the reference point);
    head_pose (F, 6): skull anatomical frame -> world, [t, euler xyz]; visible (F, C, M);
    occluded (F, C, M): hidden by an occluder (a subset of not visible); pixels (F, C, M, 2)
    true distorted image centres at mid-exposure; spurious: one row per drawn reflection
    (camera index, first frame, last frame, x, y, semi-axes a, b px; static ones span all
    frames); board_poses (B, 6) board -> world; board_visible (B, C): the whole board in
    the image, facing the camera within 70 degrees.
    """

    rig: Rig
    face: Face
    time_s: np.ndarray
    markers: MarkerTrajectories
    jaw_pose: np.ndarray
    head_pose: np.ndarray
    visible: np.ndarray
    occluded: np.ndarray
    pixels: np.ndarray
    spurious: np.ndarray
    board_poses: np.ndarray
    board_visible: np.ndarray
    digitised: MarkerSet | None = None
    cut: np.ndarray | None = None   # (F, C, M) fraction of each drawn marker hidden by an edge ([[render.cuts]])
    meta: dict = field(default_factory=dict)


def _strokes(spec: SubjectSpec, ref: np.ndarray) -> dict[str, Callable]:
    m = spec.motion

    def clench(phase, c):
        s = mo.cycle_profile(phase, m.open_fraction, m.close_fraction)
        return mo.clench_pose(s, m.clench_opening_rad * c.scale, m.clench_glide_m * c.scale, m.condyle_m, ref)

    def grind(phase, c):
        psi = mo.cycle_angle(phase, m.grind_active_fraction)
        return mo.grind_pose(psi, m.grind_lateral_m * c.scale, m.grind_depth_m * c.scale, c.side,
                             m.grind_opening_rad * c.scale, m.grind_roll_rad, m.grind_yaw_rad)

    strokes = {"clench": clench, "grind": grind}
    if m.jaw_model_folder is not None:
        chews = {side: mo.jaw_model_chew(m.jaw_model_folder, m.jaw_model_cycle_end_s, mirror=side < 0)
                 for side in (1.0, -1.0)}

        def model(phase, c):
            chew = chews[c.side]
            return chew.at(phase * chew.time_s[-1]) * np.array([c.scale] * 3 + [c.scale] * 3)

        strokes["model"] = model
    return strokes


def jaw_motion(spec: SubjectSpec, marker_set: MarkerSet, rng: np.random.Generator) -> mo.JawMotion:
    """The subject's chewing: rest, then cycles of the configured strokes.

    A jaw-model cycle is stretched in time to each cycle's period."""
    m = spec.motion
    cycles = mo.cycle_schedule(list(m.strokes), m.rest_s, m.period_s, spec.duration_s, m.variability, rng,
                               list(m.sides))
    return mo.JawMotion(cycles, _strokes(spec, marker_set.reference_point))


def _board_path(spec: SubjectSpec, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Board poses in the lab, board -> lab: R (B, 3, 3), t (B, 3).

    The first hold_frames at the reference pose (square to the rig, centred in the
    volume); then a smooth path through random waypoints in a box of +-range around
    the centre, tilted up to +-tilt about the board's x and y and half that about z.
    """
    b = spec.board
    # reference: board x = lab +y (subject's left, image right), board y = lab -z (down), z = lab -x
    R0 = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    centre_b = np.array([(b.columns - 1) * b.square_m / 2, (b.rows - 1) * b.square_m / 2, 0.0])
    n = spec.calibration_frames
    hold = min(max(spec.calibration_hold_frames, 1), n)
    n_way = max(4, (n - hold) // 5)
    way_t = np.linspace(0, 1, n_way)
    way_p = rng.uniform(-1, 1, (n_way, 3)) * spec.board_range_m
    way_r = rng.uniform(-1, 1, (n_way, 3)) * spec.board_tilt_rad * np.array([1, 1, 0.5])
    way_p[0], way_r[0] = 0, 0
    s = np.linspace(0, 1, n - hold)
    pos = CubicSpline(way_t, way_p, bc_type="clamped")(s)
    rot = CubicSpline(way_t, way_r, bc_type="clamped")(s)
    pos = np.vstack([np.zeros((hold, 3)), pos])
    rot = np.vstack([np.zeros((hold, 3)), rot])
    tilt = Rotation.from_rotvec(rot).as_matrix()  # about the board's own axes
    R = R0 @ tilt
    t = pos - np.einsum("nij,j->ni", R, centre_b)
    return R, t


def _cut_fractions(spec: SubjectSpec, names: tuple[str, ...], n_frames: int) -> np.ndarray:
    """(F, C, M) the fraction of each marker's disc hidden by an edge in each view ([[render.cuts]])."""
    cut = np.zeros((n_frames, len(spec.rig.names), len(names)))
    t = np.arange(n_frames) / spec.rate_hz
    for entry in spec.cuts:
        if entry.marker not in names:
            raise InputError(f"{spec.source}: render.cuts: marker {entry.marker!r} is not one of the marker set's "
                             f"({', '.join(names)})")
        on = np.ones(n_frames, bool)
        if entry.blink_s is not None:
            hidden, shown = entry.blink_s
            on = np.mod(t, hidden + shown) < hidden
        c, m = spec.rig.names.index(entry.camera), names.index(entry.marker)
        cut[on, c, m] = np.maximum(cut[on, c, m], entry.fraction)
    return cut


def _occluder_events(spec: SubjectSpec, n_frames: int, n_markers: int, rng: np.random.Generator) -> np.ndarray:
    """(C, F, M) bool: an occluder (a hand, a cup) hides the marker in that camera."""
    C = len(spec.rig.names)
    hidden = np.zeros((C, n_frames, n_markers), bool)
    first = int(spec.motion.rest_s * spec.rate_hz / 2)
    for c in range(C):
        for _ in range(spec.occlusions_per_camera):
            length = int(rng.uniform(*spec.occlusion_s) * spec.rate_hz)
            if n_frames - length <= first:
                continue
            start = int(rng.integers(first, n_frames - length))
            hidden[c, start:start + length, int(rng.integers(n_markers))] = True
    return hidden


@dataclass
class SessionPlan:
    """Everything decided before drawing: truth plus per-camera drawing inputs."""

    truth: SessionTruth
    spec: SubjectSpec
    centres: list          # per camera (F, S, M, 2) px at the sub-exposure samples
    shapes: list           # per camera (F, M, 2, 2)
    radii: list            # per camera (F, M) px
    amplitude: list        # per camera (F, M) grey level
    seen: np.ndarray       # (F, C, M) geometrically visible (before occluders)
    face_centre_w: np.ndarray  # (F, 3)
    head_R0: np.ndarray    # (3, 3) skull axes in the world at frame 0
    board_R: np.ndarray    # (B, 3, 3) board -> world
    board_t: np.ndarray    # (B, 3)
    rngs: list             # independent random streams for drawing, per camera


def plan_session(spec: SubjectSpec, marker_set: MarkerSet) -> SessionPlan:
    """The session's geometry and truth: rig, motion, marker positions, visibility, board path.

    Random streams are split by purpose (placement, motion, occlusions, board, drawing per
    camera, digitising), so a change in how a camera draws does not move the truth.
    """
    rs = spec.rig
    F, C = spec.n_frames, len(rs.names)
    # SeedSequence children do not depend on how many are spawned: the digitising stream,
    # added last, left every other stream (and so the truth of a seed) as it was.
    streams = [np.random.default_rng(s) for s in np.random.SeedSequence(spec.seed).spawn(7 + C)]
    rng_face, rng_head, rng_jaw, rng_occ, rng_board, rng_amp = streams[:6]
    rng_digitise = streams[6 + C]
    time_s = np.arange(F) / spec.rate_hz

    # the world: lab frame L = anatomical axes at rest, origin at the markers' centre
    face = place_markers(marker_set, spec.placement_error_m, rng_face, spec.face_centre_m, spec.face_axes_m)
    digitised = digitise_markers(marker_set, face, spec.digitising_error_m, rng_digitise)
    head = mo.HeadMotion.random(np.eye(3), -face.positions.mean(0), spec.head_pivot_m, spec.head_translation_m,
                                spec.head_rotation_rad, spec.head_frequencies_hz, rng_head)
    rig_lab = build_rig(rs.names, rs.width, rs.height, rs.focal_px, rs.principal_offset_px, rs.distortion,
                        rs.distance_m, rs.azimuth_deg, rs.elevation_deg)
    board_R_lab, board_t_lab = _board_path(spec, rng_board)
    R_wl = board_R_lab[0].T  # world = board at calibration frame 0
    t_wl = -R_wl @ board_t_lab[0]
    rig = move_rig(rig_lab, R_wl, t_wl)

    # motion, sampled within each exposure for motion blur
    jaw = jaw_motion(spec, marker_set, rng_jaw)
    S = max(1, spec.look.blur_samples)
    offsets = (np.arange(S) / (S - 1) - 0.5) * spec.look.exposure_s if S > 1 else np.zeros(1)
    t_all = (time_s[:, None] + offsets[None, :]).ravel()
    jaw_pose_all = jaw.pose(t_all)
    jR, jt = mo.jaw_transform(jaw_pose_all, marker_set.reference_point)
    hR, ht = head.transform(t_all)
    hR, ht = R_wl @ hR, ht @ R_wl.T + t_wl
    pos_all, nrm_all = marker_world(face, hR, ht, jR, jt)
    M = len(face.names)
    pos_all = pos_all.reshape(F, S, M, 3)
    mid = np.arange(F) * S + S // 2
    positions = pos_all[:, S // 2]
    normals = nrm_all.reshape(F, S, M, 3)[:, S // 2]

    # what each camera sees: in front, facing it, wholly inside the image, not occluded
    hidden = _occluder_events(spec, F, M, rng_occ)
    visible = np.zeros((F, C, M), bool)
    seen = np.zeros((F, C, M), bool)
    pixels = np.full((F, C, M, 2), np.nan)
    centres_l, shapes_l, radii_l, amp_l = [], [], [], []
    look = spec.look
    amp_factor = rng_amp.normal(1.0, 0.05, M)  # markers differ a little in reflectivity
    for c, cam in enumerate(rig):
        centres, shape, radius = sphere_discs(cam, pos_all, face.radii[None, None, :])
        pc = cam.to_camera(positions)
        to_cam = -pc @ cam.R  # world direction from marker to camera, unnormalised
        to_cam /= np.linalg.norm(to_cam, axis=-1, keepdims=True)
        facing = (normals * to_cam).sum(-1) >= np.cos(spec.max_view_angle_rad)
        r_mid = radius[:, S // 2]
        lo = np.nanmin(centres, axis=1) - r_mid[..., None] - 3
        hi = np.nanmax(centres, axis=1) + r_mid[..., None] + 3
        inside = np.all(lo >= 0, -1) & (hi[..., 0] <= cam.width - 1) & (hi[..., 1] <= cam.height - 1)
        seen[:, c] = facing & inside & (pc[..., 2] > 0)
        visible[:, c] = seen[:, c] & ~hidden[c]
        pixels[:, c] = centres[:, S // 2]
        gain = gain_map(cam.width, cam.height, look.vignetting, look.gradient)
        ix = np.clip(np.rint(np.nan_to_num(pixels[:, c, :, 0])).astype(int), 0, cam.width - 1)
        iy = np.clip(np.rint(np.nan_to_num(pixels[:, c, :, 1])).astype(int), 0, cam.height - 1)
        dist = np.linalg.norm(pc, axis=-1)
        centres_l.append(centres)
        shapes_l.append(shape[:, S // 2])
        radii_l.append(r_mid)
        amp_l.append(look.marker_dn * gain[iy, ix] * (rs.distance_m / dist) ** 2 * amp_factor)
    occluded = np.transpose(hidden, (1, 0, 2)) & seen
    cut = np.where(visible, _cut_fractions(spec, face.names, F), 0.0)

    bR_w = R_wl @ board_R_lab
    bt_w = board_t_lab @ R_wl.T + t_wl
    board_visible = np.zeros((spec.calibration_frames, C), bool)
    for c, cam in enumerate(rig):
        for k in range(spec.calibration_frames):
            R_cb, t_cb = cam.R @ bR_w[k], cam.R @ bt_w[k] + cam.t
            corners = cam.project(spec.board.outline @ bR_w[k].T + bt_w[k])
            inside = bool(np.all(np.isfinite(corners)) and np.all(corners >= 0)
                          and np.all(corners < [cam.width, cam.height]))
            centre_c = R_cb @ spec.board.outline.mean(0) + t_cb
            facing = R_cb[:, 2] @ centre_c / np.linalg.norm(centre_c) >= np.cos(np.radians(70))
            board_visible[k, c] = inside and facing

    markers = MarkerTrajectories(face.names, time_s, positions, np.zeros((F, M)), visible.sum(1), spec.rate_hz)
    truth = SessionTruth(
        rig=rig, face=face, time_s=time_s, markers=markers, jaw_pose=jaw_pose_all[mid],
        head_pose=mo.rt_to_pose(hR[mid], ht[mid]), visible=visible, occluded=occluded, pixels=pixels,
        spurious=np.zeros((0, 7)), board_poses=mo.rt_to_pose(bR_w, bt_w), board_visible=board_visible,
        digitised=digitised, cut=cut,
        meta={"cycles": [(cy.kind, cy.start_s, cy.period_s, cy.side) for cy in jaw.cycles]},
    )
    return SessionPlan(truth, spec, centres_l, shapes_l, radii_l, amp_l, seen, hR[mid] @ face.centre + ht[mid],
                 hR[mid][0], bR_w, bt_w, streams[6:6 + C])


def _box(mask: np.ndarray, margin_px: float) -> tuple[slice, slice]:
    """(rows, columns) slices of the bounding box of `mask` (H, W), `margin_px` wider each side (in the image)."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return slice(0, 0), slice(0, 0)
    m = int(np.ceil(margin_px))
    return (slice(max(rows[0] - m, 0), min(rows[-1] + m + 1, mask.shape[0])),
            slice(max(cols[0] - m, 0), min(cols[-1] + m + 1, mask.shape[1])))


def render_face_video(plan: SessionPlan, c: int, path: Path, progress: Callable | None,
                      rays: np.ndarray | None = None) -> list[list[float]]:
    """Render and encode camera c's face video; returns the reflections drawn (truth rows).
    rays: the camera's `pixel_rays`, if already computed."""
    spec, truth, look = plan.spec, plan.truth, plan.spec.look
    cam = truth.rig[c]
    rng = plan.rngs[c]
    F = spec.n_frames
    gain = gain_map(cam.width, cam.height, look.vignetting, look.gradient) * np.float32(spec.camera_gain[c])
    noise = NoiseSource(cam.width, cam.height, look.read_noise_dn, rng)
    static = room_layer(cam.width, cam.height, look, gain, rng)
    spurious = []
    # reflections that stay: specks and streaks anywhere (glasses, jewellery, the room)
    n = spec.static_reflections
    xy = rng.uniform([10, 10], [cam.width - 10, cam.height - 10], (n, 2))
    a = rng.uniform(1.0, 6.0, n)
    ab = np.stack([a, a / rng.uniform(1.0, 4.0, n)], -1)
    specks = np.zeros_like(static)   # in front of the face as of the room (a glasses rim, jewellery)
    draw_discs(specks, xy[:, None], ellipse_shape(ab, rng.uniform(0, np.pi, n)), ab.min(1),
               rng.uniform(150, 250, n), look, rng)
    spurious += [[c, 0, F - 1, *p, *q] for p, q in zip(xy, ab)]
    # glints of a few frames near the face (moist lips, teeth, skin)
    skin, cover = face_layer(cam, plan.face_centre_w[0], plan.head_R0, truth.face.axes, look, gain, rng, rays)
    spot = plan.head_R0 @ (spec.specular_at_m - truth.face.centre) + plan.face_centre_w[0]
    shine = specular_layer(cam, spot, plan.head_R0 @ ellipsoid_normals(spec.specular_at_m, truth.face.centre,
                                                                       truth.face.axes), look, gain)
    if shine is not None:
        skin = np.clip(skin + shine, 0, 255).astype(np.uint8)
    centre_px = cam.project(plan.face_centre_w)
    shift = centre_px - centre_px[0]
    face_box = _box(cover > 0, np.nanmax(np.abs(shift), initial=0.0) + 2)
    n = spec.transient_reflections
    box_lo = np.maximum(np.nanmin(centre_px, 0) - 150, 10)
    box_hi = np.minimum(np.nanmax(centre_px, 0) + 150, [cam.width - 10, cam.height - 10])
    t_start = rng.integers(0, F, n)
    t_stop = np.minimum(F - 1, t_start + rng.integers(0, 8, n))
    t_xy = rng.uniform(box_lo, box_hi, (n, 2))
    a = rng.uniform(1.0, 4.0, n)
    t_ab = np.stack([a, a / rng.uniform(1.0, 3.0, n)], -1)
    t_shape = ellipse_shape(t_ab, rng.uniform(0, np.pi, n))
    t_amp = rng.uniform(150, 255, n)
    spurious += [[c, s0, s1, *p, *q] for s0, s1, p, q in zip(t_start, t_stop, t_xy, t_ab)]

    centres, shapes, radii, amp = plan.centres[c], plan.shapes[c], plan.radii[c], plan.amplitude[c]
    visible, occluded = truth.visible[:, c], truth.occluded[:, c]
    gain_c = np.float32(spec.camera_gain[c])
    S = centres.shape[1]
    cut = truth.cut[:, c]
    cut_dir = np.zeros((cut.shape[1], 2))
    cut_level = np.full(cut.shape[1], look.occluder_dn)
    for entry in spec.cuts:
        if entry.camera == cam.name:
            m = truth.face.names.index(entry.marker)
            cut_dir[m] = [np.cos(entry.angle_rad), np.sin(entry.angle_rad)]
            cut_level[m] = entry.level_dn
    with VideoWriter(path, spec.rate_hz, cam.width, cam.height, spec.codec) as writer:
        for i in range(F):
            base = static.copy()
            if np.all(np.isfinite(shift[i])):   # the face moves within its box: composite there only
                base[face_box] = over_room(static[face_box], shift_layer(skin[face_box], shift[i]),
                                           shift_layer(cover[face_box], shift[i]))
            base = cv2.max(base, specks)
            frame = compose(base, noise.frame())
            glint = (t_start <= i) & (i <= t_stop)
            if glint.any():
                draw_discs(frame, t_xy[glint, None], t_shape[glint], t_ab[glint].min(1), t_amp[glint], look, rng)
            m = visible[i]
            draw_discs(frame, centres[i][:, m].transpose(1, 0, 2), shapes[i, m], radii[i, m], amp[i, m] * gain_c,
                       look, rng)
            m = cut[i] > 0
            if m.any():   # an edge over part of the marker, moving with it (mid-exposure)
                draw_cuts(frame, centres[i][S // 2, m], radii[i, m], cut_dir[m], cut[i, m], cut_level[m])
            m = occluded[i]
            if m.any():  # a dark occluder (a finger, a cup's rim) over the marker, a little off-centre
                r = radii[i, m]
                off = np.stack([0.3 * r, -0.2 * r], -1)
                draw_discs(frame, (centres[i][:, m] + off).transpose(1, 0, 2), shapes[i, m] / 2.5, 2.5 * r,
                           np.full(m.sum(), look.occluder_dn), look, rng, flat=True)
            writer.write(frame)
            if progress:
                progress()
    return spurious


def render_board_video(plan: SessionPlan, c: int, path: Path, progress: Callable | None,
                       rays: np.ndarray | None = None) -> None:
    spec, look = plan.spec, plan.spec.look
    cam = plan.truth.rig[c]
    rng = plan.rngs[c]
    gain = gain_map(cam.width, cam.height, look.vignetting, look.gradient)
    noise = NoiseSource(cam.width, cam.height, look.read_noise_dn, rng)
    room = room_layer(cam.width, cam.height, look, gain, rng)
    rays = pixel_rays(cam) if rays is None else rays
    with VideoWriter(path, spec.calibration_rate_hz, cam.width, cam.height, spec.codec) as writer:
        for k in range(spec.calibration_frames):
            img = room.copy()
            draw_board(img, cam, rays, spec.board, cam.R @ plan.board_R[k], cam.R @ plan.board_t[k] + cam.t,
                       look, gain)
            writer.write(compose(img, noise.frame()))
            if progress:
                progress()


def render_session(spec: SubjectSpec, marker_set: MarkerSet, folder: str | Path,
                   progress: Callable | None = None) -> SessionTruth:
    """Render the face videos and board footage of `spec` into folder/videos, folder/calibration;
    returns the truth. `progress()` is called once per frame written."""
    folder = Path(folder)
    plan = plan_session(spec, marker_set)
    (folder / "videos").mkdir(parents=True, exist_ok=True)
    (folder / "calibration").mkdir(parents=True, exist_ok=True)
    spurious = []
    for c, cam in enumerate(plan.truth.rig):
        rays = pixel_rays(cam)   # each pixel's ray: the face's and the board's
        spurious += render_face_video(plan, c, folder / "videos" / f"{cam.name}.mp4", progress, rays)
        render_board_video(plan, c, folder / "calibration" / f"{cam.name}.mp4", progress, rays)
    plan.truth.spurious = np.array(spurious, float).reshape(-1, 7)
    return plan.truth
