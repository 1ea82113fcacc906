"""The fuzzy block (paper Sec. III.C, Table II, Fig. 7): Mamdani, max-min, 2 inputs, 1 output, centroid.

Membership functions: each variable's universe is split by a triangular partition.
Term k peaks at `peaks[k]` and falls to 0 at its neighbours' peaks; the first and last
terms are shoulders (1 at the universe edge). Inputs beyond the universe are clipped to
its edge, so the shoulders saturate.

Inference: AND = min, implication = min (clip), aggregation = max, defuzzification =
centroid of the aggregated output set *as scikit-fuzzy computes it*: sampled on a
discrete output universe of `resolution` points, plus, for every output term, the points
where its membership equals its activation level, and linearly interpolated between
those samples. That differs from the continuous centroid by O(h^2) (the points where two
clipped neighbouring terms cross are not sampled), so the resolution is configuration
and our result equals scikit-fuzzy's ControlSystem to rounding (tests/replay/test_fuzzy.py).

Evaluation never walks the universe. Between two neighbouring peaks (a "zone") only two
terms are non-zero and the aggregated set is piecewise linear with breakpoints at the
zone ends, the two activation-level points (sampled) and the crossing of the two terms;
the sampled-and-interpolated set differs from the exact one only on the grid cell that
holds that crossing. So each zone integrates in closed form over at most six points (a
zone where only one term is active is a clipped triangle whose kink is a sampled level
point, so its area and moment are those of the exact set, written out directly):
`evaluate` does it in plain Python floats (one sample per control step), `evaluate_batch`
in numpy over N samples.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FuzzyVariable:
    """One variable on a normalised universe [peaks[0], peaks[-1]].

    peaks: (T,) increasing peaks of the T triangular terms (normalised units);
    resolution: points of the discretised universe (np.linspace over it); every peak must
    lie on that grid, so the sampled triangles are exact. scale: physical units per
    normalised unit (how the controller maps its signal into the universe); its meaning
    is documented where the variable is configured (data/control.toml).
    """

    name: str
    peaks: tuple[float, ...]
    resolution: int
    scale: float

    @property
    def universe(self) -> np.ndarray:
        """(resolution,) the discretised universe (what scikit-fuzzy samples)."""
        return np.linspace(self.peaks[0], self.peaks[-1], self.resolution)


@dataclass(frozen=True)
class FuzzySystem:
    """A two-input, one-output Mamdani system.

    terms: (T,) term names shared by the three variables (nl ... pl);
    rules: (T, T) tuple of output-term indices, rules[i][j] for error term i and rate term j
    (paper Table II: rows force error, columns rate of force).
    """

    terms: tuple[str, ...]
    error: FuzzyVariable
    rate: FuzzyVariable
    gain: FuzzyVariable
    rules: tuple[tuple[int, ...], ...]

    def __post_init__(self) -> None:
        # Plain-Python copies for the scalar path (attribute lookups on tuples/lists are its cost).
        object.__setattr__(self, "_scalar", (tuple(self.error.peaks), tuple(self.rate.peaks), tuple(self.gain.peaks),
                                             self.rules, self.gain.universe.tolist(), len(self.terms)))
        object.__setattr__(self, "_np", _NumpyTables.build(self))


def check_variable(var: FuzzyVariable, n_terms: int) -> str | None:
    """Why `var` cannot be used (a one-line problem), or None if it is fine."""
    peaks = np.asarray(var.peaks, dtype=float)
    if peaks.shape != (n_terms,):
        return f"needs {n_terms} peaks (one per term), got {peaks.size}"
    if not np.all(np.isfinite(peaks)) or np.any(np.diff(peaks) <= 0):
        return "peaks must be finite and strictly increasing"
    if not (isinstance(var.resolution, int) and var.resolution >= 3):
        return f"resolution must be an integer >= 3, got {var.resolution!r}"
    steps = (peaks - peaks[0]) / (peaks[-1] - peaks[0]) * (var.resolution - 1)
    off = np.abs(steps - np.round(steps))
    if np.any(off > 1e-6):
        k = int(np.argmax(off))
        return (f"peak {peaks[k]:g} is not on the {var.resolution}-point universe grid "
                f"(choose resolution - 1 divisible by the peak spacing)")
    if not (math.isfinite(var.scale) and var.scale > 0):
        return f"scale must be a finite positive number, got {var.scale!r}"
    return None


def snap_to_grid(var: FuzzyVariable) -> FuzzyVariable:
    """`var` with its peaks replaced by the universe's grid values they lie on (check_variable
    first). np.linspace's points can sit an ulp off a configured peak such as -1/3, which
    leaves a sampled triangle ~1e-16 instead of 0 at its foot: a spurious activation that
    scikit-fuzzy would then sample inside a grid cell. On the grid the triangles are exact."""
    peaks = np.asarray(var.peaks, dtype=float)
    steps = np.round((peaks - peaks[0]) / (peaks[-1] - peaks[0]) * (var.resolution - 1)).astype(int)
    return FuzzyVariable(var.name, tuple(var.universe[steps].tolist()), var.resolution, var.scale)


# --- one sample at a time (the control loop's path) --------------------------------------------

def _fuzzify(peaks: tuple[float, ...], x: float) -> tuple[int, float, float]:
    """Zone j and the memberships of terms j and j+1 of the (clipped) input x."""
    lo, hi = peaks[0], peaks[-1]
    if x <= lo:
        return 0, 1.0, 0.0
    if x >= hi:
        return len(peaks) - 2, 0.0, 1.0
    j = bisect.bisect_right(peaks, x) - 1
    a, b = peaks[j], peaks[j + 1]
    t = (x - a) / (b - a)
    return j, 1.0 - t, t


def _zone_moments(grid: list[float], xa: float, xb: float, ca: float, cb: float) -> tuple[float, float]:
    """Area and first moment of the sampled aggregated set on the zone [xa, xb].

    ca, cb: activation levels of the terms peaking at xa and xb. The set is
    max(min(ca, (xb - x)/w), min(cb, (x - xa)/w)), sampled at the grid, at xb - ca w and
    xa + cb w (the levels' points), and linearly interpolated.
    """
    w = xb - xa
    x_ca = xb - ca * w
    x_cb = xa + cb * w
    # Crossing of the two clipped terms, where the set has its one unsampled kink.
    if ca <= cb and ca <= 0.5:
        xs = xa + ca * w
    elif cb < ca and cb <= 0.5:
        xs = xb - cb * w
    else:
        xs = xa + 0.5 * w
    # The sample points on either side of the crossing: grid cell, narrowed by the level points.
    n = len(grid)
    i = int((xs - grid[0]) / (grid[-1] - grid[0]) * (n - 1))
    i = min(max(i, 0), n - 2)
    while i > 0 and grid[i] > xs:
        i -= 1
    while i < n - 2 and grid[i + 1] <= xs:
        i += 1
    sl, sr = grid[i], grid[i + 1]
    if sl == xs:
        sr = xs
    if sl < x_ca <= xs:
        sl = x_ca
    if sl < x_cb <= xs:
        sl = x_cb
    if xs <= x_ca < sr:
        sr = x_ca
    if xs <= x_cb < sr:
        sr = x_cb
    if sl < xa:
        sl = xa
    if sr > xb:
        sr = xb
    pts = sorted((xa, x_ca, x_cb, sl, sr, xb))
    area = moment = 0.0
    x1 = pts[0]
    y1 = ca  # at xa: term a is at its peak (level ca), term b is 0
    for x2 in pts[1:]:
        if x2 > x1:
            fa = (xb - x2) / w
            fb = (x2 - xa) / w
            y2 = max(ca if ca < fa else fa, cb if cb < fb else fb)
            h = x2 - x1
            area += h * (y1 + y2) * 0.5
            moment += h * (x1 * (2.0 * y1 + y2) + x2 * (y1 + 2.0 * y2)) / 6.0
            x1, y1 = x2, y2
    return area, moment


def evaluate(system: FuzzySystem, error: float, rate: float) -> float:
    """The crisp output (normalised gain universe) for one normalised (error, rate) pair.

    Inputs beyond their universes saturate. Raises ValueError on NaN.
    """
    if error != error or rate != rate:
        raise ValueError("fuzzy block input is NaN")
    epeaks, rpeaks, gpeaks, rules, grid, T = system._scalar
    i, ei0, ei1 = _fuzzify(epeaks, error)
    j, rj0, rj1 = _fuzzify(rpeaks, rate)
    cuts = [0.0] * T
    for ii, mi in ((i, ei0), (i + 1, ei1)):
        if mi > 0.0:
            row = rules[ii]
            for jj, mj in ((j, rj0), (j + 1, rj1)):
                s = mi if mi < mj else mj
                k = row[jj]
                if s > cuts[k]:
                    cuts[k] = s
    area = moment = 0.0
    for k in range(T - 1):
        ca, cb = cuts[k], cuts[k + 1]
        if ca > 0.0:
            xa, xb = gpeaks[k], gpeaks[k + 1]
            if cb > 0.0:
                a, m = _zone_moments(grid, xa, xb, ca, cb)
                area += a
                moment += m
            else:  # only the left term: a clipped triangle, its kink at a sampled level point
                x = xb - ca * (xb - xa)
                area += ca * (x - xa) + 0.5 * ca * (xb - x)
                moment += 0.5 * ca * (x * x - xa * xa) + ca * (xb - x) * (xb + 2.0 * x) / 6.0
        elif cb > 0.0:  # only the right term
            xa, xb = gpeaks[k], gpeaks[k + 1]
            x = xa + cb * (xb - xa)
            area += 0.5 * cb * (x - xa) + cb * (xb - x)
            moment += cb * (x - xa) * (2.0 * x + xa) / 6.0 + 0.5 * cb * (xb * xb - x * x)
    return moment / area


# --- many samples at once -----------------------------------------------------------------------

@dataclass(frozen=True)
class _NumpyTables:
    """Arrays for the batched path: rule masks and the output zones."""

    rule_masks: np.ndarray  # (T, T, T) bool: rule (i, j) gives output term k
    xa: np.ndarray  # (T-1,) zone starts
    xb: np.ndarray  # (T-1,) zone ends
    grid: np.ndarray  # (G,) output universe

    @staticmethod
    def build(system: FuzzySystem) -> _NumpyTables:
        T = len(system.terms)
        masks = np.zeros((T, T, T), dtype=bool)
        for i in range(T):
            for j in range(T):
                masks[system.rules[i][j], i, j] = True
        peaks = np.asarray(system.gain.peaks, dtype=float)
        return _NumpyTables(masks, peaks[:-1], peaks[1:], system.gain.universe)


def memberships(var: FuzzyVariable, x: np.ndarray) -> np.ndarray:
    """(N, T) memberships of the (clipped) inputs x (N,) in the T terms of `var`."""
    peaks = np.asarray(var.peaks, dtype=float)
    x = np.clip(np.asarray(x, dtype=float), peaks[0], peaks[-1])
    T = peaks.size
    mu = np.empty((x.size, T))
    for k in range(T):
        left = peaks[k - 1] if k > 0 else peaks[0] - 1.0
        right = peaks[k + 1] if k < T - 1 else peaks[-1] + 1.0
        mu[:, k] = np.interp(x, [left, peaks[k], right], [0.0 if k > 0 else 1.0, 1.0, 0.0 if k < T - 1 else 1.0])
    return mu


def activations(system: FuzzySystem, error: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """(N, T) activation level of each output term: max over its rules of min(mu_error, mu_rate)."""
    me = memberships(system.error, error)
    mr = memberships(system.rate, rate)
    strength = np.minimum(me[:, :, None], mr[:, None, :])  # (N, T, T)
    masks = system._np.rule_masks
    return np.stack([np.max(np.where(masks[k], strength, 0.0), axis=(1, 2)) for k in range(masks.shape[0])], axis=1)


def evaluate_batch(system: FuzzySystem, error: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """(N,) crisp outputs (normalised) for N normalised (error, rate) pairs; same result as `evaluate`."""
    error = np.ravel(np.asarray(error, dtype=float))
    rate = np.ravel(np.asarray(rate, dtype=float))
    if error.shape != rate.shape:
        raise ValueError(f"error and rate must have the same length, got {error.size} and {rate.size}")
    if np.isnan(error).any() or np.isnan(rate).any():
        raise ValueError("fuzzy block input is NaN")
    tab = system._np
    cuts = activations(system, error, rate)
    ca, cb = cuts[:, :-1], cuts[:, 1:]  # (N, Z) levels of each zone's two terms
    xa, xb = tab.xa[None, :], tab.xb[None, :]
    w = xb - xa
    x_ca = xb - ca * w
    x_cb = xa + cb * w
    xs = np.where((ca <= cb) & (ca <= 0.5), xa + ca * w,
                  np.where((cb < ca) & (cb <= 0.5), xb - cb * w, xa + 0.5 * w))
    grid = tab.grid
    i = np.clip(np.searchsorted(grid, xs, side="right") - 1, 0, grid.size - 2)
    sl, sr = grid[i], grid[i + 1]
    sr = np.where(sl == xs, xs, sr)
    for xc in (x_ca, x_cb):
        sl = np.where((sl < xc) & (xc <= xs), xc, sl)
        sr = np.where((xs <= xc) & (xc < sr), xc, sr)
    sl = np.maximum(sl, xa)
    sr = np.minimum(sr, xb)
    pts = np.sort(np.stack([np.broadcast_to(xa, ca.shape), x_ca, x_cb, sl, sr,
                            np.broadcast_to(xb, ca.shape)], axis=-1), axis=-1)  # (N, Z, 6)
    fa = (xb[..., None] - pts) / w[..., None]
    fb = (pts - xa[..., None]) / w[..., None]
    y = np.maximum(np.minimum(ca[..., None], fa), np.minimum(cb[..., None], fb))
    x1, x2, y1, y2 = pts[..., :-1], pts[..., 1:], y[..., :-1], y[..., 1:]
    h = x2 - x1
    area = np.sum(h * (y1 + y2) * 0.5, axis=(1, 2))
    moment = np.sum(h * (x1 * (2.0 * y1 + y2) + x2 * (y1 + 2.0 * y2)) / 6.0, axis=(1, 2))
    return moment / area
