"""The environment (paper eq. 9): a flat surface normal to z with a linear spring.

The surface sits at z = z_e (the allowable workspace limit in z) and bounds the motion
from above (side = +1: contact when the contact point rises past z_e) or from below
(side = -1). In contact the environment pushes back along the normal with
F_ez = k_ez * penetration (eq. 9), and nothing out of contact.

The force is computed from the *actual* pose of the platform, at a contact point fixed in
the platform frame: that is what a force sensor carrying the contact point reads (the
reference pose, where the robot was told to be, does not enter). `sensor_wrench` gives
the reading in the sensor's (platform) axes; the controller rotates it back with the
platform's orientation, which returns the normal force F.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Surface:
    """z: z_e in the base frame, m; side: +1 surface above, -1 below; stiffness: k_ez, N/m;
    point: (3,) contact point in the platform frame {T}, m."""

    z: float
    side: int
    stiffness: float
    point: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        if self.side not in (1, -1):
            raise ValueError(f"surface side must be +1 (above) or -1 (below), got {self.side}")
        if not self.stiffness > 0:
            raise ValueError(f"surface stiffness must be positive, got {self.stiffness}")


def penetration(surface: Surface, z: np.ndarray) -> np.ndarray:
    """Signed depth (m) of contact-point heights z past the surface; > 0 in contact.

    `surface` may also hold (N,) arrays of side, z and stiffness (one surface per run, with
    z (N,)): the closed loop's runs each have their own (replay.simulate)."""
    return surface.side * (np.asarray(z, dtype=float) - surface.z)


def contact_force(surface: Surface, z: np.ndarray) -> np.ndarray:
    """Normal contact force (N, >= 0) at contact-point heights z (m): eq. 9, zero out of contact."""
    return surface.stiffness * np.maximum(penetration(surface, z), 0.0)


def contact_offset(surface: Surface, R: np.ndarray) -> np.ndarray:
    """(N, 3) the contact point's offset from the platform origin, base frame, for R (N, 3, 3);
    surface.point is (3,) or one per run (N, 3)."""
    R = np.reshape(R, (-1, 3, 3))
    return np.einsum("nij,nj->ni", R, np.broadcast_to(surface.point, (len(R), 3)))


def contact_wrench(surface: Surface, p: np.ndarray, R: np.ndarray,
                   offset: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Normal force (N,) N and the wrench (N, 6) [force, moment about the platform origin] the
    surface applies ON the platform, base frame, for poses p (N, 3), R (N, 3, 3); `offset`:
    contact_offset(surface, R) if the caller has it."""
    if offset is None:
        offset = contact_offset(surface, R)
    z = np.reshape(p, (-1, 3))[:, 2] + offset[:, 2]
    F = contact_force(surface, z)
    fz = -surface.side * F  # pushes the platform back out of the surface
    # [0, 0, fz] and offset x [0, 0, fz]
    zero = np.zeros_like(F)
    return F, np.stack([zero, zero, fz, offset[:, 1] * fz, -offset[:, 0] * fz, zero], axis=1)


def sensor_wrench(R: np.ndarray, wrench: np.ndarray) -> np.ndarray:
    """(N, 6) what a 6-axis sensor at the platform origin reads: the contact wrench (N, 6,
    base frame) in platform axes."""
    R = np.reshape(R, (-1, 3, 3))
    w = np.reshape(wrench, (-1, 6))
    Rt = np.transpose(R, (0, 2, 1))
    return np.hstack([np.einsum("nij,nj->ni", Rt, w[:, :3]), np.einsum("nij,nj->ni", Rt, w[:, 3:])])


def normal_force(surface: Surface, R: np.ndarray, reading: np.ndarray) -> np.ndarray:
    """(N,) normal contact force (N) from a sensor reading (N, 6, platform axes): rotated back
    to the base frame and projected on the surface normal, pointing out of the surface."""
    R = np.reshape(R, (-1, 3, 3))
    f = np.einsum("nij,nj->ni", R, np.reshape(reading, (-1, 6))[:, :3])
    return -surface.side * f[:, 2]
