"""Test inputs with a known truth, made without the code under test.

A rig of cameras on an arc about 0.5 m in front of the face, a chewing motion of
the marker set (rest, then opening/closing and grinding, with head motion), and
the 2D observations such a rig would make: projections through
`capture.camera.Camera.project` with pixel noise, runs of occlusion per camera and
marker, and spurious bright points (random, and some close to markers).
Also grey images of blurred discs at known sub-pixel centres (supersampled).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from capture.camera import Camera, Rig

# The face sits about here in the world (m): the marker set's frame is moved so its
# markers' centroid is at the origin, x anterior toward the cameras.


def make_rig(n_cameras: int = 4, distance: float = 0.5, distortion: bool = True, seed: int = 0) -> Rig:
    """Cameras on an arc of +-40 deg (azimuth) in front of the origin, 1280x720, f ~ 1000 px."""
    rng = np.random.default_rng(seed)
    cams = []
    for k in range(n_cameras):
        az = np.deg2rad(-40 + 80 * k / max(n_cameras - 1, 1))
        el = np.deg2rad(10.0 if k % 2 else -5.0)
        centre = distance * np.array([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)])
        z = -centre / np.linalg.norm(centre)
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])
        f = 1000 + 20 * rng.standard_normal()
        K = [[f, 0, 640 + 5 * rng.standard_normal()], [0, f, 360 + 5 * rng.standard_normal()], [0, 0, 1]]
        dist = [-0.1 + 0.02 * rng.standard_normal(), 0.05, 0.0005, -0.0003, 0.0] if distortion else [0.0] * 5
        cams.append(Camera(f"cam{k}", 1280, 720, K, dist, R, -R @ centre))
    return Rig(cams)


def chewing_motion(marker_positions: np.ndarray, bodies: tuple[str, ...], n_frames: int,
                   rate_hz: float, rest_s: float = 0.5, seed: int = 0) -> np.ndarray:
    """True world positions (F, M, 3) m of the markers: rest, then 1.2 Hz chewing with head motion.

    The mandible rotates (opening up to ~14 deg about a lateral axis through the
    condyles) and shifts laterally; the head turns and sways a few degrees and mm.
    """
    rng = np.random.default_rng(seed)
    shape = marker_positions - marker_positions.mean(axis=0)
    t = np.arange(n_frames) / rate_hz
    chew = np.clip(t - rest_s, 0, None)
    phase = 2 * np.pi * 1.2 * chew
    opening = np.deg2rad(7.0) * (1 - np.cos(phase)) * (chew > 0)
    lateral = 0.004 * np.sin(phase) * (chew > 0)
    protrusion = -0.003 * (1 - np.cos(phase)) * (chew > 0)
    condyle = np.array([-0.01, 0.0, 0.04]) - marker_positions.mean(axis=0)
    jaw = np.array([b == "mandible" for b in bodies])
    local = np.repeat(shape[None], n_frames, axis=0)
    R_jaw = Rotation.from_euler("y", opening[:, None]).as_matrix()  # (F, 3, 3)
    moved = np.einsum("fij,mj->fmi", R_jaw, shape[jaw] - condyle) + condyle
    moved += np.stack([protrusion, lateral, np.zeros(n_frames)], axis=1)[:, None]
    local[:, jaw] = moved
    w = 2 * np.pi * np.array([0.31, 0.23, 0.17])
    ph = rng.uniform(0, 2 * np.pi, 3)
    angles = np.deg2rad(4.0) * np.sin(w[None] * t[:, None] + ph)
    R_head = Rotation.from_euler("xyz", angles).as_matrix()
    sway = 0.008 * np.sin(w[None] * 1.3 * t[:, None] + ph[::-1])
    return np.einsum("fij,fmj->fmi", R_head, local) + sway[:, None]


@dataclass
class Observations:
    """Per frame, per camera: detected pixel centres (n, 2) and each detection's true marker (-1 spurious)."""

    centres: list[list[np.ndarray]]
    truth: list[list[np.ndarray]]
    visible: np.ndarray  # (F, C, M) bool: the marker is detected in that view


def observe(rig: Rig, positions: np.ndarray, noise_px: float = 0.1, occlusion_rate: float = 0.01,
            occlusion_frames: tuple[int, int] = (3, 30), spurious_per_frame: float = 1.0,
            near_spurious_rate: float = 0.02, rest_frames: int = 0, seed: int = 0) -> Observations:
    """What the rig sees of markers at `positions` (F, M, 3): noisy, occluded, with spurious points.

    Occlusions start with probability `occlusion_rate` per frame, camera and marker and
    last a random number of frames in `occlusion_frames`, but never in the first
    `rest_frames`. Spurious points: Poisson(`spurious_per_frame`) uniform in the image per
    camera, plus, with probability `near_spurious_rate` per view of a marker, one within 6-20
    px of it (a reflection near a marker).
    """
    rng = np.random.default_rng(seed)
    n_frames, n_markers = positions.shape[:2]
    n_cams = len(rig)
    px = rig.project(positions)  # (C, F, M, 2)
    visible = np.ones((n_frames, n_cams, n_markers), dtype=bool)
    for c in range(n_cams):
        for m in range(n_markers):
            f = rest_frames
            while f < n_frames:
                if rng.random() < occlusion_rate:
                    length = rng.integers(*occlusion_frames)
                    visible[f:f + length, c, m] = False
                    f += length
                f += 1
    inside = (px[..., 0] > 5) & (px[..., 0] < 1275) & (px[..., 1] > 5) & (px[..., 1] < 715)
    visible &= inside.transpose(1, 0, 2)
    centres, truth = [], []
    for f in range(n_frames):
        fc, ft = [], []
        for c in range(n_cams):
            vis = np.flatnonzero(visible[f, c])
            pts = [px[c, f, vis] + rng.normal(0, noise_px, (len(vis), 2))]
            lab = [vis]
            n_spur = rng.poisson(spurious_per_frame)
            pts.append(rng.uniform([0, 0], [1280, 720], (n_spur, 2)))
            lab.append(np.full(n_spur, -1))
            near = vis[rng.random(len(vis)) < near_spurious_rate]
            if len(near):
                ang = rng.uniform(0, 2 * np.pi, len(near))
                r = rng.uniform(6, 20, len(near))
                pts.append(px[c, f, near] + np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1))
                lab.append(np.full(len(near), -1))
            p, lb = np.concatenate(pts), np.concatenate(lab)
            order = rng.permutation(len(p))  # detection order carries no identity
            fc.append(p[order])
            ft.append(lb[order])
        centres.append(fc)
        truth.append(ft)
    return Observations(centres, truth, visible)


def draw_discs(shape: tuple[int, int], centres: np.ndarray, radius: float, level: float = 200,
               background: float = 30, blur_sigma: float = 1.0, noise: float = 2.0,
               gradient: float = 0.0, supersample: int = 8, seed: int = 0) -> np.ndarray:
    """uint8 grey image of bright discs at sub-pixel `centres` (n, 2) (x, y; pixel centres at integers).

    Each pixel gets the disc's area fraction over it (supersampled), then a Gaussian blur,
    a left-to-right lighting ramp of `gradient` grey levels, and Gaussian noise.
    """
    h, w = shape
    img = np.full(shape, float(background)) + gradient * np.arange(w)[None, :] / w
    sub = (np.arange(supersample) + 0.5) / supersample - 0.5
    for cx, cy in np.asarray(centres, dtype=float):
        x0, x1 = int(np.floor(cx - radius)) - 2, int(np.ceil(cx + radius)) + 3
        y0, y1 = int(np.floor(cy - radius)) - 2, int(np.ceil(cy + radius)) + 3
        xs = (np.arange(x0, x1)[:, None] + sub[None, :]).ravel()
        ys = (np.arange(y0, y1)[:, None] + sub[None, :]).ravel()
        inside = (xs[None, :] - cx) ** 2 + (ys[:, None] - cy) ** 2 <= radius ** 2
        cover = inside.reshape(y1 - y0, supersample, x1 - x0, supersample).mean(axis=(1, 3))
        img[y0:y1, x0:x1] += (level - background) * cover
    if blur_sigma:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
    img += np.random.default_rng(seed).normal(0, noise, shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def render_frames(camera: Camera, positions: np.ndarray, radius_m: float = 0.003, level: float = 235,
                  background: float = 40, noise: float = 2.0, reflections: int = 2, seed: int = 0):
    """Grey 720p-like frames of `camera` seeing markers at `positions` (F, M, 3), one at a time.

    A static blotchy background, markers as blurred discs of the sphere's apparent radius
    drawn in local patches (sub-pixel exact, supersampled), `reflections` still bright
    streaks (elongated: not markers), and fresh sensor noise per frame (a random window
    into a noise buffer). Yields (H, W) uint8.
    """
    rng = np.random.default_rng(seed)
    h, w = camera.height, camera.width
    base = cv2.resize(rng.uniform(0.6, 1.4, (9, 16)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    base = (background * base).astype(np.float32)
    streaks = [(rng.uniform([50, 50], [w - 50, h - 50]), rng.uniform(0, np.pi)) for _ in range(reflections)]
    for (cx, cy), ang in streaks:
        d = 14 * np.array([np.cos(ang), np.sin(ang)])
        cv2.line(base, (int(cx - d[0]), int(cy - d[1])), (int(cx + d[0]), int(cy + d[1])), 230.0, 2, cv2.LINE_AA)
    buffer = rng.normal(0, noise, 3 * h * w).astype(np.float32)
    px = camera.project(positions)  # (F, M, 2)
    depth = np.linalg.norm(camera.to_camera(positions), axis=-1)
    radius_px = camera.K[0, 0] * radius_m / depth
    sub = (np.arange(6) + 0.5) / 6 - 0.5
    for f in range(len(positions)):
        img = base.copy()
        for (cx, cy), r in zip(px[f], radius_px[f]):
            if not (np.isfinite(cx) and 8 < cx < w - 8 and 8 < cy < h - 8):
                continue
            x0, x1 = int(cx - r) - 3, int(cx + r) + 4
            y0, y1 = int(cy - r) - 3, int(cy + r) + 4
            xs = (np.arange(x0, x1)[:, None] + sub).ravel()
            ys = (np.arange(y0, y1)[:, None] + sub).ravel()
            inside = (xs[None, :] - cx) ** 2 + (ys[:, None] - cy) ** 2 <= r * r
            cover = inside.reshape(y1 - y0, 6, x1 - x0, 6).mean(axis=(1, 3)).astype(np.float32)
            patch = img[y0:y1, x0:x1]
            img[y0:y1, x0:x1] = cv2.GaussianBlur(patch * (1 - cover) + level * cover, (0, 0), 0.8)
        offset = int(rng.integers(0, 2 * h * w))
        img += buffer[offset:offset + h * w].reshape(h, w)
        yield np.clip(img, 0, 255).astype(np.uint8)
