"""Test trajectories for the robot: a chewing-like motion of the platform with all six DOF moving.

Each DOF is a constant plus sine terms, so positions, velocities and accelerations are exact.
"""

from __future__ import annotations

import numpy as np

from replay.kinematics import pose_rates_to_twist, pose_to_matrix
from replay.robot import Robot

CHEW_HZ = 1.5
# (dof, amplitude, harmonic, phase): x, y, z in m; rx, ry, rz in rad. Stays inside
# Table III about home: x -21..4 mm, y -8..8, z -30..2, rx +-1 deg, ry -14..3, rz +-0.5.
OFFSET = np.array([-0.0085, 0.0, -0.014, 0.0, np.radians(-5.5), 0.0])
TERMS = [
    (0, 0.010, 1, -0.5), (0, 0.002, 2, 0.0),
    (1, 0.006, 1, 0.8), (1, 0.0015, 3, 0.2),
    (2, 0.012, 1, 1.5708), (2, 0.002, 2, 2.0),
    (3, np.radians(0.8), 1, 1.1),
    (4, np.radians(7.5), 1, 0.2), (4, np.radians(0.8), 2, 1.0),
    (5, np.radians(0.4), 2, 0.0),
]


def chewing(robot: Robot, t: np.ndarray, hz: float = CHEW_HZ):
    """Pose (N, 6), p (N, 3), R (N, 3, 3), twist (N, 6), twist_dot (N, 6) at times t (N,) s."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    x = np.tile(OFFSET + np.r_[robot.home_position, 0, 0, 0], (t.size, 1))
    xd = np.zeros_like(x)
    xdd = np.zeros_like(x)
    for dof, amp, harmonic, phase in TERMS:
        w = 2 * np.pi * hz * harmonic
        x[:, dof] += amp * np.sin(w * t + phase)
        xd[:, dof] += amp * w * np.cos(w * t + phase)
        xdd[:, dof] -= amp * w**2 * np.sin(w * t + phase)
    p, R = pose_to_matrix(x)
    twist, twist_dot = pose_rates_to_twist(x, xd, xdd)
    return x, p, R, twist, twist_dot
