"""Rest that is really rest: check the rest segment, or find the stillest one.

At rest the mouth is closed, so the markers of skull and mandible together move as one rigid
body (the head may move): over the rest frames they fit one rigid shape (their mean shape,
jawcore.rigid.mean_shape) to the marker noise, a few hundredths of a millimetre. With chewing
inside, the mandible's markers leave that shape by millimetres. `rest_fit` measures it per
frame; `check_rest` refuses a segment in which more than a few frames leave the shape by more
than the limit ([rest] max_rms_mm), naming where; `stillest_window` finds the window of a
given length in which the distances between skull and mandible markers vary least (cumulative
sums: the whole record in one pass), for `--rest auto`.

Shapes: F frames, M markers, positions (F, M, 3) m, NaN where not seen.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from jawcore import rigid
from jawcore.errors import InputError
from jawcore.runs import runs

#: Frames of a rest segment that may leave the rigid shape (a stray sample, a mislabelled
#: blob) before the segment counts as moving: this fraction, and at least two.
STRAY_FRACTION = 0.05


@dataclass(frozen=True, kw_only=True)
class RestFit:
    """How rigid the markers are over a segment: rms_m (K,) per-frame RMS residual (m) of all
    markers against their mean shape (NaN where too few are seen), over the K frames of the
    segment; worst_m its largest; moving (K,) frames above the limit."""

    rms_m: np.ndarray
    worst_m: float
    moving: np.ndarray


def rest_fit(positions: np.ndarray, rest: np.ndarray, limit_m: float, source: str = "the record") -> RestFit:
    """The markers (all bodies together) over the frames `rest` (F,) against one rigid shape."""
    x = np.asarray(positions, dtype=float)[np.asarray(rest, dtype=bool)]
    try:
        shape = rigid.mean_shape(x)
    except ValueError:
        raise InputError(f"{source}: the rest segment does not show every marker with enough others") from None
    R, t = rigid.kabsch(shape, x)
    rms = rigid.rms_residual(shape, x, R, t)
    worst = float(np.nanmax(rms)) if np.isfinite(rms).any() else float("nan")
    return RestFit(rms_m=rms, worst_m=worst, moving=np.nan_to_num(rms, nan=0.0) > limit_m)


def moving_frames_allowed(n_frames: int) -> int:
    return max(2, int(STRAY_FRACTION * n_frames))


def not_seen_at_rest(positions: np.ndarray, rest: np.ndarray, names: Sequence[str]) -> list[str]:
    """The names (of `names`, the M markers') of the markers (F, M, 3) never seen in the frames `rest` (F,)."""
    seen = (~np.isnan(np.asarray(positions, dtype=float)[np.asarray(rest, dtype=bool)]).any(axis=-1)).any(axis=0)
    return [n for n, s in zip(names, seen) if not s]


def check_rest(positions: np.ndarray, time_s: np.ndarray, rest: np.ndarray, limit_m: float, source: str,
               origin: str, names: Sequence[str]) -> RestFit:
    """`rest_fit`, refused with InputError when a marker (of `names`, the M markers' names) is never
    seen inside the segment, or when the jaw moved inside it (more than `moving_frames_allowed`
    frames above `limit_m`), naming the markers or the times."""
    never = not_seen_at_rest(positions, rest, names)
    if never:
        t = np.asarray(time_s)[np.asarray(rest, dtype=bool)] - float(np.asarray(time_s)[0])
        raise InputError(f"{source}: marker{'s' if len(never) > 1 else ''} {', '.join(never)} not seen in the rest "
                         f"segment {t[0]:.2f}-{t[-1]:.2f} s (from {origin}): no rest shape to measure from")
    fit = rest_fit(positions, rest, limit_m, source)
    if fit.moving.sum() > moving_frames_allowed(len(fit.moving)):
        t = np.asarray(time_s)[np.asarray(rest, dtype=bool)] - float(np.asarray(time_s)[0])
        spans = [(t[a], t[b - 1]) for a, b in runs(fit.moving)]
        where = ", ".join(f"{a:.2f}-{b:.2f} s" for a, b in spans[:3]) + (" ..." if len(spans) > 3 else "")
        raise InputError(
            f"{source}: the rest segment {t[0]:.2f}-{t[-1]:.2f} s (from {origin}) is not at rest: the jaw moved at "
            f"{where} (skull and mandible markers leave one rigid shape by up to {fit.worst_m * 1e3:.2f} mm RMS, "
            f"limit rest.max_rms_mm = {limit_m * 1e3:g}); give --rest START,DURATION of a still stretch, or "
            f"--rest auto to find one")
    return fit


def _window_sums(values: np.ndarray, valid: np.ndarray, width: int) -> tuple[np.ndarray, ...]:
    """Sums over every window of `width` frames of values, values^2 and the count of valid ones:
    (F - width + 1, P) each."""
    v = np.where(valid, values, 0.0)
    def windowed(a):
        c = np.concatenate([np.zeros((1,) + a.shape[1:]), np.cumsum(a, axis=0)])
        return c[width:] - c[:-width]
    return windowed(v), windowed(v * v), windowed(valid.astype(float))


def stillest_window(positions: np.ndarray, skull: np.ndarray, mandible: np.ndarray,
                    width: int) -> tuple[int, float]:
    """First frame of the `width`-frame window in which the skull-to-mandible marker distances
    vary least (their mean standard deviation, m), and that spread. Windows where a distance is
    seen in fewer than half the frames are not candidates. Raises InputError when none is."""
    x = np.asarray(positions, dtype=float)
    n = x.shape[0]
    if width > n:
        raise InputError(f"the record has {n} frames, fewer than the rest segment's {width}")
    d = np.linalg.norm(x[:, skull][:, :, None] - x[:, mandible][:, None, :], axis=-1).reshape(n, -1)
    valid = np.isfinite(d)
    s, s2, count = _window_sums(d, valid, width)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s / count
        sd = np.sqrt(np.maximum(s2 / count - mean ** 2, 0.0))
    sd[count < 0.5 * width] = np.nan
    score = sd.mean(axis=1)  # NaN where any distance is not a candidate
    if not np.isfinite(score).any():
        raise InputError("no window of the rest segment's length shows every skull and mandible marker")
    best = int(np.nanargmin(score))
    return best, float(score[best])
