"""Limits of the legs: actuator stroke and the angles of the base U-joints and platform S-joints.

`check_limits` looks at a whole pose trajectory and says whether and where it leaves
them; `require_within_limits` turns the first violations into one clear InputError.
Joint angles are cone angles between the leg and the joint's neutral axis (the leg
direction at home), measured in the base frame for U-joints and in the platform frame
for S-joints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jawcore.errors import InputError

from .kinematics import inverse_kinematics
from .robot import Robot

LIMITS = ("stroke_min", "stroke_max", "base_joint", "platform_joint")


def check_finite_poses(p: np.ndarray, R: np.ndarray, source: str = "pose") -> None:
    """Raise InputError naming the samples whose position or rotation has NaN or inf."""
    p = np.reshape(p, (-1, 3))
    R = np.reshape(R, (-1, 3, 3))
    bad = np.flatnonzero(~(np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(R), axis=(1, 2))))
    if bad.size:
        shown = ", ".join(str(i) for i in bad[:5]) + (", ..." if bad.size > 5 else "")
        raise InputError(f"{source}: {bad.size} of {len(p)} poses contain NaN or inf (samples {shown})")


def joint_angles(robot: Robot, p: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 6) base U-joint and (N, 6) platform S-joint cone angles, rad."""
    _, u = inverse_kinematics(robot, p, R)
    return joint_angles_of_legs(robot, R, u)


def joint_angles_of_legs(robot: Robot, R: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """joint_angles from the unit leg vectors u (N, 6, 3) of inverse kinematics."""
    cos_base = np.einsum("nki,ki->nk", u, robot.base_neutral_axes)
    u_platform = np.einsum("nji,nkj->nki", np.reshape(R, (-1, 3, 3)), u)  # R^T u: leg in {T}
    cos_platform = np.einsum("nki,ki->nk", u_platform, robot.platform_neutral_axes)
    return np.arccos(np.clip(cos_base, -1.0, 1.0)), np.arccos(np.clip(cos_platform, -1.0, 1.0))


@dataclass(frozen=True)
class Violation:
    """One sample's leg beyond one limit: `value` and `bound` in m (stroke) or rad (joints);
    `excess` > 0 is how far beyond."""

    sample: int
    leg: int  # 0-based
    limit: str  # one of LIMITS
    value: float
    bound: float
    excess: float

    def describe(self) -> str:
        unit, scale = ("mm", 1e3) if self.limit.startswith("stroke") else ("deg", np.degrees(1.0))
        what = {"stroke_min": "length below the stroke minimum", "stroke_max": "length above the stroke maximum",
                "base_joint": "base U-joint angle beyond its limit",
                "platform_joint": "platform S-joint angle beyond its limit"}[self.limit]
        return (f"sample {self.sample} leg {self.leg + 1}: {what} by {self.excess * scale:.3g} {unit} "
                f"({self.value * scale:.4g} vs {self.bound * scale:.4g} {unit})")


@dataclass(frozen=True)
class LimitCheck:
    """The limits over a trajectory of N poses.

    lengths (N, 6) m, base_angles, platform_angles (N, 6) rad; margins (N, 6, 4): distance
    to each limit of LIMITS (m for strokes, rad for joints), negative where violated.
    """

    lengths: np.ndarray
    base_angles: np.ndarray
    platform_angles: np.ndarray
    margins: np.ndarray

    @property
    def ok(self) -> bool:
        return bool(np.all(self.margins >= 0))

    @property
    def outside(self) -> np.ndarray:
        """(N,) True where a sample leaves any limit."""
        return np.any(self.margins < 0, axis=(1, 2))

    def violations(self, max_count: int | None = None) -> list[Violation]:
        """The violations in sample order (sample, leg, limit), at most max_count."""
        idx = np.argwhere(self.margins < 0)
        if max_count is not None:
            idx = idx[:max_count]
        values = {0: self.lengths, 1: self.lengths, 2: self.base_angles, 3: self.platform_angles}
        out = []
        for s, leg, lim in idx:
            value = float(values[lim][s, leg])
            excess = float(-self.margins[s, leg, lim])
            bound = value + excess if lim == 0 else value - excess
            out.append(Violation(int(s), int(leg), LIMITS[lim], value, bound, excess))
        return out

    def worst_margin(self, limit: str) -> float:
        """Smallest margin (m or rad) to `limit` over all samples and legs."""
        return float(self.margins[..., LIMITS.index(limit)].min())

    def summary(self) -> str:
        if self.ok:
            return f"all {len(self.lengths)} poses within the limits"
        bad = self.violations()
        first = "; ".join(v.describe() for v in bad[:3])
        return (f"{int(self.outside.sum())} of {len(self.lengths)} poses leave the limits "
                f"({len(bad)} violations): {first}" + ("; ..." if len(bad) > 3 else ""))


def check_limits(robot: Robot, p: np.ndarray, R: np.ndarray, source: str = "pose") -> LimitCheck:
    """Stroke and joint-angle margins of every leg over N poses p (N, 3), R (N, 3, 3).

    Raises InputError (naming `source` and the samples) if a pose has NaN or inf.
    """
    check_finite_poses(p, R, source)
    lengths, u = inverse_kinematics(robot, p, R)
    base, platform = joint_angles_of_legs(robot, R, u)
    margins = np.stack([lengths - robot.stroke_min, robot.stroke_max - lengths,
                        robot.base_joint_max_angle - base, robot.platform_joint_max_angle - platform], axis=-1)
    return LimitCheck(lengths=lengths, base_angles=base, platform_angles=platform, margins=margins)


def require_within_limits(robot: Robot, p: np.ndarray, R: np.ndarray, source: str = "pose") -> LimitCheck:
    """`check_limits`, raising InputError (one line naming `source` and the first violations)
    if any pose is out of reach of the legs."""
    check = check_limits(robot, p, R, source)
    if not check.ok:
        raise InputError(f"{source}: out of reach of robot '{robot.name}': {check.summary()}")
    return check


def require_leg_speeds(robot: Robot, p: np.ndarray, R: np.ndarray, twist: np.ndarray, source: str = "pose") -> None:
    """Raise InputError (naming `source` and the first sample) if the motion (poses p (N, 3), R
    (N, 3, 3), twists (N, 6)) needs a leg faster than the robot's leg.max_speed_m_s."""
    from .kinematics import leg_rates

    rates = np.abs(leg_rates(robot, p, R, twist))
    bad = np.flatnonzero(rates.max(axis=1) > robot.leg_max_speed)
    if bad.size:
        s = int(bad[0])
        leg = int(np.argmax(rates[s]))
        raise InputError(f"{source}: too fast for robot '{robot.name}': sample {s} needs leg {leg + 1} at "
                         f"{rates[s, leg] * 1e3:.0f} mm/s, beyond its {robot.leg_max_speed * 1e3:g} mm/s "
                         f"({bad.size} of {len(rates)} samples)")
