"""`jawlab process INPUT`: 3D markers to jaw pose, workspace and muscles, as a function.

    process(source, *, out=None, config=None, overrides=None, set=(), markers=None,
            labels=None, rest=None, recording=True) -> ProcessResult
    process_settings(source, *, config=None, overrides=None, set=(), markers=None,
                     labels=None, rest=None) -> ProcessSettings    (no work done)

INPUT is any input kind of pipeline/inputs.py (a session folder, a C3D file, a
markers.parquet written before). The settings are data/processing.toml with, in order,
`config` (a processing TOML file), the recording's own [processing] table, `overrides`
(a nested dict of processing.toml's tables) and `set` ("TABLE.KEY=VALUE" strings) over it
(pipeline/process_config.py). The stages, each a module of pipeline/:
  markers -> rest (checked, or found) -> gaps (fill) -> jaw (skull and mandible frames,
  pose from rest) -> filters (smoothing, chewing-frequency check) -> workspace
  -> muscles (lengths through the robot's leg kinematics, harmonic fits).
With `out`, the outputs are one jawcore.atomic.ResultSet, created (and the folder checked)
before any work: they appear whole or not at all, and bad input leaves earlier results as
they were. `run(args)` is the command line's thin wrapper.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from capture.markerset import MarkerSet
from capture.trajectories import MarkerTrajectories, check_rate
from jawcore import provenance
from jawcore.errors import InputError

from . import anatomy, filters, gaps, harmonics, jaw, muscles, workspace
from . import rest as rest_check
from .inputs import LoadedInput, RestSegment, default_out, in_memory, input_kind, load_input
from .paths import data_file
from .process_config import ProcessingConfig, apply_layer
from .process_settings import ProcessSettings, process_settings, provenance_fields  # noqa: F401 (re-exported)
from .progress import progress, stage

OUTPUT_FILES = ("markers.parquet", "jaw_pose_raw.parquet", "jaw_pose.parquet", "workspace.csv", "muscles.parquet")
RECORDING_FILE = "process.rrd"


# --- results ----------------------------------------------------------------------------------

@dataclass(frozen=True, kw_only=True)
class BodyFit:
    """Skull and mandible from their markers: the rest templates, the samples dropped as at odds
    with their body's shape ((F, M) bool), the gap fill, and the world poses of {H} and {M}."""

    templates: jaw.BodyTemplates
    dropped: np.ndarray
    filled: gaps.GapFill
    poses: jaw.BodyPoses


@dataclass(frozen=True, kw_only=True)
class JawMotion:
    """The jaw pose over time: time_s (F,) s; pose_raw, pose (F, 6) m, rad, before and after the
    smoothing (`smoothing` says which, in words); rest (F,) bool and the segment it came from,
    rest_rms_m: how far the markers leave one rigid shape there (worst frame, m; NaN unchecked);
    missing: stretches without a pose (first s, last s, frames); chewing_hz (NaN if none found);
    frame: how well the anatomical frame is known and what that costs (None for a marker set
    without positions: no anatomical frame)."""

    time_s: np.ndarray
    rate_hz: float
    pose_raw: np.ndarray
    pose: np.ndarray
    rest: np.ndarray
    rest_segment: RestSegment
    rest_rms_m: float
    missing: list[tuple[float, float, int]]
    chewing_hz: float
    smoothing: str
    frame: anatomy.FrameAccuracy | None


@dataclass(frozen=True, kw_only=True)
class MuscleLengths:
    """Muscle lengths (F, K) m from the pose `pose_used` (in words), each part's (F, P) m, a
    harmonic series per chewing cycle and one at the chewing frequency per muscle, and each
    muscle's length change."""

    muscle_set: muscles.MuscleSet
    lengths: np.ndarray
    pose_used: str
    part_lengths: np.ndarray
    fits: list[harmonics.CycleFit]
    global_fits: list[harmonics.HarmonicFit]
    changes: list[dict]

    @property
    def largest_change(self) -> dict:
        return muscles.largest_change(self.changes)


@dataclass(frozen=True, kw_only=True)
class ProcessResult:
    """Everything `jawlab process` computes: the loaded input, the settings it ran with, the
    bodies, the jaw motion, the workspace table (Table III layout), the muscles (None for a marker
    set without anatomical positions: no attachments to carry), the warnings
    (also on stderr and in every output's metadata), and the files written (none without out)."""

    input: LoadedInput
    settings: ProcessingConfig
    bodies: BodyFit
    jaw: JawMotion
    workspace: pd.DataFrame
    muscles: MuscleLengths | None
    warnings: tuple[str, ...]
    files: tuple[Path, ...] = ()

    @property
    def source(self) -> str:
        return self.input.source

    @property
    def marker_set(self) -> MarkerSet:
        return self.input.marker_set

    @property
    def markers(self) -> MarkerTrajectories:
        return self.input.markers


# --- settings ---------------------------------------------------------------------------------

def smooth(pose: np.ndarray, rate_hz: float, config: ProcessingConfig) -> tuple[np.ndarray, str]:
    """The configured smoothing of the pose and a one-line description of it."""
    if config.filter_method == "butterworth":
        if not config.butterworth_cutoff_hz < rate_hz / 2:
            raise InputError(f"filter.butterworth.cutoff_hz = {config.butterworth_cutoff_hz:g} Hz: must lie below "
                             f"the recording's Nyquist frequency, {rate_hz / 2:g} Hz")
        out = filters.butterworth(pose, config.butterworth_cutoff_hz, rate_hz, config.butterworth_order)
        return out, (f"zero-phase Butterworth, order {config.butterworth_order}, cutoff "
                     f"{config.butterworth_cutoff_hz:g} Hz (sosfiltfilt, each run between gaps on its own)")
    w = config.window_samples
    return filters.moving_average(pose, w), (
        f"centred moving average of {w} samples ({w / rate_hz:.3g} s at {rate_hz:g} Hz); at the ends and "
        f"next to gaps the window shrinks to the samples that exist")


def muscle_pose_of(pose_raw: np.ndarray, pose: np.ndarray, rate_hz: float,
                   config: ProcessingConfig) -> tuple[np.ndarray, str]:
    """The jaw pose the muscle lengths are computed from ([muscles] pose), and its description."""
    if config.muscle_pose == "smoothed":
        return pose, "the smoothed jaw pose (jaw_pose.parquet)"
    if config.muscle_pose == "lowpass" and config.muscle_lowpass_hz < 0.5 * rate_hz:
        low = filters.butterworth(pose_raw, config.muscle_lowpass_hz, rate_hz, config.muscle_lowpass_order)
        return low, (f"the raw jaw pose low-passed at {config.muscle_lowpass_hz:g} Hz (zero-phase Butterworth, "
                     f"order {config.muscle_lowpass_order})")
    return pose_raw, "the raw jaw pose (jaw_pose_raw.parquet)"


def _muscle_lengths(muscle_set: muscles.MuscleSet, muscle_pose: np.ndarray, muscle_source: str,
                    reference_point: np.ndarray, rest: np.ndarray, time_s: np.ndarray, chewing: float,
                    config: ProcessingConfig) -> MuscleLengths:
    Rm, tm = jaw.pose_to_transform(muscle_pose, reference_point)
    part_lengths = muscles.part_lengths(muscle_set, tm, Rm)
    lengths = muscles.combine_parts(muscle_set, part_lengths)
    bounds = harmonics.cycle_bounds(np.where(rest, 0.0, -muscle_pose[:, 2]), config.cycle_threshold)
    fits = [harmonics.fit_cycles(time_s, lengths[:, k], bounds, config.harmonics) for k in range(lengths.shape[1])]
    global_fits = [harmonics.fit_harmonics(time_s[~rest], lengths[~rest, k], chewing, config.harmonics)
                   for k in range(lengths.shape[1])]
    return MuscleLengths(muscle_set=muscle_set, lengths=lengths, pose_used=muscle_source, part_lengths=part_lengths,
                         fits=fits, global_fits=global_fits, changes=muscles.length_changes(muscle_set.muscle_names,
                                                                                             lengths))


def run_stages(loaded: LoadedInput, config: ProcessingConfig,
               muscle_set: muscles.MuscleSet | None = None) -> ProcessResult:
    """The stages on a loaded input (markers in the marker set's order)."""
    source, marker_set, markers = loaded.source, loaded.marker_set, loaded.markers
    muscle_set = muscle_set if muscle_set is not None else muscles.load_muscles(data_file("muscles.toml"))
    n = markers.n_frames
    if n < 2:
        raise InputError(f"{source}: {n} frame(s): nothing to process")
    rate = check_rate(markers.rate_hz, markers.time_s, source)
    time_s = markers.time_s

    stage(f"{source}: the rest segment")
    segment = loaded.rest
    if segment.auto:
        width = max(int(round(segment.duration_s * rate)), 2)
        first, spread = rest_check.stillest_window(markers.positions, marker_set.index("skull"),
                                                   marker_set.index("mandible"), width)
        start = float(time_s[first] - time_s[0]) - 0.5 / rate  # half a frame early: exactly `width` frames
        segment = RestSegment(start_s=max(start, 0.0), duration_s=width / rate, auto=True,
                              origin=f"--rest auto: the stillest {width / rate:g} s window of the record "
                                     f"(skull-mandible marker distances vary by {spread * 1e3:.3f} mm SD)")
    rest = jaw.rest_mask(time_s, segment.start_s, segment.duration_s)
    if not rest.any():
        raise InputError(f"{source}: the rest segment {segment.start_s:g}-{segment.start_s + segment.duration_s:g} s "
                         f"(from {segment.origin}) holds no frame of the record ({time_s[-1] - time_s[0]:.3f} s)")
    fit = None
    if config.rest_check or segment.auto:
        fit = rest_check.check_rest(markers.positions, time_s, rest, config.rest_max_rms_mm * 1e-3, source,
                                    segment.origin, marker_set.names)

    stage(f"{source}: bodies from the rest segment")
    templates = jaw.body_templates(markers.positions, marker_set, rest, source)
    max_residual = config.max_fit_residual_mm * 1e-3
    consistent, dropped = jaw.reject_inconsistent(markers.positions, marker_set, templates, max_residual)

    stage(f"{source}: filling gaps")
    bodies = {b: [marker_set.names[i] for i in marker_set.index(b)] for b in ("skull", "mandible")}
    filled = gaps.fill_gaps(consistent, marker_set.names, bodies,
                            max(int(round(config.max_interpolated_s * rate)), 0), config.interpolation,
                            config.rigid_fill, config.max_donors, config.max_donor_sd_mm * 1e-3,
                            config.max_edge_jump_mm * 1e-3, config.max_donor_residual_mm * 1e-3, rate_hz=rate)

    stage(f"{source}: fitting skull and mandible")
    weights = jaw.fit_weights(markers.confidence, filled.source == gaps.SEEN, config.filled_weight)
    poses = jaw.body_poses(filled.positions, marker_set, templates, weights, max_residual_m=max_residual)
    R, t = jaw.relative_transform(poses)
    pose_raw = jaw.jaw_pose(R, t, templates.reference_point)
    missing = jaw.missing_stretches(pose_raw, time_s)
    if np.isnan(pose_raw).all():
        raise InputError(f"{source}: the skull or the mandible cannot be fitted in any frame")
    frame = anatomy.frame_accuracy(marker_set, templates.anatomy_rms_m, R, t) if marker_set.anatomical else None

    stage(f"{source}: smoothing")
    warnings = []
    # Chewing cycles from the incisor's downward displacement: every stroke opens the mouth.
    chewing = filters.chewing_frequency(-pose_raw[~rest, 2], rate, config.chewing_band_hz, config.cycle_threshold)
    pose, description = smooth(pose_raw, rate, config)
    if config.filter_method == "moving_average":
        warning = filters.attenuation_warning(config.window_samples, rate, chewing, config.max_attenuation,
                                              config.chewing_band_hz)
        if warning:
            warnings.append(warning)
        if config.window_samples != config.paper_window_samples and np.isfinite(chewing):
            description += "; " + filters.window_note(config.paper_window_samples, rate, chewing, "the paper's")

    stage(f"{source}: workspace and muscles")
    table = workspace.workspace(pose, source)
    lengths = None
    if marker_set.anatomical:  # muscle attachments live in the anatomical frame
        muscle_pose, muscle_source = muscle_pose_of(pose_raw, pose, rate, config)
        lengths = _muscle_lengths(muscle_set, muscle_pose, muscle_source, templates.reference_point, rest, time_s,
                                  chewing, config)
    motion = JawMotion(time_s=time_s, rate_hz=rate, pose_raw=pose_raw, pose=pose, rest=rest, rest_segment=segment,
                       rest_rms_m=np.nan if fit is None else fit.worst_m,
                       missing=missing, chewing_hz=chewing, smoothing=description, frame=frame)
    return ProcessResult(input=loaded, settings=config,
                         bodies=BodyFit(templates=templates, dropped=dropped, filled=filled, poses=poses),
                         jaw=motion, workspace=table, muscles=lengths, warnings=tuple(warnings))


def process_markers(markers: MarkerTrajectories, marker_set: MarkerSet, muscle_set: muscles.MuscleSet | None,
                    config: ProcessingConfig, source: str, rest_s: tuple[float, float] | None = None,
                    marker_set_source: str = "") -> ProcessResult:
    """The stages on labelled 3D markers in memory (any order of names; the set's markers must
    be there); `rest_s` (start, duration) s, default the settings' [rest]."""
    loaded = in_memory(markers, marker_set, source, rest=rest_s, config=config, marker_set_source=marker_set_source)
    return run_stages(loaded, config, muscle_set)


# --- the function and the command -------------------------------------------------------------

def process(source: str | Path | LoadedInput, *, out: str | Path | None = None, config: str | Path | None = None,
            overrides: Mapping | None = None, set: Iterable[str] = (), markers: str | Path | None = None,
            labels: str | Path | None = None, rest=None, recording: bool = True,
            overwrite: bool = False) -> ProcessResult:
    """Process one input (see the module docstring); with `out`, write the outputs there as one
    set (OUTPUT_FILES, and process.rrd when `recording`). `source` may also be a LoadedInput
    (markers in memory): then `markers`, `labels` and `rest` must be None. `set`: "TABLE.KEY=VALUE"
    strings as `--set` takes them (e.g. ["filter.window_samples=9"]); `overrides` the same as a
    nested dict ({"filter": {"window_samples": 9}}).

    Returns a ProcessResult (F frames, M markers, K muscles):
      .markers.positions (F, M, 3) m, .markers.time_s (F,) s: the labelled 3D markers;
      .jaw.time_s (F,) s; .jaw.pose_raw, .jaw.pose (F, 6): the mandible in the skull frame from
        rest, before and after the smoothing: x, y, z of the reference point (lower incisor) in m,
        rx, ry, rz extrinsic x-y-z Euler angles in rad (NaN where no pose);
      .workspace: Table III's table, rows "min", "max", columns x_mm y_mm z_mm rx_deg ry_deg rz_deg
        (what workspace.csv holds);
      .muscles.lengths (F, K) m (None for a marker set without anatomical positions);
      .warnings (also on stderr and in the files), .files (the paths written; none without `out`).

    Raises InputError (one line naming the file or option) on bad input; nothing is written then.
    """
    from jawcore.atomic import ResultSet

    from .process_report import report_lines, write_outputs

    set = tuple(set)
    if isinstance(source, LoadedInput):
        if markers is not None or labels is not None or rest is not None:
            raise InputError("markers, labels and rest are options of an input read from a file")
        settings = process_settings(None, config=config, overrides=overrides, set=set)
        config_ = settings.config
        if source.settings:
            config_ = apply_layer(config_, source.settings, source.settings_source or source.source)
    else:
        input_kind(source)
        settings = process_settings(source, config=config, overrides=overrides, set=set, markers=markers,
                                    labels=labels, rest=rest)
        config_ = settings.config
    names = [*OUTPUT_FILES, *([RECORDING_FILE] if recording else [])]  # (muscles.parquet only with anatomy)
    result_set = ResultSet(out, "process", expected=names, overwrite=overwrite) if out is not None else None
    try:
        loaded = source if isinstance(source, LoadedInput) else load_input(
            source, config_, markers=settings.markers, labels=settings.labels, rest=rest, progress=progress)
        result = run_stages(loaded, config_)
        if result_set is None:
            return result
        # Every output records the settings and the inputs' content (jawcore.provenance); the inputs
        # are hashed after a calibration this run wrote into a session.
        with provenance.scope(**provenance_fields(source, settings, config)):
            stage(f"writing {out}")
            write_outputs(result, result_set.root)
            if recording:
                from .rerun_log.session import process_recording

                stage(f"writing {Path(out) / RECORDING_FILE}")
                process_recording(result_set.path(RECORDING_FILE), result, loaded.session, loaded.pixels,
                                  report_lines(result))
            files = result_set.commit(manifest={"source": str(loaded.source), "settings_sha256": settings.digest(),
                                                "processing_layers": list(config_.layers),
                                                "warnings": list(result.warnings)})
    except BaseException:
        if result_set is not None:
            result_set.abort()
        raise
    return dataclasses.replace(result, files=tuple(files))


def _options(args) -> dict:
    """The process options of parsed arguments (a namespace that lacks one leaves it unset)."""
    get = lambda name, default=None: getattr(args, name, default)
    return {"config": get("config"), "set": tuple(get("set") or ()), "markers": get("markers"),
            "labels": get("labels"), "rest": get("rest")}


def _write_options(args) -> dict:
    return {"overwrite": bool(getattr(args, "overwrite", False))}


def run(args) -> int:
    from .process_report import report_lines

    source = Path(args.session)
    options = _options(args)
    if getattr(args, "show_config", False):
        settings = process_settings(source, **options)
        print(settings.config.toml(), end="")
        return 0
    input_kind(source)
    out = Path(args.out) if getattr(args, "out", None) is not None else default_out(source)
    result = process(source, out=out, **options, **_write_options(args))
    from .rerun_log.recording import open_hint

    report = report_lines(result)
    for line in report:
        print(line)
    sys.stdout.flush()
    for warning in result.warnings:
        print(f"jawlab process: warning: {warning}", file=sys.stderr)
    print(f"written: {', '.join(str(p) for p in result.files if p.name != '.jawlab-set.json')}")
    rrd = out / RECORDING_FILE
    if rrd in result.files:
        print(open_hint(rrd))
    sys.stdout.flush()
    return 0
