"""The virtual camera rig: cameras on an arc around the face, looking at it.

Built in the lab frame L (the subject's anatomical axes at rest: x anterior, y left,
z up, origin at the face centre), then moved into the session's world frame, which
is the calibration board's pose in the first frame of the board footage (see
capture.calibration: that is how calibration fixes the world, so the truth and a
calibration agree without any alignment).
"""

from __future__ import annotations

import numpy as np

from ..camera import Camera, Rig


def look_at(position: np.ndarray, target: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera R (3, 3), t (3,) of a camera at `position` looking at `target`.

    OpenCV axes: z forward, x right, y down in the image; `up` points up in the image.
    """
    z = np.asarray(target, float) - np.asarray(position, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ np.asarray(position, float)


def arc_positions(distance_m: float, azimuth_deg, elevation_deg, target: np.ndarray) -> np.ndarray:
    """Camera centres (C, 3) at `distance_m` from `target`; azimuth from anterior (x) toward left (y)."""
    az, el = np.radians(np.asarray(azimuth_deg, float)), np.radians(np.asarray(elevation_deg, float))
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)
    return np.asarray(target, float) + distance_m * d


def build_rig(names, width: int, height: int, focal_px, principal_offset_px, distortion,
              distance_m: float, azimuth_deg, elevation_deg, target=np.zeros(3)) -> Rig:
    """Cameras in the lab frame. focal_px (C,), principal_offset_px (C, 2) from the image
    centre, distortion (C, 5) k1 k2 p1 p2 k3; the image centre of pixel coordinates is
    ((width - 1) / 2, (height - 1) / 2) (OpenCV: pixel (0, 0)'s centre is at (0, 0))."""
    cams = []
    positions = arc_positions(distance_m, azimuth_deg, elevation_deg, target)
    for i, name in enumerate(names):
        R, t = look_at(positions[i], target, np.array([0.0, 0.0, 1.0]))
        f = float(focal_px[i])
        cx = (width - 1) / 2 + principal_offset_px[i][0]
        cy = (height - 1) / 2 + principal_offset_px[i][1]
        K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])
        cams.append(Camera(name, width, height, K, np.asarray(distortion[i], float), R, t))
    return Rig(cams)


def move_rig(rig: Rig, R_wl: np.ndarray, t_wl: np.ndarray) -> Rig:
    """The same cameras with world coordinates changed by p_w = R_wl p_l + t_wl."""
    out = []
    for c in rig:
        R = c.R @ R_wl.T
        out.append(Camera(c.name, c.width, c.height, c.K.copy(), c.dist.copy(), R, c.t - R @ t_wl, c.rms_px))
    return Rig(out)
