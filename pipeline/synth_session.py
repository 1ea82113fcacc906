"""`jawlab synth SUBJECT.toml --out SESSION`: render a synthetic session with its truth.

The subject file overrides data/synth.toml (the virtual rig's defaults), table by
table. The session folder is written whole or not at all (jawcore.atomic.ResultSet); onto a
folder with anything in it only with --overwrite, which replaces only what synth wrote:

    session.toml, videos/<cam>.mp4, calibration/<cam>.mp4
    markers.toml               the session's marker set: where the lab digitised the markers on
                               this subject (true positions + [face] digitising_error_mm, layout
                               "digitised"); with [face] digitise = false, the nominal set used
    truth/markers.parquet      true 3D marker centres, columns of markers.parquet
                               (reproj_px 0, n_views = cameras that truly see the marker)
    truth/jaw_pose.parquet     true jaw pose, columns of jaw_pose.parquet (DESIGN.md convention)
    truth/head_pose.parquet    the skull's anatomical frame in the world, same columns
    truth/visibility.parquet   frame, time_s, camera, marker, visible, occluded, cut_fraction, x_px,
                               y_px: whether each camera truly sees each marker, how much of it an
                               edge hides ([[render.cuts]]), and where (distorted pixels at
                               mid-exposure; also where it is hidden)
    truth/spurious.parquet     the reflections drawn: camera, first_frame, last_frame, x_px, y_px,
                               a_px, b_px (semi-axes)
    truth/board.parquet        per board frame: its pose (board -> world) and visible_<camera>
    truth/cameras.toml         the true rig (world = the board at calibration frame 0)
    truth/face.toml            where the markers really sit (placement error), anatomical frame
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from capture.markerset import load_marker_set, marker_set_toml
from capture.synth.session import SessionTruth, render_session
from capture.synth.subject import SubjectSpec, merge_subject, subject_spec
from jawcore.atomic import ResultSet
from jawcore.errors import InputError
from jawcore.settings import dumps, read_toml

from . import tables
from .files import write_parquet, write_text
from .paths import DATA_DIR
from .process_config import load_processing_config, with_overrides
from .progress import progress, stage

DEFAULTS = DATA_DIR / "synth.toml"


def _resolve(doc: dict, base: Path) -> dict:
    """Make the relative paths of a document absolute against its own folder."""
    doc = dict(doc)
    if isinstance(doc.get("marker_set"), str):
        doc["marker_set"] = str((base / doc["marker_set"]).resolve())
    motion = doc.get("motion")
    jm = motion.get("jaw_model") if isinstance(motion, dict) else None
    if isinstance(jm, dict) and isinstance(jm.get("folder"), str):
        doc["motion"] = dict(motion, jaw_model=dict(jm, folder=str((base / jm["folder"]).resolve())))
    return doc


def load_subject(path: str | Path, defaults: Path = DEFAULTS) -> tuple[SubjectSpec, Path]:
    """The subject file layered over the defaults (data/synth.toml), read strictly; and the
    marker-set path."""
    spec, ms_path, _ = _load_subject(path, defaults)
    return spec, ms_path


def _load_subject(path: str | Path, defaults: Path = DEFAULTS) -> tuple[SubjectSpec, Path, dict]:
    """`load_subject`, and the subject's [processing] table (checked as `jawlab process` will
    read it: a bad value stops the synth before it renders), {} when it has none."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such subject file")
    doc = read_toml(path, "subject file")
    base = read_toml(defaults, "virtual rig defaults file")
    name, seed, merged, processing = merge_subject(_resolve(base, defaults.parent), _resolve(doc, path.parent),
                                                   str(path))
    spec = subject_spec(name, seed, merged, str(path))
    if processing:
        with_overrides(load_processing_config(), processing, path)
    return spec, Path(merged["marker_set"]), processing


def session_toml(spec: SubjectSpec, subject_file: Path, processing: dict) -> str:
    """session.toml's text (tomli-w); `processing`: the subject's [processing] table (`_load_subject`)."""
    b = spec.board
    doc = {
        "subject": spec.subject, "rate_hz": spec.rate_hz, "cameras": list(spec.rig.names),
        "marker_set": "markers.toml",
        "rest": {"start_s": 0.0, "duration_s": spec.motion.rest_s},  # mouth closed
        "calibration": {"inner_corners": [b.columns, b.rows], "square_mm": b.square_m * 1e3,
                        "margin_squares": b.margin_squares, "fix_k3": True, "rate_hz": spec.calibration_rate_hz},
        "synthetic": {"subject_file": str(subject_file.resolve()), "seed": spec.seed, "duration_s": spec.duration_s},
    }
    if processing:  # how `jawlab process` treats this recording, over data/processing.toml (same tables)
        doc["processing"] = processing
    return (f"# Synthetic session rendered by `jawlab synth {subject_file.name}` (virtual rig; truth in truth/).\n"
            + dumps(doc))


def write_truth(folder: Path, truth: SessionTruth) -> None:
    """truth/ tables (see the module docstring)."""
    t = folder / "truth"
    conv = {"convention": "DESIGN.md: reference-point translation and x-y-z Euler angles from rest; "
                          "opening is +ry (the paper's Table III gives it as negative)"}
    tables.write_markers(t / "markers.parquet", truth.markers, {"source": "virtual rig truth"})
    tables.write_jaw_pose(t / "jaw_pose.parquet", truth.time_s, truth.jaw_pose, conv)
    tables.write_jaw_pose(t / "head_pose.parquet", truth.time_s, truth.head_pose,
                          {"convention": "skull anatomical frame -> world: p_w = R p + t, t in x/y/z_mm, "
                                        "R = Rz Ry Rx of rx/ry/rz_deg"})
    F, C, M = truth.visible.shape
    cams = truth.rig.names
    vis = pd.DataFrame({
        "frame": np.repeat(np.arange(F), C * M).astype(np.int64),
        "time_s": np.repeat(truth.time_s, C * M),
        "camera": np.tile(np.repeat(np.asarray(cams, dtype=object), M), F),
        "marker": np.tile(np.asarray(truth.markers.names, dtype=object), F * C),
        "visible": truth.visible.ravel(),
        "occluded": truth.occluded.ravel(),
        "cut_fraction": truth.cut.ravel(),
        "x_px": truth.pixels[..., 0].ravel(),
        "y_px": truth.pixels[..., 1].ravel(),
    })
    write_parquet(t / "visibility.parquet", vis, {"frame": "1", "time_s": "s", "camera": "1", "marker": "1",
                                                  "visible": "1", "occluded": "1", "cut_fraction": "1", "x_px": "px",
                                                  "y_px": "px"},
                  {"pixels": "distorted image coordinates at mid-exposure; pixel (row i, col j) centre = (j, i)"})
    sp = truth.spurious
    spur = pd.DataFrame({
        "camera": np.asarray([cams[int(c)] for c in sp[:, 0]], dtype=object),
        "first_frame": sp[:, 1].astype(np.int64), "last_frame": sp[:, 2].astype(np.int64),
        "x_px": sp[:, 3], "y_px": sp[:, 4], "a_px": sp[:, 5], "b_px": sp[:, 6],
    })
    write_parquet(t / "spurious.parquet", spur, {"camera": "1", "first_frame": "1", "last_frame": "1",
                                                 "x_px": "px", "y_px": "px", "a_px": "px", "b_px": "px"})
    board = tables.pose_to_frame(np.arange(len(truth.board_poses), dtype=float), truth.board_poses)
    board = board.rename(columns={"time_s": "frame"})
    board["frame"] = board["frame"].astype(np.int64)
    for c, name in enumerate(cams):
        board[f"visible_{name}"] = truth.board_visible[:, c]
    write_parquet(t / "board.parquet", board, {c: tables.POSE_UNITS.get(c, "1") for c in board.columns},
                  {"convention": "board -> world; world = board at frame 0"})
    write_text(t / "cameras.toml", truth.rig.to_toml({"world": "board frame at calibration frame 0",
                                                      "source": "virtual rig truth"}))
    lines = ["# Where the virtual rig put each marker (nominal + placement error), jawlab anatomical frame, mm",
             "# (x anterior, y left, z up), and the skin normal it used for visibility."]
    for name, body, p, n in zip(truth.face.names, truth.face.bodies, truth.face.positions, truth.face.normals):
        lines += ["", f"[markers.{name}]", f'body = "{body}"',
                  f"position_mm = [{', '.join(f'{v * 1e3:.4f}' for v in p)}]",
                  f"normal = [{', '.join(f'{v:.6f}' for v in n)}]"]
    write_text(t / "face.toml", "\n".join(lines) + "\n")


def synthesize(subject_file: str | Path, out: str | Path, overwrite: bool = False) -> SessionTruth:
    """Render the session of `subject_file` into `out` and return its truth.

    The session appears whole or not at all (jawcore.atomic.ResultSet). A folder with
    anything in it is refused unless `overwrite`; then only what `jawlab synth` wrote there
    before is replaced or removed, and everything else in it (notes, out/) is kept.
    """
    subject_file = Path(subject_file)
    spec, ms_path, processing = _load_subject(subject_file)
    marker_set = load_marker_set(ms_path)
    out = Path(out)
    total = spec.n_frames * len(spec.rig.names) + spec.calibration_frames * len(spec.rig.names)
    with ResultSet(out, "synth", overwrite=overwrite, refuse_nonempty=True) as rs:
        ticks = iter(progress(range(total), total, f"rendering {spec.subject}"))
        truth = render_session(spec, marker_set, rs.root, lambda: next(ticks, None))
        if spec.digitise:
            write_text(rs.path("markers.toml"), marker_set_toml(truth.digitised, (
                f"Marker set of session {spec.subject}: where the markers sit on this subject, digitised at set-up\n"
                f"(virtual rig: the true positions, truth/face.toml, off by {spec.digitising_error_m * 1e3:g} mm "
                f"per axis; nominal layout: {ms_path.name}).\nPositions in the jaw model's frame, mm.")))
        else:
            shutil.copyfile(ms_path, rs.path("markers.toml"))
        write_text(rs.path("session.toml"), session_toml(spec, subject_file, processing))
        stage(f"writing {out / 'truth'}")
        write_truth(rs.root, truth)
        stale = [p for p in (out / "calibration" / "cameras.toml", out / "calibration" / "report.json")
                 if p.exists() and rs.previous is not None]
    for p in stale:
        # a calibration of the previous rendering: it describes the previous rig
        print(f"jawlab synth: warning: {p}: kept from before this rendering (jawlab calibrate wrote it for the previous videos); "
             "run `jawlab calibrate` again before `jawlab process`", file=sys.stderr)
    return truth


def summary(out: str | Path, truth: SessionTruth) -> str:
    """The line `jawlab synth` prints for the session it rendered into `out`."""
    F, C, _ = truth.visible.shape
    seen2 = (truth.visible.sum(1) >= 2).mean()
    ms = read_toml(Path(out) / "markers.toml", "marker set").get("layout", "nominal")
    return (f"{out}: {F} frames x {C} cameras ({', '.join(truth.rig.names)}), "
            f"{len(truth.meta['cycles'])} chewing cycles; markers seen by >= 2 cameras in {100 * seen2:.1f} % "
            f"of marker-frames; {len(truth.spurious)} reflections; marker set {ms} (markers.toml)")


def run(args) -> int:
    truth = synthesize(args.subject, args.out, overwrite=args.overwrite)
    print(summary(args.out, truth))
    return 0
