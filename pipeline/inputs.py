"""Every input `jawlab process` takes, as one loaded input: markers in the marker set's order,
the marker set and where it came from, the rest segment and where it came from, the
recording's events, and its own [processing] table.

Input kinds (`input_kind`):
- a session folder (videos and calibration; reconstructed by capture);
- a marker file of a motion-capture system, read by the reader registered for its
  suffix in `READERS` (C3D; TRC, QTM TSV, Vicon and Motive CSV through capture.formats;
  each reader gives the file's own labels and its events, and its rigid bodies where it
  has them: a file whose markers are not the marker set's but whose rigid bodies include
  the skull and the mandible (QTM 6DOF, Motive) is processed from the bodies' poses,
  pipeline/six_dof.py; their names: "skull" and "mandible", or as the label map says);
- a markers.parquet written by `jawlab process` before (it records the marker set, the
  rest segment and the [processing] table it was processed with).

Options honoured for every kind: `markers` (a marker-set TOML: which markers, on which
body), `labels` (a label map TOML, [labels] our_name = "their label", for marker files and
markers.parquet), `rest` ((start, duration) s, or "auto").

Where the rest segment comes from, first found: `rest`; a rest event in the file (label
[rest] event of the settings); the input's own (session.toml [rest], a markers.parquet's
recorded one); the settings' [rest] table.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from capture.markerset import MarkerSet, load_marker_set, parse_marker_set
from capture.trajectories import Event, MarkerTrajectories
from jawcore.errors import InputError
from jawcore.settings import read_toml

from .paths import DEFAULT_MARKER_SET
from .process_config import ProcessingConfig


@dataclass(frozen=True, kw_only=True)
class Recording:
    """What a marker-file reader gives: trajectories under the file's own labels, its events, and
    its rigid bodies (capture.formats.RigidBodies; None where the file has none)."""

    trajectories: MarkerTrajectories
    events: tuple[Event, ...] = ()
    bodies: object | None = None


def _read_c3d(path: Path) -> Recording:
    from capture.c3d import read_c3d_file

    traj, events = read_c3d_file(path)
    return Recording(trajectories=traj, events=tuple(events))


def _read_format(path: Path) -> Recording:
    from capture.formats import read_marker_file

    f = read_marker_file(path)
    return Recording(trajectories=f.markers, events=tuple(Event(label=label, time_s=t) for label, t in f.events),
                     bodies=f.bodies)


#: Marker-file readers by suffix (lower case): path -> Recording (a .csv is Vicon's or Motive's,
#: told apart by its first line).
READERS: dict[str, Callable[[Path], Recording]] = {".c3d": _read_c3d, ".trc": _read_format, ".tsv": _read_format,
                                                   ".csv": _read_format}


@dataclass(frozen=True, kw_only=True)
class RestSegment:
    """The rest segment: (start_s, duration_s) from the record's first frame, and where it came
    from in words. `auto`: to be found in the markers (the stillest window of duration_s)."""

    start_s: float
    duration_s: float
    origin: str
    auto: bool = False


@dataclass(kw_only=True)
class LoadedInput:
    """One input, loaded.

    source: the input as named; kind: "session", "markers" (a markers.parquet) or the
    marker file's suffix ("c3d", ...); markers: (F frames, the marker set's markers in its
    order); marker_set, marker_set_source: the set and where it came from; ignored: the
    file's markers the set does not use; rest: the rest segment; events: the file's events;
    settings, settings_source: the recording's own [processing] table and where it is;
    session, pixels: a session folder's description and its labelled 2D detections
    (F, C, M, 2) (None for other kinds); reconstruction: a session's
    capture.reconstruct.Reconstruction (how each view of each marker was weighed).
    """

    source: str
    kind: str
    markers: MarkerTrajectories
    marker_set: MarkerSet
    marker_set_source: str
    rest: RestSegment
    events: tuple[Event, ...] = ()
    ignored: tuple[str, ...] = ()
    settings: dict = field(default_factory=dict)
    settings_source: str = ""
    session: object | None = None
    pixels: np.ndarray | None = None
    reconstruction: object | None = None


# --- options ----------------------------------------------------------------------------------

def parse_rest(text: str | Sequence[float] | None, option: str = "--rest") -> tuple[float, float] | str | None:
    """`--rest START,DURATION` (s) as a pair, or "auto"; None when not given."""
    if text is None:
        return None
    if isinstance(text, str):
        if text.strip().lower() == "auto":
            return "auto"
        parts = text.split(",")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            values = []
    else:
        values = [float(v) for v in text]
    if len(values) != 2 or not all(np.isfinite(values)) or values[0] < 0 or values[1] <= 0:
        raise InputError(f"{option} {text!r}: expected START,DURATION in seconds (START >= 0, DURATION > 0), "
                         f"or auto")
    return values[0], values[1]


def input_kind(source: str | Path) -> str:
    """"session", "markers" or a marker file's suffix; InputError for anything else."""
    path = Path(source)
    if path.is_dir():
        return "session"
    if not path.exists():
        raise InputError(f"{path}: not found (no such file or folder)")
    suffix = path.suffix.lower()
    if suffix == ".parquet":
        return "markers"
    if suffix in READERS:
        return suffix[1:]
    kinds = ", ".join(sorted(s for s in READERS))
    raise InputError(f"{path}: not a session folder, a markers.parquet or a marker file ({kinds})")


def default_out(source: str | Path) -> Path:
    """Where `jawlab process` writes without --out: SESSION/out; a marker file's FILE/out (its name
    without the suffix); a markers.parquet's own folder when jawlab wrote it there as part of a
    set (processing it again replaces that set), else FOLDER/out."""
    from jawcore.atomic import read_manifest

    path = Path(source)
    kind = input_kind(path)
    if kind == "session":
        return path / "out"
    if kind == "markers":
        manifest = read_manifest(path.parent)
        return path.parent if manifest and path.name in manifest["files"] else path.parent / "out"
    return path.with_suffix("") / "out"


def own_settings(source: str | Path) -> tuple[str, dict]:
    """The recording's own [processing] table and where it is, without loading the recording."""
    path = Path(source)
    kind = input_kind(path)
    if kind == "session":
        from .session import SESSION_FILE

        file = path / SESSION_FILE
        if not file.is_file():
            raise InputError(f"{file}: no such file (not a session folder?)")
        return f"{file} [processing]", read_toml(file, "session file").get("processing", {}) or {}
    if kind == "markers":
        meta = _parquet_meta(path)
        try:
            table = json.loads(meta.get("processing", "{}"))
        except ValueError:
            raise InputError(f"{path}: metadata 'processing' is not JSON") from None
        return f"{path} (its recorded [processing])", table
    return "", {}


def _parquet_meta(path: Path) -> dict[str, str]:
    from .files import parquet_metadata

    try:
        return parquet_metadata(path)
    except Exception as exc:  # pyarrow raises several types for a file that is not Parquet
        raise InputError(f"{path}: not a readable Parquet file ({exc.__class__.__name__}: {exc})") from None


# --- loading ----------------------------------------------------------------------------------

def _marker_set(markers: str | Path | None, default: tuple[MarkerSet, str] | None) -> tuple[MarkerSet, str]:
    if markers is not None:
        return load_marker_set(markers), str(markers)
    if default is not None:
        return default
    return load_marker_set(DEFAULT_MARKER_SET), str(DEFAULT_MARKER_SET)


def recorded_marker_set(path: Path, meta: Mapping[str, str]) -> tuple[MarkerSet, str] | None:
    """The marker set a markers.parquet recorded (metadata 'marker_set_toml') and where it came
    from; None when it records none."""
    if meta.get("marker_set_toml") is None:
        return None
    return (parse_marker_set(meta["marker_set_toml"], f"{path} (metadata 'marker_set_toml')"),
            f"{meta.get('marker_set_source') or 'unknown'}, as recorded in {Path(path).name}")


def _rest_from_events(events: Sequence[Event], config: ProcessingConfig, source: str) -> RestSegment | None:
    label = config.rest_event.strip().lower()
    times = sorted(e.time_s for e in events if e.label.strip().lower() == label)
    if not times:
        return None
    if len(times) > 2:
        raise InputError(f"{source}: {len(times)} events labelled '{config.rest_event}'; one starts the rest "
                         f"segment, two bound it")
    if len(times) == 2:
        if not times[1] > times[0]:
            raise InputError(f"{source}: the two '{config.rest_event}' events are at the same time")
        return RestSegment(start_s=times[0], duration_s=times[1] - times[0],
                           origin=f"the events '{config.rest_event}' at {times[0]:.3f} and {times[1]:.3f} s")
    return RestSegment(start_s=times[0], duration_s=config.rest_duration_s,
                       origin=f"the event '{config.rest_event}' at {times[0]:.3f} s, for [rest] duration_s")


def _rest(rest, events, own: RestSegment | None, config: ProcessingConfig, source: str,
          first_time_s: float) -> RestSegment:
    asked = parse_rest(rest)
    if asked == "auto":
        return RestSegment(start_s=0.0, duration_s=config.rest_duration_s, origin="--rest auto", auto=True)
    if asked is not None:
        return RestSegment(start_s=asked[0], duration_s=asked[1], origin=f"--rest {asked[0]:g},{asked[1]:g}")
    # event times are on the file's clock; the rest segment counts from its first frame
    found = _rest_from_events(events, config, source)
    if found is not None:
        return RestSegment(start_s=max(found.start_s - first_time_s, 0.0), duration_s=found.duration_s,
                           origin=found.origin)
    if own is not None:
        return own
    return RestSegment(start_s=config.rest_start_s, duration_s=config.rest_duration_s,
                       origin="the settings' [rest] start_s, duration_s")


def map_onto(traj: MarkerTrajectories, marker_set: MarkerSet, mapping: Mapping[str, str],
             source: str) -> tuple[MarkerTrajectories, tuple[str, ...]]:
    """The file's markers renamed onto the marker set (each name looked up under its label in
    `mapping`, else itself; a "Subject:" prefix and case are ignored), and the file's labels
    the set does not use."""
    from capture.c3d import find_label, map_labels

    wanted = {name: mapping.get(name, name) for name in marker_set.names}
    mapped = map_labels(traj, wanted, marker_set.names, source)
    used = {find_label(traj.names, label) for label in wanted.values()}
    return mapped, tuple(n for i, n in enumerate(traj.names) if i not in used)


def load_input(source: str | Path, config: ProcessingConfig, *, markers: str | Path | None = None,
               labels: str | Path | None = None, rest=None, progress=None) -> LoadedInput:
    """Load `source` (any input kind) with the options (see the module docstring)."""
    path = Path(source)
    kind = input_kind(path)
    parse_rest(rest)  # a bad --rest is refused before any work
    label_map = dict(config.c3d_labels)
    if labels is not None:
        if kind == "session":
            raise InputError(f"--labels {labels}: a session folder's markers are named by its marker set; "
                             f"--labels maps the labels of a marker file")
        from capture.c3d import load_label_mapping

        label_map.update(load_label_mapping(labels))
    settings_source, settings = own_settings(path)
    if kind == "session":
        return _load_session(path, config, markers, rest, settings, settings_source, progress)
    if kind == "markers":
        from . import tables

        traj = tables.read_markers(path)
        meta = _parquet_meta(path)
        marker_set, ms_source = _marker_set(markers, recorded_marker_set(path, meta))
        own = None
        if meta.get("rest_s"):
            try:
                start, duration = (float(v) for v in json.loads(meta["rest_s"]))
            except (ValueError, TypeError):
                raise InputError(f"{path}: metadata 'rest_s' is not [start, duration]") from None
            own = RestSegment(start_s=start, duration_s=duration, origin=f"the rest segment recorded in {path.name}")
        events = tuple(Event(label=str(e[0]), time_s=float(e[1])) for e in json.loads(meta.get("events", "[]")))
        if labels is not None:
            mapped, ignored = map_onto(traj, marker_set, label_map, str(path))
        else:
            absent = [n for n in marker_set.names if n not in traj.names]
            if absent:
                raise InputError(f"{path}: has no marker{'s' if len(absent) > 1 else ''} {', '.join(absent)} "
                                 f"of the marker set (it has {', '.join(traj.names) or 'none'})")
            mapped = traj.select(list(marker_set.names))
            ignored = tuple(n for n in traj.names if n not in marker_set.names)
        return LoadedInput(source=str(path), kind=kind, markers=mapped, marker_set=marker_set,
                           marker_set_source=ms_source, ignored=ignored, events=events,
                           rest=_rest(rest, events, own, config, str(path), float(traj.time_s[0])),
                           settings=settings, settings_source=settings_source)
    recording = READERS["." + kind](path)
    marker_set, ms_source = _marker_set(markers, None)
    segment = _rest(rest, recording.events, None, config, str(path), float(recording.trajectories.time_s[0]))
    try:
        mapped, ignored = map_onto(recording.trajectories, marker_set, label_map, str(path))
    except InputError:
        if recording.bodies is None:
            raise
        mapped, ignored = _from_bodies(recording.bodies, marker_set, label_map, segment, str(path))
    return LoadedInput(source=str(path), kind=kind, markers=mapped, marker_set=marker_set,
                       marker_set_source=ms_source, ignored=ignored, events=recording.events, rest=segment)


def _from_bodies(bodies, marker_set: MarkerSet, label_map: Mapping[str, str], segment: RestSegment,
                 source: str) -> tuple[MarkerTrajectories, tuple[str, ...]]:
    """The marker set's markers carried by the file's skull and mandible bodies (six_dof), and
    the bodies left unused."""
    from capture.c3d import find_label

    from .jaw import rest_mask
    from .six_dof import virtual_markers

    names = {}
    for body in ("skull", "mandible"):
        i = find_label(bodies.names, label_map.get(body, body))
        if i is None:
            raise InputError(f"{source}: no marker of the marker set and no rigid body for the {body} "
                             f"('{label_map.get(body, body)}'; the file's bodies: {', '.join(bodies.names)}; "
                             f"name it in a label map: {body} = \"<body>\")")
        names[body] = bodies.names[i]
    if segment.auto:
        raise InputError(f"{source}: --rest auto needs markers; for rigid bodies give --rest START,DURATION")
    if not getattr(marker_set, "anatomical", True):
        raise InputError(f"{source}: the jaw pose from rigid bodies needs a marker set with anatomical positions "
                         f"(the skull body's frame is the anatomical frame)")
    rest = rest_mask(bodies.time_s, segment.start_s, segment.duration_s)
    markers = virtual_markers(bodies, names["skull"], names["mandible"], marker_set, rest, source)
    return markers, tuple(n for n in bodies.names if n not in names.values())


def _load_session(path: Path, config: ProcessingConfig, markers, rest, settings: dict, settings_source: str,
                  progress) -> LoadedInput:
    """A session folder: calibrated first when it has no calibration/cameras.toml (written there,
    as `jawlab calibrate` would), then reconstructed."""
    from capture.reconstruct import reconstruct_views

    from .progress import stage
    from .session import SESSION_FILE, load_session

    session = load_session(path)
    if not session.calibrated:
        from .calibrate_session import calibrate

        stage(f"{path}: calibrating")
        calibrate(session)
        session = load_session(path)
    marker_set, ms_source = _marker_set(markers, (session.marker_set, str(session.marker_set_path)))
    if markers is not None:
        absent = [n for n in marker_set.names if n not in session.marker_set.names]
        if absent:
            raise InputError(f"--markers {markers}: markers {', '.join(absent)} are not in the session's marker set "
                             f"{session.marker_set_path} (the videos are labelled by it)")
    stage(f"{path}: reconstructing markers")
    views = reconstruct_views(session, progress=progress)
    traj = views.trajectories
    order = [traj.names.index(n) for n in marker_set.names]
    own = None
    if session.rest_s is not None:
        own = RestSegment(start_s=session.rest_s[0], duration_s=session.rest_s[1],
                          origin=f"{path / SESSION_FILE} [rest]")
    return LoadedInput(source=str(path), kind="session", markers=traj.select(list(marker_set.names)),
                       marker_set=marker_set, marker_set_source=ms_source,
                       ignored=tuple(n for n in traj.names if n not in marker_set.names),
                       rest=_rest(rest, (), own, config, str(path), float(traj.time_s[0])),
                       settings=settings, settings_source=settings_source, session=session,
                       pixels=None if views.pixels is None else views.pixels[:, :, order], reconstruction=views)


def in_memory(markers: MarkerTrajectories, marker_set: MarkerSet, source: str, *, rest: tuple[float, float] | None,
              config: ProcessingConfig, marker_set_source: str = "") -> LoadedInput:
    """Markers already in memory (a study, a test) as a loaded input."""
    from .jaw import check_markers

    index = check_markers(markers.names, marker_set, source)
    own = None if rest is None else RestSegment(start_s=float(rest[0]), duration_s=float(rest[1]),
                                                 origin="given with the markers")
    traj = markers.select([markers.names[i] for i in index])
    return LoadedInput(source=source, kind="memory", markers=traj, marker_set=marker_set,
                       marker_set_source=marker_set_source,
                       ignored=tuple(n for n in markers.names if n not in marker_set.names),
                       rest=_rest(None, (), own, config, source, float(traj.time_s[0]) if traj.n_frames else 0.0))
