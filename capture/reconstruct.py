"""From a session's videos, its calibrated rig and the marker set to 3D marker trajectories.

One pass over the videos, all cameras in step, one frame of each at a time:
decode (capture.video, one thread per camera, one decoder thread each), detect the
markers where the tracker can use them (in a window about each predicted marker,
all windows of a frame measured together by capture.windows; the whole image, by
capture.detect, until the marker set is found, whenever a body is lost and now and
then), label them (capture.track; `MarkerTracker.update_windows` when each window
holds one blob at most, the common case). The window pass and that fast step run as
compiled kernels (capture.jit) when numba is there. Only the labelled pixels are kept,
(F, C, M, 2), so memory does not grow with the frame size and grows with the length
only by those few floats.
Then one batched triangulation of every marker of every frame (capture.triangulate),
and a point on its ray for a marker seen by one camera where its rigid body fixes it
(capture.single_view).

Settings come from data/reconstruct.toml ([detect], [track], [triangulate], [single_view]).
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from jawcore.errors import InputError
from jawcore.paths import data_file
from jawcore.settings import Section, layer, read_toml

from .camera import Rig
from .detect import FIELDS, DetectConfig, MarkerDetector
from .jit import use_compiled
from .markerset import MarkerSet
from .robust import (DOWN_RESIDUAL, DOWN_SHAPE, DROP_FALLBACK, DROP_INCONSISTENT, STATUS, UNSEEN, USED, RobustConfig,
                     robust_points, view_counts)
from .single_view import SingleViewConfig, single_view_points
from .track import MarkerTracker, TrackConfig
from .trajectories import MarkerTrajectories
from .triangulate import TriangulateConfig, triangulate, undistort
from .video import probe, read_frames
from .windows import whole_image, window_blobs, window_detections

DEFAULT_CONFIG = data_file("reconstruct.toml")

Progress = Callable[[Iterable, int, str], Iterable]


@dataclass(frozen=True)
class ReconstructConfig:
    """The settings of each step (see data/reconstruct.toml)."""

    detect: DetectConfig
    track: TrackConfig
    triangulate: TriangulateConfig
    robust: RobustConfig
    single_view: SingleViewConfig


def load_reconstruct_config(path: str | Path | None = None, override: Mapping | None = None,
                            source: str = "") -> ReconstructConfig:
    """The reconstruction settings: data/reconstruct.toml (every default), with the settings
    file `path` and then the table `override` (named `source` in errors) layered over it,
    each checked strictly (jawcore.settings.layer: an unknown key is an error with a
    suggestion); every key is then required."""
    doc = read_toml(DEFAULT_CONFIG, "reconstruction settings file")
    if path is not None:
        doc = layer(doc, read_toml(path, "reconstruction settings file"), str(path))
    if override:
        doc = layer(doc, override, source or "reconstruction settings")
    top = Section(path or DEFAULT_CONFIG, doc)
    config = ReconstructConfig(*(settings_of(cls, top.section(name)) for name, cls in
                                 (("detect", DetectConfig), ("track", TrackConfig),
                                  ("triangulate", TriangulateConfig), ("robust", RobustConfig),
                                  ("single_view", SingleViewConfig))))
    top.finish()
    return config


def settings_of(cls, table: Section):
    """A settings dataclass read from its table: each field a key of the same name, a number
    (float), a count (int) or a list of numbers (tuple), all required."""
    values = {}
    for f in fields(cls):
        kind = str(f.type)
        if kind == "int":
            values[f.name] = table.integer(f.name, low=0)
        elif kind.startswith("tuple"):
            values[f.name] = tuple(table.numbers(f.name))
        else:
            values[f.name] = table.number(f.name)
    return cls(**values)


def _ordered_videos(videos: Mapping[str, str | Path] | Sequence[str | Path], rig: Rig) -> list[Path]:
    """The video of each of the rig's cameras, in the rig's order."""
    if isinstance(videos, Mapping):
        missing = [name for name in rig.names if name not in videos]
        if missing:
            raise InputError(f"no video for camera(s) {', '.join(missing)} of the calibration")
        return [Path(videos[name]) for name in rig.names]
    paths = [Path(v) for v in videos]
    if len(paths) != len(rig):
        raise InputError(f"{len(paths)} videos for a rig of {len(rig)} cameras")
    return paths


def _check_videos(paths: list[Path], rig: Rig) -> tuple[int, float]:
    """Frame count and rate shared by all videos; each video's size must match its camera."""
    if len(paths) < 2:
        raise InputError(f"{paths[0] if paths else 'session'}: triangulation needs at least two cameras")
    infos = [probe(p) for p in paths]
    for info, cam in zip(infos, rig):
        if (info.width, info.height) != (cam.width, cam.height):
            raise InputError(f"{info.path}: video is {info.width}x{info.height} but camera '{cam.name}' "
                             f"is calibrated for {cam.width}x{cam.height}")
    first = infos[0]
    for info in infos[1:]:
        if info.n_frames != first.n_frames:
            raise InputError(f"{info.path}: {info.n_frames} frames but {first.path.name} has {first.n_frames}")
        if abs(info.rate_hz - first.rate_hz) > 1e-6 * first.rate_hz:
            raise InputError(f"{info.path}: {info.rate_hz:g} frames/s but {first.path.name} has {first.rate_hz:g}")
    return first.n_frames, first.rate_hz


_DONE = object()


def _worker(path: Path, per_frame: Callable[[np.ndarray], Any], out: queue.Queue, stop: threading.Event) -> None:
    """Decode one video and apply `per_frame` to each image, putting (time, result) on `out`."""
    def put(item) -> bool:
        while not stop.is_set():
            try:
                out.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    try:
        for frame in read_frames(path, "gray", threads=1):  # the cameras' threads share the cores
            if not put((frame.time_s, per_frame(frame.image))):
                return
        put(_DONE)
    except BaseException as exc:  # handed to the consumer, raised there
        put(exc)


def per_frame_in_step(paths: Sequence[Path], per_frame: Callable[[np.ndarray], Any],
                      depth: int = 3) -> Iterator[tuple[float, list]]:
    """(time of the first camera's frame, [per_frame(image) of each camera]), frame after frame.

    Each video is decoded, and `per_frame` applied, in its own thread (PyAV and OpenCV
    release the GIL, so decoding and detection of the cameras overlap with each other and
    with the caller's work); at most `depth` results wait per camera, so memory stays flat.
    """
    stop = threading.Event()
    queues = [queue.Queue(maxsize=depth) for _ in paths]
    threads = [threading.Thread(target=_worker, args=(Path(p), per_frame, q, stop), daemon=True)
               for p, q in zip(paths, queues)]
    for t in threads:
        t.start()
    try:
        while True:
            items = [q.get() for q in queues]
            for item in items:
                if isinstance(item, BaseException):
                    raise item
            done = [item is _DONE for item in items]
            if all(done):
                return
            if any(done):
                short = paths[done.index(True)]
                raise InputError(f"{short}: ends before the other cameras' videos")
            yield items[0][0], [item[1] for item in items]
    finally:
        stop.set()
        for t in threads:
            t.join()


@dataclass
class Tracked:
    """What `track_videos` found: pixels (F, C, M, 2) labelled distorted pixels (NaN where a
    marker was not found in a view), detections (F, C, M, len(capture.detect.FIELDS)) each
    labelled detection's measurements (NaN where none), time_s (F,), rate_hz."""

    pixels: np.ndarray
    detections: np.ndarray
    time_s: np.ndarray
    rate_hz: float


def track_videos(paths: Sequence[str | Path], rig: Rig, marker_set: MarkerSet, config: ReconstructConfig,
                 progress: Progress | None = None, compiled: bool | None = None) -> Tracked:
    """Detect and label the markers of every frame of the rig's videos (in the rig's order).

    `compiled`: the per-frame window pass and fast step by their kernels (default when numba
    is there, capture.jit) or by their references (False); the results are the same.
    """
    paths = [Path(p) for p in paths]
    n_frames, rate_hz = _check_videos(paths, rig)
    tracker = MarkerTracker(rig, marker_set, config.track, config.triangulate, rate_hz, compiled)
    times = np.empty(n_frames)
    # OpenCV's own worker threads would wait on cores the decoders hold; detection works
    # on small regions and gains nothing from them
    cv_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        count = _track_frames(paths, tracker, config.detect, times, n_frames, progress, compiled)
    finally:
        cv2.setNumThreads(cv_threads)
    if count != n_frames:
        raise InputError(f"{paths[0]}: decoded {count} frames, the container says {n_frames}")
    if not tracker.identified:
        raise InputError(f"{paths[0].parent}: the marker set ({len(marker_set)} markers) was never found "
                         "in the videos (no frame shows all of them in two or more cameras)")
    pixels = tracker.labelled_pixels()
    rows = tracker.labelled_rows()
    if rows is None:
        rows = np.full(pixels.shape[:3] + (len(FIELDS),), np.nan)
    return Tracked(pixels, rows, times, rate_hz)


def _track_frames(paths: list[Path], tracker: MarkerTracker, detect: DetectConfig, times: np.ndarray,
                  n_frames: int, progress: Progress | None, compiled: bool | None = None) -> int:
    """Decode, detect and track every frame; fills `times`; returns the number of frames."""
    detectors = [MarkerDetector(detect) for _ in paths]
    fast = use_compiled(compiled)
    steps: Iterable = per_frame_in_step(paths, lambda image: image)
    if progress is not None:
        steps = progress(steps, n_frames, "markers")
    count = 0
    for time_s, images in steps:
        if count < n_frames:
            times[count] = time_s
        # between full-frame searches, only where the tracker can use what is found
        plan = None if count % detect.full_frame_every == 0 else tracker.search_plan(detect.search_margin_px)
        if plan is None:
            found = [whole_image(detector, image) if fast else detector(image)
                     for detector, image in zip(detectors, images)]
        elif not fast:
            # the reference path: each window searched on its own (capture.detect)
            found = [detector.windows(image, points, radius, size) for detector, image, points, radius, size
                     in zip(detectors, images, plan.points, plan.radius, plan.marker_px)]
        else:
            blobs = window_blobs(images, plan.points, plan.radius, plan.marker_px, detect)
            if blobs.single:
                found = None
                tracker.update_windows(blobs.centres, blobs.rows)
            else:
                found = window_detections(images, plan.points, plan.radius, plan.marker_px, blobs, detect)
        if found is not None:
            tracker.update([d.centres for d in found], [d.rows for d in found])
        count += 1
    return count


@dataclass
class Triangulated:
    """`triangulate_labelled`'s result: positions (F, M, 3) m, reproj_px (F, M) RMS, n_views
    (F, M), confidence (F, M) in [0, 1] (the weight of the views used, two full views or
    more 1; a point on one view's ray half its weight; a gap 0); and per view status (F, C, M)
    (capture.robust.STATUS), weight (F, C, M), noise_px (C,) the data's leave-one-out noise
    level per camera (NaN unknown). Without detections every labelled view is used at weight 1."""

    positions: np.ndarray
    reproj_px: np.ndarray
    n_views: np.ndarray
    confidence: np.ndarray
    status: np.ndarray
    weight: np.ndarray
    noise_px: np.ndarray


def triangulate_labelled(rig: Rig, labelled: np.ndarray, config: ReconstructConfig, bodies=(),
                         detections: np.ndarray | None = None, radius_m: np.ndarray | None = None) -> Triangulated:
    """Triangulate labelled pixels (F, C, M, 2) (distorted, NaN where not seen).

    With the labelled detections' rows (F, C, M, R) and the markers' radii (M,) m, each view
    is weighed by its quality and its consistency with the other views (capture.robust);
    without, every view of a point counts alike and views beyond the reprojection limit
    are dropped (capture.triangulate). With the rigid bodies (index arrays into the
    markers), a marker left with one usable view gets the point of its ray where its body
    puts it, where the body's fit fixes it (capture.single_view; n_views 1 there);
    otherwise it is a gap.
    """
    n_frames, n_cams, n_markers = labelled.shape[:3]
    flat = labelled.transpose(1, 0, 2, 3).reshape(n_cams, n_frames * n_markers, 2)
    xn = undistort(rig, flat)

    def per_view(a: np.ndarray) -> np.ndarray:
        return a.reshape(n_cams, n_frames, n_markers).transpose(1, 0, 2)

    if detections is not None:
        rows = detections.transpose(1, 0, 2, 3).reshape(n_cams, n_frames * n_markers, -1)
        radii = np.tile(np.asarray(radius_m, dtype=float), n_frames)
        tri = robust_points(rig, xn, rows, radii, config.robust, config.triangulate.reweight_iterations)
        status, weight, noise = per_view(tri.status), per_view(tri.weight), tri.noise_px
        # what single views may be taken: the views not found biased or inconsistent
        usable = np.isin(status, (USED, DOWN_SHAPE, DOWN_RESIDUAL))
        labelled = np.where(usable[..., None], labelled, np.nan)
    else:
        tri = triangulate(rig, flat, config.triangulate, normalized=xn)
        status = np.where(np.isfinite(labelled[..., 0]), np.where(per_view(tri.used), USED, DROP_INCONSISTENT),
                          UNSEEN).astype(np.int8)
        weight = per_view(tri.used).astype(float)
        noise = np.full(n_cams, np.nan)
    positions = tri.points.reshape(n_frames, n_markers, 3)
    reproj = tri.reprojection_error.reshape(n_frames, n_markers)
    n_views = tri.n_views.reshape(n_frames, n_markers)
    confidence = np.minimum(weight.sum(axis=1) / 2, 1.0) * (n_views >= 2)
    if bodies:
        used = per_view(tri.used)
        found = single_view_points(rig, labelled, xn.reshape(n_cams, n_frames, n_markers, 2).transpose(1, 0, 2, 3),
                                   positions, n_views, used, bodies, config.single_view)
        positions[found.frame, found.marker] = found.positions
        reproj[found.frame, found.marker] = found.reprojection_error
        n_views[found.frame, found.marker] = 1
        weight[found.frame, found.camera, found.marker] = 1.0
        confidence[found.frame, found.marker] = 0.5
        status[found.frame, found.camera, found.marker] = USED
    if detections is not None:
        restore_pairs(tri, positions, reproj, n_views, confidence, status, weight, per_view)
    return Triangulated(positions, reproj, n_views, confidence, status, weight, noise)


def restore_pairs(tri, positions: np.ndarray, reproj: np.ndarray, n_views: np.ndarray, confidence: np.ndarray,
                  status: np.ndarray, weight: np.ndarray, per_view) -> None:
    """In place: a marker seen by two views, one biased, that its body did not place along the
    other (capture.single_view) gets the two views' point back, at their weights (the biased
    one down-weighted by its shape: 'down-weighted: shape'), its confidence what they weigh."""
    n_frames, n_markers = positions.shape[:2]
    aside = tri.aside_points.reshape(n_frames, n_markers, 3)
    back = np.isfinite(aside).all(axis=-1) & ~np.isfinite(positions).all(axis=-1)
    if not back.any():
        return
    aside_weight = per_view(tri.aside_weight)
    positions[back] = aside[back]
    reproj[back] = tri.aside_rms.reshape(n_frames, n_markers)[back]
    n_views[back] = 2
    frames, markers = np.nonzero(back)
    w = aside_weight[frames, :, markers]                      # (K, C)
    weight[frames, :, markers] = w
    st = status[frames, :, markers]
    status[frames, :, markers] = np.where((w > 0) & (st == DROP_FALLBACK), DOWN_SHAPE, st)
    confidence[back] = np.minimum(w.sum(axis=1) / 2, 1.0)


@dataclass
class Reconstruction:
    """What reconstruct found: the 3D trajectories, and the labelled 2D detections they
    came from, pixels (F, C, M, 2) distorted, NaN where a marker was not found in a view,
    for cameras `camera_names` (the rig's order)."""

    trajectories: MarkerTrajectories
    pixels: np.ndarray
    camera_names: tuple[str, ...]
    detections: np.ndarray            # (F, C, M, len(capture.detect.FIELDS)), NaN where none
    view_status: np.ndarray           # (F, C, M) int8, capture.robust.STATUS of each view
    view_weight: np.ndarray           # (F, C, M) the weight each view had in its point
    noise_px: np.ndarray              # (C,) each camera's noise level, leave-one-out (NaN unknown)

    def view_counts(self) -> np.ndarray:
        """(M, C, len(capture.robust.STATUS)) how many frames each view of each marker had
        each status (used, down-weighted or dropped and why)."""
        return view_counts(self.view_status.transpose(1, 0, 2).reshape(len(self.camera_names), -1),
                           len(self.trajectories.names))

    def view_report(self) -> list[str]:
        """Lines: per marker and camera, the frames whose view was down-weighted or dropped, and why."""
        counts = self.view_counts()
        lines = []
        for m, name in enumerate(self.trajectories.names):
            for c, cam in enumerate(self.camera_names):
                parts = [f"{STATUS[k]} {counts[m, c, k]}" for k in range(DOWN_SHAPE, len(STATUS)) if counts[m, c, k]]
                if parts:
                    lines.append(f"{name} in {cam}: {', '.join(parts)} of {counts[m, c, 1:].sum()} frames seen")
        return lines

    def report_lines(self) -> list[str]:
        """Report lines (jawlab process): each camera's noise level, then `view_report`'s lines."""
        noise = ", ".join(f"{name} {px:.3f} px" for name, px in zip(self.camera_names, self.noise_px) if px == px)
        head = f"views (capture.robust): noise, leave-one-out: {noise or 'unknown (too few points with 3+ views)'}"
        lines = self.view_report()
        return [head] + ([f"  {line}" for line in lines] or ["  every view of every marker used at full weight"])


def reconstruct_views(videos, rig: Rig | None = None, marker_set: MarkerSet | None = None,
                      config: ReconstructConfig | None = None, progress: Progress | None = None) -> Reconstruction:
    """`reconstruct`, keeping the labelled 2D detections (for display)."""
    if rig is None or marker_set is None:
        # a session object (pipeline's): its videos, calibrated rig and marker set
        try:
            videos, rig, marker_set = videos.videos, videos.rig, videos.marker_set
        except AttributeError:
            raise TypeError("reconstruct needs videos, a rig and a marker set (or a session with them)") from None
    config = config or load_reconstruct_config()
    paths = _ordered_videos(videos, rig)
    tracked = track_videos(paths, rig, marker_set, config, progress)
    tri = triangulate_labelled(rig, tracked.pixels, config, marker_set.body_indices(), tracked.detections,
                               np.asarray(marker_set.diameters, dtype=float) / 2)
    trajectories = MarkerTrajectories(marker_set.names, tracked.time_s, tri.positions, tri.reproj_px, tri.n_views,
                                      tracked.rate_hz, tri.confidence)
    return Reconstruction(trajectories, tracked.pixels, tuple(rig.names), tracked.detections, tri.status,
                          tri.weight, tri.noise_px)


def reconstruct(videos, rig: Rig | None = None, marker_set: MarkerSet | None = None,
                config: ReconstructConfig | None = None, progress: Progress | None = None) -> MarkerTrajectories:
    """3D trajectories of the marker set's markers from the videos of a calibrated rig.

    videos: camera name -> video path, or paths in the rig's order (or a session object
    with attributes `videos`, `rig` and `marker_set`, then the other two arguments are
    omitted). Positions are in the rig's world frame (m), NaN where fewer than two views
    agree, except a marker seen by one camera whose rigid body fixes its point on that
    camera's ray (capture.single_view: n_views 1, `reproj_px` the distance of its detection
    from the fitted body's marker); `reproj_px` is the RMS reprojection error over the
    views used, `n_views` their number. `progress`, if given, wraps the frame loop:
    progress(iterable, total, label) -> iterable (pipeline.progress.progress fits).
    """
    return reconstruct_views(videos, rig, marker_set, config, progress).trajectories


def warm_up() -> float:
    """Compile (or load from the cache) every kernel for the argument types tracking gives
    them, on a tiny made-up frame; returns the seconds it took. Without numba, 0."""
    if not use_compiled(None):
        return 0.0
    import time

    from .camera import Camera
    from .fast_step import FastStepSetup, fast_step, search_windows

    t0 = time.perf_counter()
    config = load_reconstruct_config()
    image = np.zeros((64, 64), np.uint8)
    image[30:35, 30:35] = 200
    window_blobs([image, image], np.full((2, 1, 2), 32.0), np.full((2, 1), 10.0), np.full((2, 1), 3.0), config.detect)
    K = [[100.0, 0.0, 32.0], [0.0, 100.0, 32.0], [0.0, 0.0, 1.0]]
    rig = Rig([Camera("a", 64, 64, K), Camera("b", 64, 64, K, t=np.array([0.1, 0.0, 0.0]))])
    setup = FastStepSetup.of(rig, config.track, 1e-3, 3.0)
    position, velocity = np.array([[0.0, 0.0, 1.0]]), np.zeros((1, 3))
    age, trusted = np.zeros(1, dtype=int), np.ones(1, dtype=bool)
    predicted, px, uv, _ = search_windows(setup, position, velocity, age, 20.0, compiled=True)
    fast_step(setup, np.zeros((1, 1)), np.ones((1, 1), dtype=bool), px, position, velocity, age, trusted,
              predicted, uv, compiled=True)
    return time.perf_counter() - t0
