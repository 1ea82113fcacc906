"""3D marker trajectories: what capture produces (from videos or a C3D file)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from jawcore.errors import InputError

# A stated rate this far (relative) from the time column's is a contradiction, not rounding.
RATE_TOLERANCE = 0.01

@dataclass
class MarkerTrajectories:
    """Labelled 3D markers over time.

    names: (M,) marker names; time_s: (F,) seconds; positions: (F, M, 3) metres in the
    capture's world frame, NaN where not seen; reproj_px: (F, M) RMS reprojection error
    in pixels (NaN where unknown, e.g. from C3D); n_views: (F, M) number of camera views
    used (0 where not reconstructed, -1 where unknown). `rate_hz` is the frame rate.
    confidence: (F, M) in [0, 1], how far each point can be trusted (capture.reconstruct:
    the weight of the views it came from); where not given, 1 where seen and 0 where not.
    """

    names: tuple[str, ...]
    time_s: np.ndarray
    positions: np.ndarray
    reproj_px: np.ndarray = field(default=None)  # type: ignore[assignment]
    n_views: np.ndarray = field(default=None)  # type: ignore[assignment]
    rate_hz: float = float("nan")
    confidence: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        self.names = tuple(self.names)
        self.time_s = np.asarray(self.time_s, dtype=float)
        self.positions = np.asarray(self.positions, dtype=float)
        n_frames, n_markers = self.positions.shape[:2]
        if self.positions.shape != (n_frames, len(self.names), 3) or self.time_s.shape != (n_frames,):
            raise ValueError(
                f"inconsistent shapes: names {len(self.names)}, time {self.time_s.shape}, "
                f"positions {self.positions.shape}"
            )
        if self.reproj_px is None:
            self.reproj_px = np.full((n_frames, n_markers), np.nan)
        if self.n_views is None:
            self.n_views = np.full((n_frames, n_markers), -1, dtype=int)
        if self.confidence is None:
            self.confidence = np.isfinite(self.positions).all(axis=-1).astype(float)
        if np.isnan(self.rate_hz) and n_frames > 1:
            self.rate_hz = float((n_frames - 1) / (self.time_s[-1] - self.time_s[0]))

    @property
    def n_frames(self) -> int:
        return self.positions.shape[0]

    def select(self, names: list[str] | tuple[str, ...]) -> "MarkerTrajectories":
        """The same trajectories restricted to (and ordered as) `names`."""
        idx = [self.names.index(n) for n in names]
        return MarkerTrajectories(
            tuple(names), self.time_s, self.positions[:, idx], self.reproj_px[:, idx],
            self.n_views[:, idx], self.rate_hz, self.confidence[:, idx],
        )


def check_rate(rate_hz: float, time_s: np.ndarray, source: str) -> float:
    """The frame rate (Hz) a record states, refused (InputError naming `source`) when it is not a
    positive number or contradicts the record's time column (F,) s: every window and cutoff in
    samples would silently mean another duration. The median step allows dropped frames."""
    rate = float(rate_hz)
    if not np.isfinite(rate) or rate <= 0:
        raise InputError(f"{source}: no valid frame rate ({rate_hz!r})")
    steps = np.diff(np.asarray(time_s, dtype=float))
    steps = steps[np.isfinite(steps) & (steps > 0)]
    if steps.size:
        from_time = 1.0 / float(np.median(steps))
        if abs(from_time - rate) > RATE_TOLERANCE * rate:
            raise InputError(f"{source}: the frame rate it states, {rate:g} Hz, contradicts its time column "
                             f"(a frame every {1e3 / from_time:.4g} ms: {from_time:.6g} Hz)")
    return rate


@dataclass(frozen=True)
class Event:
    """A labelled instant of a recording (a C3D event, a QTM event): label, time in seconds on
    the file's clock (the first frame is at its first frame number / rate), context ("Left",
    "General", ...; "" where the file gives none)."""

    label: str
    time_s: float
    context: str = ""
