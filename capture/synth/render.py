"""What real cameras record: marker frames and calibration-board frames, as grey uint8 images.

Per frame the expensive full-frame work is three OpenCV passes (shift the face layer,
add it to the room, add sensor noise with saturation); everything that moves is drawn
in a small patch: markers and reflections as anti-aliased discs and ellipses,
averaged over sub-exposure samples (motion blur), with shot noise. The board is drawn
by tracing each pixel's ray (through the lens distortion) to the board plane, only
within the board's bounding box.

Geometry is exact to the camera model in capture.camera: a marker's image is the
disc its sphere subtends (radius tan(asin(r / distance)) in normalised coordinates),
mapped into pixels through the local Jacobian of the distortion and the intrinsics;
the board's squares are box-filtered over each pixel's footprint, so corners have no
aliasing bias. Pixel convention: pixel (row i, column j) has its centre at (x, y) = (j, i).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..calibration import Board
from ..camera import Camera


@dataclass(frozen=True)
class Look:
    """How the pictures look (grey levels 0-255; the values are data/synth.toml's [render]).

    read_noise_dn: sensor noise sigma; shot_noise: signal variance per grey level (noise
    grows with brightness); vignetting: relative gain lost at the image corners;
    gradient: gain difference from the left edge to the right (uneven lighting);
    room_dn, skin_dn: background and face brightness; marker_dn: a marker's brightness at
    the working distance in the image centre; occluder_dn: a hand's, hair's or eyebrow's
    level; specular_dn, specular_mm: a glossy highlight on the forehead (peak added to the
    skin, Gaussian sigma on the face); exposure_s, blur_samples: motion blur.
    """

    read_noise_dn: float
    shot_noise: float
    vignetting: float
    gradient: float
    room_dn: float
    skin_dn: float
    marker_dn: float
    board_white_dn: float
    board_black_dn: float
    occluder_dn: float
    specular_dn: float
    specular_mm: float
    exposure_s: float
    blur_samples: int


def gain_map(width: int, height: int, vignetting: float, gradient: float) -> np.ndarray:
    """Illumination x lens gain over the image, (H, W) float32 near 1: radial fall-off and a left-right slope."""
    x = (np.arange(width, dtype=np.float32) - (width - 1) / 2) / (width / 2)
    y = (np.arange(height, dtype=np.float32) - (height - 1) / 2) / (width / 2)
    r2 = x[None, :] ** 2 + y[:, None] ** 2
    r2_corner = 1.0 + (height / width) ** 2
    return (1 - vignetting * r2 / r2_corner) * (1 + gradient * x[None, :] / 2)


class NoiseSource:
    """Gaussian sensor noise frames: random windows into one long int16 buffer.

    Drawing 0.9 M normal samples per 720p frame would cost more than the rest of the
    frame; a window at a random offset of a buffer three frames long is as random
    frame to frame (the offsets differ by arbitrary 2D shifts, far beyond any encoder's
    motion search) and costs nothing.
    """

    def __init__(self, width: int, height: int, sigma: float, rng: np.random.Generator):
        self.shape = (height, width)
        self.size = width * height
        self.buffer = np.rint(rng.standard_normal(3 * self.size, dtype=np.float32) * sigma).astype(np.int16)
        self.rng = rng

    def frame(self) -> np.ndarray:
        offset = int(self.rng.integers(0, 2 * self.size))
        return self.buffer[offset:offset + self.size].reshape(self.shape)


def room_layer(width: int, height: int, look: Look, gain: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The dim room behind the subject, with a blotchy low-frequency texture, (H, W) uint8."""
    blotches = cv2.resize(rng.uniform(0.6, 1.4, (9, 16)).astype(np.float32), (width, height),
                          interpolation=cv2.INTER_CUBIC)
    return np.clip(look.room_dn * blotches * gain, 0, 255).astype(np.uint8)


def face_layer(camera: Camera, centre_w: np.ndarray, axes_R: np.ndarray, axes: np.ndarray, look: Look,
               gain: np.ndarray, rng: np.random.Generator, rays: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """The skin of the face, an ellipsoid lit by the camera's ring light: (skin (H, W) uint8,
    0 off the face; cover (H, W) uint8, 255 where the face hides the room behind it).

    centre_w (3,) world; axes_R (3, 3) columns = the ellipsoid's axes in the world; axes (3,)
    semi-axes m; rays: `pixel_rays(camera)` if already computed. Each pixel's ray meets the
    ellipsoid; the light comes from the camera, so the skin there is skin_dn x its texture
    x the lens and lighting gain x cos(angle between its normal and the ray) (Lambert) x
    (d_near / d)^2 (inverse square, d_near the face's nearest point), as a marker's light
    falls with its distance: the skin beside a marker seen at a grazing angle is dimmer, as
    the marker seen there is.
    """
    if rays is None:
        rays = pixel_rays(camera)
    d = np.concatenate([rays, np.ones(rays.shape[:2] + (1,), np.float32)], axis=-1)   # camera frame
    d_face = d @ (camera.R @ axes_R / axes).astype(np.float32)          # ray directions, unit-sphere frame
    o = ((axes_R.T @ (camera.center - centre_w)) / axes).astype(np.float32)
    a = np.einsum("hwi,hwi->hw", d_face, d_face)
    b = d_face @ o
    disc = b * b - a * (o @ o - 1)
    hit = disc > 0
    s = np.where(hit, (-b - np.sqrt(np.maximum(disc, 0))) / a, 0)         # nearest crossing, in units of d
    unit = o + s[..., None] * d_face                                      # the hit on the unit sphere
    normal = unit @ (axes_R / axes).T.astype(np.float32)                  # world normal (unnormalised)
    ray_w = d @ camera.R.astype(np.float32)                               # world ray directions
    cos = -np.einsum("hwi,hwi->hw", normal, ray_w) / (np.linalg.norm(normal, axis=-1) * np.linalg.norm(ray_w, axis=-1))
    dist = s * np.linalg.norm(ray_w, axis=-1)
    hit &= (s > 0) & (cos > 0)
    if not hit.any():
        return np.zeros(rays.shape[:2], np.uint8), np.zeros(rays.shape[:2], np.uint8)
    light = np.where(hit, cos * (dist[hit].min() / np.where(hit, dist, 1)) ** 2, 0).astype(np.float32)
    cover = cv2.GaussianBlur(hit.astype(np.float32), (0, 0), 0.7)        # an anti-aliased outline
    texture = cv2.resize(rng.uniform(0.85, 1.15, (24, 40)).astype(np.float32), (camera.width, camera.height),
                         interpolation=cv2.INTER_CUBIC)
    skin = np.clip(look.skin_dn * light * cover * texture * gain, 0, 255).astype(np.uint8)
    return skin, np.clip(np.rint(cover * 255), 0, 255).astype(np.uint8)


def over_room(room: np.ndarray, skin: np.ndarray, cover: np.ndarray) -> np.ndarray:
    """The face in front of the room: room x (1 - cover / 255) + skin, uint8 (H, W) each, in two OpenCV passes."""
    return cv2.add(cv2.multiply(room, cv2.bitwise_not(cover), scale=1 / 255), skin)


def distortion_jacobian(camera: Camera, xn: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """d(pixel)/d(normalised coordinates), (..., 2, 2), by central differences of the camera model."""
    cols = []
    for k in range(2):
        e = np.zeros(2)
        e[k] = step
        cols.append((camera.distort_normalized(xn + e) - camera.distort_normalized(xn - e)) / (2 * step))
    D = np.stack(cols, axis=-1)
    return camera.K[:2, :2] @ D


def sphere_discs(camera: Camera, points: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Image of spheres: centres (..., 2) px, shape matrices (..., 2, 2), mean radii (...,) px.

    points (..., 3) world, radii broadcastable (...,) m. Behind the camera: NaN.
    """
    pc = camera.to_camera(points)
    dist = np.linalg.norm(pc, axis=-1)
    xn = pc[..., :2] / pc[..., 2:3]
    rho = np.tan(np.arcsin(np.clip(radii / dist, 0, 0.99)))
    J = distortion_jacobian(camera, xn)
    centre = camera.pixels_of_normalized(xn)
    radius_px = rho * np.sqrt(np.abs(np.linalg.det(J)))
    shape = np.linalg.inv(J) / rho[..., None, None]
    bad = pc[..., 2] <= 0
    centre[bad] = np.nan
    return centre, shape, radius_px


def draw_discs(frame: np.ndarray, centres: np.ndarray, shapes: np.ndarray, radii_px: np.ndarray,
               amplitudes: np.ndarray, look: Look, rng: np.random.Generator, flat: bool = False) -> None:
    """Draw K (motion-blurred) discs into the uint8 frame in place, all in one batch.

    centres (K, S, 2) px: each disc's centre at S sub-exposure samples (averaged: motion
    blur); shapes (K, 2, 2) map pixel offsets to the unit disc; radii_px (K,) mean radius
    (the edge is box-filtered over one pixel); amplitudes (K,) grey level. A disc covers
    what is behind it (alpha compositing) and adds shot noise. `flat`: uniform brightness
    (an occluder), else a retro-reflective sphere, a little brighter at its centre.
    Patches overlapping each other are composited in no particular order.
    """
    if len(centres) == 0:
        return
    centres = np.asarray(centres, np.float32)
    h, w = frame.shape
    lo = centres.min(1) - radii_px[:, None] - 2
    hi = centres.max(1) + radii_px[:, None] + 3
    P = int(np.ceil((hi - lo).max()))
    P = min(P, h, w)
    origin = np.floor((lo + hi) / 2 - P / 2).astype(np.int64)
    origin = np.clip(origin, 0, [w - P, h - P])
    grid = np.arange(P, dtype=np.float32)
    qx = (origin[:, 0, None] + grid)[:, None, None, :]        # (K, 1, 1, P)
    qy = (origin[:, 1, None] + grid)[:, None, :, None]        # (K, 1, P, 1)
    dx = qx - centres[:, :, 0, None, None]                   # (K, S, 1, P)
    dy = qy - centres[:, :, 1, None, None]                   # (K, S, P, 1)
    A = np.asarray(shapes, np.float32)[:, None, None, None]  # (K, 1, 1, 1, 2, 2)
    u = A[..., 0, 0] * dx + A[..., 0, 1] * dy
    v = A[..., 1, 0] * dx + A[..., 1, 1] * dy
    n2 = u * u + v * v
    r = np.asarray(radii_px, np.float32)[:, None, None, None]
    alpha = np.clip(r * (1 - np.sqrt(n2)) + 0.5, 0, 1)
    amp = np.asarray(amplitudes, np.float32)[:, None, None, None]
    light = alpha * amp if flat else alpha * amp * (0.8 + 0.2 * np.sqrt(np.clip(1 - n2, 0, 1)))
    alpha, light = alpha.mean(1), light.mean(1)                # (K, P, P)
    rows = (origin[:, 1, None] + np.arange(P))[:, :, None]
    cols = (origin[:, 0, None] + np.arange(P))[:, None, :]
    patch = frame[rows, cols].astype(np.float32)
    out = patch * (1 - alpha) + light
    out += rng.standard_normal(out.shape, dtype=np.float32) * np.sqrt(look.shot_noise * light)
    frame[rows, cols] = np.clip(np.rint(out), 0, 255).astype(np.uint8)


def chord_offset(fraction: np.ndarray) -> np.ndarray:
    """Distance of the chord that cuts `fraction` of a unit disc's area off, from its centre
    (a segment of half-angle t has area t - sin t cos t over pi)."""
    f = np.clip(np.asarray(fraction, dtype=float), 0.0, 1.0)
    t = np.full(f.shape, np.pi / 2)
    for _ in range(60):   # Newton on (t - sin t cos t) / pi = f; derivative 2 sin^2 t / pi
        g = (t - np.sin(t) * np.cos(t)) / np.pi - f
        t = np.clip(t - g / np.maximum(2 * np.sin(t) ** 2 / np.pi, 1e-9), 0.0, np.pi)
    return np.cos(t)


def draw_cuts(frame: np.ndarray, centres: np.ndarray, radii_px: np.ndarray, directions: np.ndarray,
              fractions: np.ndarray, levels: np.ndarray, reach: float = 3.0) -> None:
    """Hide `fractions` (K,) of each drawn marker's disc behind a straight edge (an eyebrow,
    the hair line, a glasses rim, the face's outline), in place: beyond the chord across the
    disc at centre (K, 2) px, radius (K,) px, on the side of the unit image direction
    (K, 2), the frame takes the occluder's level (K,), out to `reach` radii (the edge is
    box-filtered over one pixel)."""
    h, w = frame.shape
    for (cx, cy), r, (nx, ny), f, level in zip(centres, radii_px, directions, fractions, levels):
        if not (np.isfinite(cx) and np.isfinite(cy) and f > 0):
            continue
        half = int(np.ceil(reach * r)) + 2
        x0, x1 = max(int(cx) - half, 0), min(int(cx) + half + 1, w)
        y0, y1 = max(int(cy) - half, 0), min(int(cy) + half + 1, h)
        if x1 <= x0 or y1 <= y0:
            continue
        xs, ys = np.meshgrid(np.arange(x0, x1) - cx, np.arange(y0, y1) - cy)
        d = float(chord_offset(f)) * r
        alpha = np.clip(xs * nx + ys * ny - d + 0.5, 0, 1) * np.clip(reach * r - np.hypot(xs, ys) + 0.5, 0, 1)
        patch = frame[y0:y1, x0:x1].astype(np.float32)
        frame[y0:y1, x0:x1] = np.clip(np.rint(patch * (1 - alpha) + level * alpha), 0, 255).astype(np.uint8)


def specular_layer(camera: Camera, spot_w: np.ndarray, normal_w: np.ndarray, look: Look,
                   gain: np.ndarray) -> np.ndarray | None:
    """A glossy highlight on the skin about the world point `spot_w` (3,) (surface normal
    normal_w), as a camera with its ring light sees it: a Gaussian of sigma `specular_mm` on
    the face, peak `specular_dn` where it faces the camera, (H, W) float32; None without one."""
    if look.specular_dn <= 0:
        return None
    centre = camera.project(spot_w[None])[0]
    if not np.isfinite(centre).all():
        return None
    facing = max(float(normal_w @ (camera.center - spot_w) / np.linalg.norm(camera.center - spot_w)), 0.0)
    sigma_px = camera.K[0, 0] * look.specular_mm * 1e-3 / np.linalg.norm(camera.center - spot_w)
    x = np.arange(camera.width, dtype=np.float32) - centre[0]
    y = np.arange(camera.height, dtype=np.float32) - centre[1]
    spot = np.exp(-0.5 * (x[None] ** 2 + y[:, None] ** 2) / sigma_px ** 2)
    return (look.specular_dn * facing ** 4 * spot * gain).astype(np.float32)


def ellipse_shape(radii_px, angle_rad) -> np.ndarray:
    """(..., 2, 2) shape matrices of ellipses with semi-axes radii_px (..., 2) turned by angle_rad (...,)."""
    radii = np.asarray(radii_px, float)
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    rot = np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)
    return rot / radii[..., :, None]


def compose(base: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """base (uint8) + sensor noise (int16), saturated to uint8, in one OpenCV pass."""
    return cv2.add(base, noise, dtype=cv2.CV_8U)


def shift_layer(layer: np.ndarray, shift_px: np.ndarray) -> np.ndarray:
    """The layer moved by shift_px (2,) (x, y), bilinear, zero outside."""
    M = np.array([[1, 0, shift_px[0]], [0, 1, shift_px[1]]], np.float32)
    return cv2.warpAffine(layer, M, (layer.shape[1], layer.shape[0]), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)


# --- the calibration board -------------------------------------------------------------------


def pixel_rays(camera: Camera) -> np.ndarray:
    """Undistorted normalised coordinates of every pixel centre, (H, W, 2) float32 (computed once per camera)."""
    xs, ys = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
    px = np.stack([xs, ys], axis=-1).reshape(-1, 2)
    return camera.undistort_pixels(px).reshape(camera.height, camera.width, 2).astype(np.float32)


def _square_wave(u: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Box-filtered +-1 square wave of period 2 (unit squares), +1 on [0, 1): footprint in the same units."""
    k = np.floor(u)
    f = u - k
    d = np.minimum(f, 1 - f)
    sign = 1 - 2 * (k - 2 * np.floor(k * 0.5))
    return sign * np.minimum(1, 2 * d / footprint)


def _inside(u: np.ndarray, lo: float, hi: float, footprint: np.ndarray) -> np.ndarray:
    """Box-filtered indicator of lo <= u <= hi."""
    return np.clip(np.minimum(u - lo, hi - u) / footprint + 0.5, 0, 1)


def draw_board(frame: np.ndarray, camera: Camera, rays: np.ndarray, board: Board, R_cb: np.ndarray,
               t_cb: np.ndarray, look: Look, gain: np.ndarray) -> bool:
    """Draw the board at pose (R_cb, t_cb) (board -> camera) into the uint8 frame, before noise.

    Each pixel's undistorted ray meets the board plane at board coordinates given by the
    plane's homography; the squares are box-filtered over the pixel's footprint there
    (the homography's derivative over 1 / f, the local scale of the distortion ignored:
    a few % of the filter width, the same on both sides of an edge). Returns False when
    the board is not in front of the camera with its printed face toward it.
    """
    if R_cb[:, 2] @ t_cb <= 0 or t_cb[2] <= 0:  # seen from behind, or behind the camera
        return False
    outline = board.outline @ R_cb.T + t_cb
    if np.any(outline[:, 2] <= 0):
        return False
    pix = camera.pixels_of_normalized(outline[:, :2] / outline[:, 2:3])
    x0, y0 = np.floor(pix.min(0)).astype(int) - 3
    x1, y1 = np.ceil(pix.max(0)).astype(int) + 4
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, camera.width), min(y1, camera.height)
    if x1 <= x0 or y1 <= y0:
        return False
    # normalised image point (x, y, 1) ~ [r1 r2 t] (u s, v s, 1): board units of one square
    H = np.column_stack([R_cb[:, 0] * board.square_m, R_cb[:, 1] * board.square_m, t_cb])
    Hi = np.linalg.inv(H).astype(np.float32)
    rx, ry = rays[y0:y1, x0:x1, 0], rays[y0:y1, x0:x1, 1]
    wz = Hi[2, 0] * rx + Hi[2, 1] * ry + Hi[2, 2]
    u = (Hi[0, 0] * rx + Hi[0, 1] * ry + Hi[0, 2]) / wz
    v = (Hi[1, 0] * rx + Hi[1, 1] * ry + Hi[1, 2]) / wz
    pixel = np.float32(1 / camera.K[0, 0])
    fu = (np.abs(Hi[0, 0] - u * Hi[2, 0]) + np.abs(Hi[0, 1] - u * Hi[2, 1])) * (pixel / np.abs(wz)) + 1e-6
    fv = (np.abs(Hi[1, 0] - v * Hi[2, 0]) + np.abs(Hi[1, 1] - v * Hi[2, 1])) * (pixel / np.abs(wz)) + 1e-6
    checker = _square_wave(u, fu) * _square_wave(v, fv)
    m = board.margin_squares
    squares = _inside(u, -1, board.columns, fu) * _inside(v, -1, board.rows, fv)
    sheet = _inside(u, -1 - m, board.columns + m, fu) * _inside(v, -1 - m, board.rows + m, fv)
    black = squares * (1 + checker) * 0.5
    ink = (look.board_white_dn + (look.board_black_dn - look.board_white_dn) * black) * gain[y0:y1, x0:x1]
    patch = frame[y0:y1, x0:x1].astype(np.float32)
    frame[y0:y1, x0:x1] = np.clip(np.rint(patch + (ink - patch) * sheet), 0, 255).astype(np.uint8)
    return True
