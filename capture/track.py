"""Tracking: each detection of each camera gets its marker's name, frame after frame.

The tracker works in 3D. It starts once the detections of one frame contain the
marker set's shape (capture.identify: epipolar candidates, similarity fit of the
nominal marker positions; a recording starts with the mouth closed, at rest, when
the markers are where the marker set says). From then on, every frame:

1. predict each marker's 3D position (constant velocity);
2. in each camera, give each predicted marker the nearest detection within a
   gate around its projection (unique assignment), and drop a view whose detection
   is much further from the prediction than the marker's other views';
3. triangulate each marker from its views, dropping views that disagree
   (capture.triangulate); refuse a point that lands further from its prediction than
   a face can accelerate in one frame (a reflection on an epipolar line), or whose
   distances to its body's other markers break the body's shape;
4. a marker left with one view keeps the one nearest its prediction, and a second
   view is looked for on that view's epipolar line near the prediction;
5. fit each rigid body's pose to its reconstructed markers (points) and its
   single-view markers (rays) (capture.bodies): single views the body cannot meet
   are refused, unseen markers are put where the body says;
6. a body lost for a few frames is found again by fitting its measured shape to
   epipolar candidates.

When the detections are what the windows of `search_plan` hold and each window
holds one blob at most (the common case), steps 2-3 run in one compiled call and the
frame is done there if every marker has two or more views and passes every check
(`update_windows`, capture.fast_step: the same result as `update`, which is the
reference it is tested against); anything else, and every frame where the kernels do
not run, takes the steps above.

Frames that arrive before identification succeeds are kept (detections only,
small) and tracked backwards from the first identified frame.

Memory grows only with the labelled pixels kept for triangulation, (F, C, M, 2).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from .bodies import closest_on_ray, place_body
from .camera import Rig
from .fast_step import FastStepSetup, fast_step, off_shape, search_windows
from .jit import use_compiled
from .identify import (candidate_points, epipolar_distances, fundamental_matrix, match_shape, pinhole_projections,
                       project_pinhole)
from .markerset import MarkerSet
from .triangulate import TriangulateConfig, triangulate, triangulate_normalized


@dataclass(frozen=True)
class TrackConfig:
    """Settings (data/reconstruct.toml, [track]); see that file for their meaning."""

    gate_px: float
    gate_growth_px: float
    max_gate_px: float
    outlier_factor: float
    outlier_floor_px: float
    shape_tol_mm: float
    single_view_tol_mm: float
    innovation_floor_mm: float
    max_acceleration_m_s2: float
    rescue_growth_mm: float
    rescue_radius_mm: float
    max_step_mm: float
    max_swing_deg: float
    epipolar_px: float
    merge_mm: float
    identify_tol_mm: float
    scale_range: tuple[float, float]
    velocity_damping: float
    max_reprojection_px: float
    reacquire_after_frames: int


@dataclass
class _Views:
    """One frame's detections in every camera: distorted px, undistorted px, normalised,
    and each detection's row of measurements (capture.detect.FIELDS; None if not given)."""

    px: list[np.ndarray]
    uv: list[np.ndarray]
    xn: list[np.ndarray]
    rows: list[np.ndarray | None]

    def rows_of(self, labels: np.ndarray, n_fields: int) -> np.ndarray:
        """(C, M, n_fields) the rows of the detections labelled (C, M, 2), NaN where none."""
        out = np.full(labels.shape[:2] + (n_fields,), np.nan)
        for c, (px, rows) in enumerate(zip(self.px, self.rows)):
            if rows is None or len(px) == 0:
                continue
            # each labelled pixel's detection: the first with its exact coordinates (all markers at once)
            same = (labels[c][:, None] == px[None]).all(axis=-1)            # (M, n); False where NaN
            found = same.any(axis=1)
            out[c, found] = rows[same.argmax(axis=1)[found]]
        return out


@dataclass
class _State:
    position: np.ndarray   # (M, 3) current estimate, m
    velocity: np.ndarray   # (M, 3) m per frame
    age: np.ndarray        # (M,) frames since the position was last trusted
    lost: np.ndarray       # (B,) frames each body has had fewer than 2 reconstructed markers
    trusted: np.ndarray    # (M,) position measured or fitted to its body (not extrapolated)

    def copy(self) -> "_State":
        return _State(self.position.copy(), self.velocity.copy(), self.age.copy(), self.lost.copy(),
                      self.trusted.copy())


@dataclass
class SearchPlan:
    """Where to look in the next frame: a window about each marker's predicted position
    in each camera, points (C, M, 2) distorted px and radius (C, M) px (NaN: no window);
    blobs whose centre lies further from every point are of no use."""

    points: np.ndarray
    radius: np.ndarray
    marker_px: np.ndarray   # (C, M) px: each marker's image radius there, from its predicted distance


class MarkerTracker:
    """Labels the detections of a rig's cameras with the marker set's names, frame by frame.

    Feed `update(per_camera_centres)` once per frame, in order; read `labelled_pixels()`
    at the end: (F, C, M, 2) distorted pixels of each marker in each camera, NaN where
    the marker was not found in that view.
    """

    def __init__(self, rig: Rig, marker_set: MarkerSet, config: TrackConfig,
                 triangulate_config: TriangulateConfig, rate_hz: float, compiled: bool | None = None):
        """`compiled`: the search plan and the fast step by their kernels (default when
        numba is there) or by their numpy paths (False); capture.fast_step."""
        self.rig = rig
        self.marker_set = marker_set
        self.config = config
        # how far a marker may land from its constant-velocity prediction in one frame
        self._innovation = max(config.innovation_floor_mm * 1e-3, config.max_acceleration_m_s2 / rate_hz ** 2)
        # tracking only needs each marker's point to check labels and predict: one linear
        # pass (the final, batched triangulation reweights)
        self.tri_config = TriangulateConfig(config.max_reprojection_px, 0)
        self._P = pinhole_projections(rig)
        self._fast = FastStepSetup.of(rig, config, self._innovation, self.tri_config.max_reprojection_px)
        self._geometry = self._fast.geometry
        self._compiled = compiled
        self._focal = self._fast.focal
        self._F = [[fundamental_matrix(a, b) for b in rig] for a in rig]
        self._max_swing = np.deg2rad(config.max_swing_deg)
        self._centres = np.stack([cam.center for cam in rig])
        self._marker_radius = np.asarray(marker_set.diameters, dtype=float) / 2
        self._bodies = marker_set.body_indices()
        self._labels: list[np.ndarray] = []
        self._rows: list[np.ndarray | None] = []  # the labelled detections' rows, per frame
        self._pending: list[_Views] = []  # frames before identification
        self._state: _State | None = None
        self._shape: np.ndarray | None = None  # (M, 3) measured at identification
        n_cams, n_markers = len(rig), len(marker_set)
        self._empty = np.full((n_cams, n_markers, 2), np.nan)
        self._planned: tuple | None = None  # (frame, predicted (M, 3), projections (C, M, 2)) of search_plan

    # ---- public -------------------------------------------------------------
    @property
    def identified(self) -> bool:
        return self._state is not None

    @property
    def n_frames(self) -> int:
        return len(self._labels) + len(self._pending)

    def update(self, centres: Sequence[np.ndarray], rows: Sequence[np.ndarray] | None = None) -> None:
        """One frame: (n_c, 2) distorted pixel centres of the detections of each camera, and
        optionally each detection's row of measurements (n_c, R), kept with its label."""
        views = self._views(centres, rows)
        if self._state is None:
            self._pending.append(views)
            if self._identify(views):
                self._flush_pending()
            return
        self._append(self._step(views, self._state), views)

    def _append(self, labels: np.ndarray, views: _Views | None = None, rows: np.ndarray | None = None) -> None:
        """Keep a frame's labels and the rows of the labelled detections (from `views`, or
        `rows` (C, M, R) as given)."""
        self._labels.append(labels)
        if rows is None and views is not None and any(r is not None for r in views.rows):
            n = next(r.shape[1] for r in views.rows if r is not None)
            rows = views.rows_of(labels, n)
        self._rows.append(rows)

    def search_plan(self, margin_px: float) -> SearchPlan | None:
        """Where each camera's next frame can hold detections the tracker will use.

        Around the projection of each marker's predicted position: its gate, or for a
        marker whose position is extrapolated the rescue radius seen from the camera if
        larger, plus `margin_px` (a blob's own size). None (search the whole images)
        before identification or while a body is lost (it is looked for anywhere, see
        `_reacquire`); a window is NaN where a marker is behind a camera.
        """
        state = self._state
        if state is None or (state.lost >= self.config.reacquire_after_frames).any():
            return None
        predicted, px, uv, radius = search_windows(self._fast, state.position, state.velocity, state.age, margin_px,
                                                   self._compiled)
        self._planned = (self.n_frames, predicted, uv)
        distance = np.linalg.norm(predicted[None] - self._centres[:, None], axis=-1)       # (C, M)
        return SearchPlan(px, radius, self._focal[:, None] * self._marker_radius[None] / distance)

    def update_windows(self, centres: np.ndarray, rows: np.ndarray | None = None) -> None:
        """One frame whose detections are the blobs found in the windows of `search_plan`:
        centres (C, M, 2) distorted px, the blob of marker m's window in camera c (NaN
        where none), and nothing else found in those windows; rows (C, M, R) their
        measurements, if given.

        The same result as `update` with these detections, faster in the common case:
        each marker's window holds at most its own blob, so its gate does too, and
        assignment, triangulation and the checks of `_step` run on arrays
        (capture.fast_step); anything else (a blob in two windows, a marker left with one view, a check that
        fails) goes through `_step`.
        """
        if self._state is not None and use_compiled(self._compiled):
            labels = self._step_clean(centres, self._state)
            if labels is not None:
                self._append(labels, rows=None if rows is None else
                             np.where(np.isfinite(labels[..., :1]), rows, np.nan))
                return
        lists, row_lists = [], []
        for c, cam_centres in enumerate(centres):
            finite = np.isfinite(cam_centres[:, 0])
            cc = cam_centres[finite]
            # a blob found in two windows is one detection
            near = (np.abs(cc[:, None] - cc[None]).max(axis=-1) < 0.5) & np.tri(len(cc), k=-1, dtype=bool)
            lists.append(cc[~near.any(axis=1)])
            if rows is not None:
                row_lists.append(rows[c][finite][~near.any(axis=1)])
        self.update(lists, row_lists if rows is not None else None)

    def labelled_rows(self) -> np.ndarray | None:
        """(F, C, M, R) the measurements of every labelled detection (NaN where none), or None
        if no frame gave any."""
        shape = next((r.shape for r in self._rows if r is not None), None)
        if shape is None:
            return None
        empty = np.full(shape, np.nan)
        rows = [empty if r is None else r for r in self._rows] + [empty] * len(self._pending)
        return np.stack(rows)

    def labelled_pixels(self) -> np.ndarray:
        """(F, C, M, 2) labelled distorted pixels of every frame so far (NaN where not found)."""
        labels = self._labels + [self._empty] * len(self._pending)
        if not labels:
            return np.zeros((0,) + self._empty.shape)
        return np.stack(labels)

    # ---- steps --------------------------------------------------------------
    def _views(self, centres: Sequence[np.ndarray], rows: Sequence[np.ndarray] | None = None) -> _Views:
        px, uv, xn = [], [], []
        for cam, c in zip(self.rig, centres):
            c = np.asarray(c, dtype=float).reshape(-1, 2)
            n = cam.undistort_pixels(c) if len(c) else np.zeros((0, 2))
            px.append(c)
            xn.append(n)
            uv.append(n @ cam.K[:2, :2].T + cam.K[:2, 2])
        return _Views(px, uv, xn, list(rows) if rows is not None else [None] * len(px))

    def _identify(self, views: _Views) -> bool:
        """Find the marker set's shape among the frame's candidates; start tracking if found."""
        cfg = self.config
        cands = candidate_points(self.rig, views.uv, views.xn, cfg.epipolar_px, cfg.merge_mm * 1e-3)
        match = match_shape(cands.points, self.marker_set.positions, cfg.identify_tol_mm * 1e-3,
                            cfg.scale_range)
        if match is None or match.n_matched < len(self.marker_set):
            return False
        position = cands.points[match.assignment]
        self._shape = position.copy()
        self._shape_distances = np.linalg.norm(position[:, None] - position[None], axis=-1)
        bodies = np.array(self.marker_set.bodies)
        self._same_body = bodies[:, None] == bodies[None, :]
        n_markers = len(self.marker_set)
        self._state = _State(position, np.zeros((n_markers, 3)), np.zeros(n_markers, dtype=int),
                             np.zeros(len(self._bodies), dtype=int), np.ones(n_markers, dtype=bool))
        return True

    def _flush_pending(self) -> None:
        """Label the frames kept before identification: the last one forward, the rest backwards."""
        assert self._state is not None
        start = self._state.copy()
        last = self._pending[-1]
        first_labels = self._step(last, self._state)
        back = start.copy()
        earlier = []
        for views in reversed(self._pending[:-1]):
            earlier.append((self._step(views, back), views))
        pending = self._pending
        self._pending = []
        for labels, views in reversed(earlier):
            self._append(labels, views)
        self._append(first_labels, pending[-1])

    def _step_clean(self, centres: np.ndarray, state: _State) -> np.ndarray | None:
        """`_step` for a frame whose detections are one blob (or none) per marker and camera,
        centres (C, M, 2) distorted px (NaN: none), each in its marker's window only; None
        (and `state` untouched) unless every marker is reconstructed from two or more views
        and passes every check, when `_step` would do exactly this (capture.fast_step)."""
        predicted, projected = self._prediction(state)
        done = fast_step(self._fast, self._shape_distances, self._same_body, centres, state.position,
                         state.velocity, state.age, state.trusted, predicted, projected, self._compiled)
        if done is None:
            return None
        labels, state.position, state.velocity = done
        state.trusted[:] = True
        state.age[:] = 0
        state.lost[:] = 0
        return labels

    def _prediction(self, state: _State) -> tuple[np.ndarray, np.ndarray]:
        """The markers' predicted positions (M, 3) and their projections (C, M, 2) in
        undistorted px (as `search_plan` made them for this frame, or anew)."""
        planned = self._planned
        if planned is not None and planned[0] == self.n_frames:
            return planned[1], planned[2]
        predicted = state.position + state.velocity
        return predicted, project_pinhole(self._P, predicted)

    def _step(self, views: _Views, state: _State) -> np.ndarray:
        """Label one frame and advance `state` in place; returns (C, M, 2) labelled pixels."""
        cfg = self.config
        n_cams, n_markers = len(self.rig), len(self.marker_set)
        predicted = state.position + state.velocity
        projected = project_pinhole(self._P, predicted)  # (C, M, 2)
        gate = self._fast.gate(state.age)
        chosen = np.full((n_cams, n_markers), -1)
        gap = np.full((n_cams, n_markers), np.inf)
        for c in range(n_cams):
            if len(views.uv[c]) == 0:
                continue
            diff = projected[c][:, None] - views.uv[c][None]
            dist = np.sqrt((diff * diff).sum(axis=-1))
            inside = dist < gate[:, None]  # False for NaN (a marker behind the camera)
            hits = inside.sum(axis=1)
            if (hits <= 1).all() and (inside.sum(axis=0) <= 1).all():
                # each marker has at most one detection in its gate and no two share one
                rows = np.flatnonzero(hits)
                cols = inside[rows].argmax(axis=1)
            else:
                cost = np.where(inside, dist, 1e6)
                rows, cols = linear_sum_assignment(cost)
                ok = cost[rows, cols] < 1e6
                rows, cols = rows[ok], cols[ok]
            chosen[c, rows] = cols
            gap[c, rows] = dist[rows, cols]
        # a view much further from the prediction than the marker's other views took a
        # neighbouring blob (a reflection): drop it before it pulls the triangulation
        ranked = np.sort(gap, axis=0)  # inf (no detection) last
        count = np.isfinite(gap).sum(axis=0)
        cols = np.arange(n_markers)
        typical = 0.5 * (ranked[(count - 1).clip(0) // 2, cols] + ranked[count.clip(1) // 2 - (count == 0), cols])
        outlier = (chosen >= 0).sum(axis=0) >= 2
        far = outlier[None] & (gap > np.maximum(cfg.outlier_factor * typical, cfg.outlier_floor_px)[None])
        chosen[far] = -1
        gap[far] = np.inf
        pixels = np.full((n_cams, n_markers, 2), np.nan)
        normalised = np.full((n_cams, n_markers, 2), np.nan)
        for c in range(n_cams):
            got = chosen[c] >= 0
            pixels[c, got] = views.px[c][chosen[c, got]]
            normalised[c, got] = views.xn[c][chosen[c, got]]
        tri = triangulate(self.rig, pixels, self.tri_config, normalized=normalised, geometry=self._geometry,
                          pinhole_errors=True)
        full = tri.n_views >= 2
        # a marker whose position was known cannot land further from its prediction than the
        # face can accelerate: such a point pairs a reflection on its epipolar line
        with np.errstate(invalid="ignore"):
            jump = np.linalg.norm(tri.points - predicted, axis=1)
        full &= ~((state.age == 0) & state.trusted & (jump > self._innovation))
        full &= self._shape_consistent(tri.points, full, predicted)
        labels = np.where((tri.used & full[None])[..., None], pixels, np.nan)
        measured = np.where(full[:, None], tri.points, np.nan)
        weight = full.astype(float)
        rays: list = [None] * n_markers
        single = np.full(n_markers, -1)
        # one view left (or views that disagree): keep the view nearest the prediction
        for m in np.flatnonzero(~full & (chosen >= 0).any(axis=0)):
            c = int(np.argmin(gap[:, m]))
            if gap[c, m] > gate[m]:
                continue
            single[m] = c
            labels[c, m] = pixels[c, m]
            direction = self.rig[c].R.T @ np.array([*normalised[c, m], 1.0])
            rays[m] = (self._centres[c], direction)
            measured[m] = closest_on_ray(self._centres[c], direction, predicted[m])
            weight[m] = 0.3
        lonely = np.flatnonzero(single >= 0)
        taken: list[set[int]] = [set() for _ in range(n_cams)]
        if lonely.size:
            for c, m in zip(*np.nonzero(np.isfinite(labels[..., 0]))):
                taken[c].add(int(chosen[c, m]))
        for m in lonely:
            found = self._rescue(views, int(single[m]), int(chosen[single[m], m]), predicted[m], taken,
                                 float(self._fast.rescue(state.age[m])))
            if found is None:
                continue
            c2, j, point = found
            trial = full.copy()
            trial[m] = True
            trial_points = np.where(full[:, None], measured, np.nan)
            trial_points[m] = point
            if not self._shape_consistent(trial_points, trial, predicted)[m]:
                continue
            labels[c2, m] = views.px[c2][j]
            taken[c2].add(j)
            measured[m], weight[m], rays[m], full[m], single[m] = point, 1.0, None, True, -1
        rejected = self._advance(state, predicted, measured, weight, rays)
        for m in np.flatnonzero(rejected):
            labels[single[m], m] = np.nan
        self._reacquire(views, state, labels)
        return labels

    def _rescue(self, views: _Views, c: int, j: int, predicted: np.ndarray,
                taken: list[set[int]], radius: float) -> tuple[int, int, np.ndarray] | None:
        """A second view for a marker seen only as detection j of camera c: a free detection
        of another camera on its epipolar line whose 3D point lies within `radius` (m) of
        the prediction (the nearest). Returns (camera, detection, point)."""
        cfg = self.config
        best, best_dist = None, radius
        for c2 in range(len(self.rig)):
            if c2 == c or len(views.uv[c2]) == 0:
                continue
            free = np.array([k for k in range(len(views.uv[c2])) if k not in taken[c2]], dtype=int)
            if free.size == 0:
                continue
            d = epipolar_distances(self._F[c][c2], views.uv[c][j:j + 1], views.uv[c2][free])[0]
            near = free[d < cfg.epipolar_px]
            if near.size == 0:
                continue
            xn = np.zeros((2, near.size, 2))
            xn[0] = views.xn[c][j]
            xn[1] = views.xn[c2][near]
            pair = self._geometry.projections[[c, c2]]
            points = triangulate_normalized(pair, xn, np.ones((2, near.size)), self._focal[[c, c2]], 1)
            dist = np.linalg.norm(points - predicted, axis=1)
            k = int(np.nanargmin(np.where(np.isfinite(dist), dist, np.inf)))
            if dist[k] < best_dist:
                best, best_dist = (c2, int(near[k]), points[k]), dist[k]
        return best

    def _shape_consistent(self, points: np.ndarray, full: np.ndarray, predicted: np.ndarray) -> np.ndarray:
        """(M,) False for a reconstructed marker whose distances to its body's other
        reconstructed markers disagree with the body's measured shape (a wrong label)."""
        assert self._shape is not None
        ok = np.ones(len(points), dtype=bool)
        mismatch = off_shape(points, self._shape_distances, self.config.shape_tol_mm * 1e-3)
        mismatch &= self._same_body & full[:, None] & full[None, :]
        if not mismatch.any():
            return ok
        for idx in self._bodies:
            seen = idx[full[idx]]
            if len(seen) < 2:
                continue
            bad = mismatch[np.ix_(seen, seen)]
            if not bad.any():
                continue
            if len(seen) == 2:
                # which of the two is wrong: the one further from where it was expected
                off = np.linalg.norm(points[seen] - predicted[seen], axis=1)
                ok[seen[np.argmax(off)]] = False
                continue
            # a marker at odds with most of its body's other markers is the wrong one
            n_bad = bad.sum(axis=1)
            worst = n_bad > (len(seen) - 1) / 2
            if worst.all():
                worst = n_bad == n_bad.max()
            ok[seen[worst]] = False
        return ok

    def _advance(self, state: _State, predicted: np.ndarray, measured: np.ndarray,
                 weight: np.ndarray, rays: list) -> np.ndarray:
        """New positions and velocities; returns (M,) the single views found to be wrong.

        Markers reconstructed from two or more views are measured; the others follow
        their rigid body, whose pose is fitted to the reconstructed markers (points) and
        the single views (rays) when they fix it (capture.bodies): a single-view marker
        is put where its ray passes closest to the fitted body, an unseen one where the
        body puts it. A single view whose ray the fitted body misses by more than
        `single_view_tol_mm`, or that would swing the body by more than `max_swing_deg`,
        saw something else and is rejected. Velocities come from two
        consecutive trusted positions (measured or body-fitted); otherwise they decay.
        """
        assert self._shape is not None
        tol = self.config.single_view_tol_mm * 1e-3
        new = np.where(weight[:, None] > 0, measured, predicted)
        trusted = weight >= 1
        rejected = np.zeros(len(new), dtype=bool)
        for b, idx in enumerate(self._bodies):
            strong = weight[idx] >= 1
            if strong.all():
                state.lost[b] = 0
                continue
            placed, wrong, determined = place_body(self._shape[idx], strong, new[idx], predicted[idx],
                                                   [rays[m] for m in idx], tol, self._max_swing)
            for m in idx[wrong]:
                rejected[m] = True
                rays[m] = None
                weight[m] = 0.0
            new[idx[~strong]] = placed[~strong]
            trusted[idx[~strong]] = determined
            # with fewer than two reconstructed markers and no rays to fix it, the body's
            # pose is unknown: after a while it is looked for anew
            state.lost[b] = 0 if determined or strong.sum() >= 2 else state.lost[b] + 1
        step = new - state.position
        # a jump no face makes in one frame is a wrong label recovered from, not a velocity
        both = trusted & state.trusted & (np.linalg.norm(step, axis=1) < self.config.max_step_mm * 1e-3)
        state.velocity = np.where(both[:, None], step, state.velocity * self.config.velocity_damping)
        state.position = new
        state.trusted = trusted
        # the gate widens only while a marker's position is extrapolated
        state.age = np.where(trusted, 0, state.age + 1)
        return rejected

    def _reacquire(self, views: _Views, state: _State, labels: np.ndarray) -> None:
        """A body lost for a while is looked for among the frame's unlabelled detections."""
        assert self._shape is not None
        cfg = self.config
        lost = [b for b, n in enumerate(state.lost) if n >= cfg.reacquire_after_frames]
        if not lost:
            return
        cands = candidate_points(self.rig, views.uv, views.xn, cfg.epipolar_px, cfg.merge_mm * 1e-3)
        for b in lost:
            idx = self._bodies[b]
            match = match_shape(cands.points, self._shape[idx], cfg.identify_tol_mm * 1e-3 / 2,
                                (1.0, 1.0), prior=state.position[idx])
            if match is None or match.n_matched < len(idx):
                continue
            found = cands.points[match.assignment]
            conflict = False
            others = np.setdiff1d(np.arange(len(self.marker_set)), idx)
            for c in range(len(self.rig)):
                used = {tuple(p) for p in labels[c, others] if np.isfinite(p).all()}
                for k in match.assignment:
                    j = cands.views[k, c]
                    conflict |= j >= 0 and tuple(views.px[c][j]) in used
            if conflict:
                continue
            for m, k in zip(idx, match.assignment):
                for c in range(len(self.rig)):
                    j = cands.views[k, c]
                    labels[c, m] = views.px[c][j] if j >= 0 else np.nan
            state.position[idx] = found
            state.velocity[idx] = 0.0
            state.trusted[idx] = True
            state.age[idx] = 0
            state.lost[b] = 0

