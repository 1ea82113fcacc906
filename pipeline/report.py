"""`jawlab report DIR [--out FOLDER]`: a page a person reads, from the outputs on disk.

DIR is any folder jawlab wrote into: a `process` output folder, a `replay` one, a study's
or the demo's (every process and replay output below DIR is found). The report is a
self-contained HTML page (inline style, no script, nothing fetched from a network) with
PNG figures beside it, FOLDER/report.html and FOLDER/figures/*.png (FOLDER defaults to
DIR/report), written as one set (jawcore.atomic.ResultSet):

- for each processed recording: its workspace beside Table III, the six DOF raw and
  smoothed, the incisor's path in 3D (Fig. 9), the muscle lengths with their harmonic
  fits (Fig. 11), calibration quality, gaps and frames without a pose, every warning its
  files carry, and the provenance they record;
- for each robot run: force and z over time; pure impedance beside fuzzy (Figs. 12-14);
- for a study (DIR/study/study.json): its inputs and failures, the per-subject,
  per-group and pooled tables beside Table III with their members, the muscle summaries.

Each recording's section is drawn from its folder alone (`process_part`): a study's
workers draw their own inputs' sections beside each other and hand them to `report`
(`parts`), which assembles the page; a part is used only for the outputs it was drawn
from (their set manifest's digest). The report keeps its sections (SECTIONS): the next
report into the same folder reuses those whose outputs are unchanged, drawn by the same
jawlab (version, commit, and this code); any other section is drawn anew.
"""

from __future__ import annotations

import hashlib
import html
import io
import json
import re
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from jawcore import provenance
from jawcore.atomic import MANIFEST, ResultSet, check_output_folder
from jawcore.errors import InputError

from . import report_figures as figs
from .files import parquet_metadata, read_parquet, write_json
from .harmonics import CycleFit
from .progress import stage
from .tables import read_workspace_csv
from .workspace import PAPER_TABLE_III, SIGN_NOTE, paper_table, pool

REPORT_FILE = "report.html"
FIGURES = "figures"
#: Each recording's section as drawn (its HTML, figures, and the outputs it shows), for the
#: next report of the same folder to reuse where those outputs are unchanged.
SECTIONS = "sections.json"
#: The study's own files, in its folder STUDY_OUT/study/ (pipeline.study writes them).
STUDY_SUMMARY = "study.json"


@dataclass
class ProcessOutput:
    """What `jawlab process` wrote into one folder, as read back."""

    folder: Path
    name: str
    raw: pd.DataFrame
    smooth: pd.DataFrame
    meta: dict
    workspace: pd.DataFrame
    muscles: pd.DataFrame | None                  # None: no muscles.parquet (no anatomical frame)
    muscles_meta: dict
    markers: pd.DataFrame
    markers_meta: dict
    cameras: dict[str, float] | None = None       # camera -> RMS reprojection px of its calibration
    calibration_note: str = ""
    warnings: list[str] = field(default_factory=list)
    provenance: dict | None = None


@dataclass
class ReplayOutput:
    folder: Path
    name: str
    table: pd.DataFrame
    metrics: dict


@dataclass
class Report:
    """What `jawlab report` wrote: the page, its figures, and what it covered."""

    html: Path
    figures: list[Path]
    processed: list[str]
    replays: list[str]
    warnings: list[str]


# --- reading the outputs -------------------------------------------------------------------------

def find_outputs(root: Path, skip: Path | None = None) -> tuple[list[Path], list[Path]]:
    """The process output folders (jaw_pose.parquet and workspace.csv) and replay output
    folders (replay.parquet and metrics.json) at or below `root`, sorted; hidden folders and
    `skip` (the report's own folder) left out."""
    processed, replays = [], []
    folders = [root] + sorted(p for p in root.rglob("*") if p.is_dir())
    for d in folders:
        rel = d.relative_to(root).parts
        if any(part.startswith(".") for part in rel) or (skip is not None and (d == skip or skip in d.parents)):
            continue
        if (d / "jaw_pose.parquet").is_file() and (d / "workspace.csv").is_file():
            processed.append(d)
        if (d / "replay.parquet").is_file() and (d / "metrics.json").is_file():
            replays.append(d)
    return processed, replays


def _name(root: Path, folder: Path) -> str:
    """An output's name in the report: its path below `root`; '' for DIR itself (then named by
    what it was made from)."""
    return "" if folder == root else folder.relative_to(root).as_posix()


def _json(meta: dict, key: str, default):
    try:
        return json.loads(meta[key]) if key in meta else default
    except ValueError:
        return default


def _calibration(meta: dict, record: dict | None) -> tuple[dict[str, float] | None, str]:
    """Each camera's RMS reprojection error from the session's calibration report, found
    through the input the outputs record (provenance) or their `source`."""
    paths = [Path(i["path"]) for i in (record or {}).get("inputs", [])] + [Path(meta.get("source", ""))]
    for session in paths:
        report = session / "calibration" / "report.json"
        if report.is_file():
            doc = json.loads(report.read_text())
            return {c: float(v["rms_px"]) for c, v in doc.get("cameras", {}).items()}, str(report)
    if any(p.is_file() for p in paths):
        return None, f"markers read from {paths[0].name if paths else 'a file'}: no camera calibration"
    return None, "the session's calibration report was not found (moved?)"


def read_process_output(folder: Path, name: str) -> ProcessOutput:
    smooth = read_parquet(folder / "jaw_pose.parquet")
    meta = parquet_metadata(folder / "jaw_pose.parquet")
    markers = read_parquet(folder / "markers.parquet")
    markers_meta = parquet_metadata(folder / "markers.parquet")
    has_muscles = (folder / "muscles.parquet").is_file()
    muscles = read_parquet(folder / "muscles.parquet") if has_muscles else None
    muscles_meta = parquet_metadata(folder / "muscles.parquet") if has_muscles else {}
    record = _json(meta, "provenance", None)
    warnings: list[str] = []
    for m in (meta, markers_meta, muscles_meta):
        warnings += [w for w in _json(m, "warnings", []) if w not in warnings]
    cameras, note = _calibration(meta, record)
    return ProcessOutput(folder, name or Path(meta.get("source", "")).name or folder.resolve().name,
                         read_parquet(folder / "jaw_pose_raw.parquet"), smooth, meta,
                         read_workspace_csv(folder / "workspace.csv"), muscles, muscles_meta, markers, markers_meta,
                         cameras, note, warnings, record)


def read_replay_output(folder: Path, name: str) -> ReplayOutput:
    try:
        metrics = json.loads((folder / "metrics.json").read_text())
    except ValueError as exc:
        raise InputError(f"{folder / 'metrics.json'}: not valid JSON ({exc})") from None
    return ReplayOutput(folder, name, read_parquet(folder / "replay.parquet"), metrics)


def harmonic_fits(out: ProcessOutput) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """Each muscle's per-cycle harmonic series (muscles.parquet metadata) evaluated at its
    samples, mm, and its R²."""
    t = out.muscles["time_s"].to_numpy()
    curves, r2 = {}, {}
    for name, f in _json(out.muscles_meta, "harmonic_fits", {}).items():
        fit = CycleFit(int(f["harmonics"]), np.asarray(f["cycle_starts_s"], float),
                       np.asarray(f["cycle_periods_s"], float),
                       np.asarray(f["coefficients_mm"], float).reshape(len(f["cycle_starts_s"]), -1),
                       float(f["r2"]), np.asarray(f["r2_cycles"], float))
        curve = fit(t)
        if name in out.muscles:
            curve[~np.isfinite(out.muscles[name].to_numpy(float))] = np.nan  # no fit drawn where no length
        curves[name], r2[name] = curve, fit.r2
    return curves, r2


# --- the page ------------------------------------------------------------------------------------

_STYLE = """body{font-family:system-ui,sans-serif;max-width:1180px;margin:2em auto;padding:0 1em;color:#222}
h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}h3{margin-top:1.5em}
table{border-collapse:collapse;margin:.6em 0;font-size:.9em}td,th{border:1px solid #ccc;padding:.2em .6em;
text-align:right}th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}
img{max-width:100%;border:1px solid #eee;margin:.4em 0}.warn{color:#a61e4d}.fail{color:#c92a2a}
.note{color:#555;font-size:.9em}code{background:#f5f5f5;padding:0 .2em}"""


def _esc(text) -> str:
    return html.escape(str(text))


def _table(frame: pd.DataFrame, digits: int = 2) -> str:
    return frame.to_html(float_format=lambda v: f"{v:.{digits}f}", border=0, na_rep="-", escape=True)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-") or "output"


class _Page:
    """The HTML body and the figures (PNG bytes by their path in the report), in memory until
    the report's set writes them."""

    def __init__(self):
        self.parts: list[str] = []
        self.figures: dict[str, bytes] = {}

    def add(self, text: str) -> None:
        self.parts.append(text)

    def figure(self, fig, name: str, caption: str) -> None:
        rel = f"{FIGURES}/{_slug(name)}.png"
        self._add_figure(rel, _png(fig))
        self.add(f'<figure><img src="{_esc(rel)}" alt="{_esc(caption)}"><figcaption class="note">{_esc(caption)}'
                 f"</figcaption></figure>")

    def include(self, part: "ProcessPart") -> None:
        """A recording's section drawn elsewhere (process_part), in its place on this page."""
        for rel, png in part.figures.items():
            self._add_figure(rel, png)
        self.add(part.html)

    def _add_figure(self, rel: str, png: bytes) -> None:
        if rel in self.figures:
            raise ValueError(f"figure {rel} written twice")
        self.figures[rel] = png


def _png(fig) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    return buffer.getvalue()


@dataclass(frozen=True, kw_only=True)
class ProcessPart:
    """One processed recording's section of the page, drawn from its folder (process_part):
    its HTML, its figures (PNG bytes by their path in the report), and what the rest of the
    page takes from it (its workspace table and warnings). `manifest` is the digest of the
    folder's result-set manifest when it was drawn: a part is used only for those outputs."""

    name: str
    manifest: str | None
    html: str
    figures: dict[str, bytes]
    workspace: pd.DataFrame
    warnings: list[str]


def _manifest_digest(folder: Path) -> str | None:
    """The digest of the result-set manifest in `folder` (it changes with every set written
    there), None without one."""
    try:
        return hashlib.sha256((folder / MANIFEST).read_bytes()).hexdigest()
    except OSError:
        return None


#: matplotlib shares its fonts between figures: one figure drawn at a time in a process (a Dask
#: worker may run several tasks in threads).
_DRAWING = threading.Lock()


def process_part(folder: str | Path, name: str) -> ProcessPart:
    """The section of the page for the process outputs in `folder`, named `name` (its path
    below the report's DIR): read and drawn here, so that a study's workers draw their own
    inputs' figures side by side (pipeline.study_jobs) and the report only assembles them."""
    folder = Path(folder)
    manifest = _manifest_digest(folder)
    out = read_process_output(folder, name)
    page = _Page()
    with _DRAWING:
        _process_section(page, out)
    return ProcessPart(name=out.name, manifest=manifest, html="\n".join(page.parts), figures=page.figures,
                       workspace=out.workspace, warnings=out.warnings)


def _provenance_lines(record: dict | None) -> str:
    if not record:
        return '<p class="note">These files record no provenance (written by a jawlab before 0.1 provenance).</p>'
    commit = record.get("git_commit") or "not from a checkout"
    if record.get("git_dirty"):
        commit += " (with uncommitted changes)"
    files = sum(len(i.get("files", {})) for i in record.get("inputs", []))
    # How and when the run was started (provenance.RUN_FIELDS) in a span of its own: the rest
    # of the page is the same for the same results.
    return (f'<p class="note">jawlab {_esc(record.get("jawlab_version"))}, commit {_esc(commit)}; '
            f'<span class="run"><code>{_esc(" ".join(record.get("command_line", [])))}</code> at '
            f'{_esc(record.get("started_at"))}</span>; settings {_esc(record.get("settings_hash"))}; '
            f'{files} input files hashed.</p>')


def _process_section(page: _Page, out: ProcessOutput) -> None:
    page.add(f"<h2>{_esc(out.name)}</h2>")
    page.add(f'<p class="note">{_esc(out.meta.get("source", ""))}: {len(out.raw)} samples at '
             f'{_esc(out.meta.get("rate_hz", "?"))} Hz; smoothing: {_esc(out.meta.get("smoothing", ""))}; '
             f'chewing at {_esc(out.meta.get("chewing_hz", "?"))} Hz.</p>')
    page.add(_provenance_lines(out.provenance))
    if out.warnings:
        page.add("<h3>Warnings</h3><ul>" + "".join(f'<li class="warn">{_esc(w)}</li>' for w in out.warnings) + "</ul>")
    page.add("<h3>Workspace beside the paper's Table III</h3>")
    table = pd.concat({out.name: out.workspace, "paper Table III (as printed)": PAPER_TABLE_III,
                       "paper, y-rotation flipped into ours": paper_table("ours")})
    page.add(_table(table) + f'<p class="note">{_esc(SIGN_NOTE)}</p>')
    page.figure(figs.workspace_figure({out.name: out.workspace}, paper_table("ours"), "paper (our sign)"),
                f"{out.name}-workspace", "Range of each DOF (smoothed pose), beside Table III in our sign convention")
    page.add("<h3>Jaw pose</h3>")
    rest = _json(out.meta, "rest_segment_s", None)
    page.figure(figs.dof_figure(out.raw, out.smooth, rest), f"{out.name}-dof",
                "The six DOF of the mandible relative to the skull, raw (grey) and smoothed (blue); rest segment "
                "green, frames without a pose red")
    page.figure(figs.incisor_path_figure(out.smooth, out.workspace, out.meta.get("reference_name", "reference point")),
                f"{out.name}-incisor-path", "The incisor's path in 3D (as the paper's Fig. 9) in its workspace box")
    page.add("<h3>Muscle lengths</h3>")
    if out.muscles is None:
        page.add('<p class="note">No muscle lengths: the marker set places no anatomical frame.</p>')
    else:
        curves, r2 = harmonic_fits(out)
        page.figure(figs.muscles_figure(out.muscles, curves, r2), f"{out.name}-muscles",
                    "Muscle lengths and their harmonic series per chewing cycle (Fig. 11); "
                    f"{out.muscles_meta.get('pose', '')}")
    page.add("<h3>Calibration, gaps and frames without a pose</h3>")
    page.figure(figs.calibration_figure(out.cameras, out.markers), f"{out.name}-calibration",
                f"Calibration quality ({out.calibration_note}) and each marker's reprojection error and coverage")
    page.figure(figs.gaps_figure(out.markers, out.raw), f"{out.name}-gaps",
                "Markers seen per frame and frames with a jaw pose")
    gaps = _json(out.markers_meta, "gaps", [])
    missing = _json(out.meta, "missing", [])
    items = [f"gaps: {g}" for g in gaps] + [f"no jaw pose from {a:.3f} to {b:.3f} s ({n} frames)" for a, b, n in missing]
    page.add("<ul>" + "".join(f"<li>{_esc(i)}</li>" for i in items) + "</ul>" if items
             else '<p class="note">No gaps; a jaw pose in every frame.</p>')
    views = _json(out.markers_meta, "views", [])   # a session's: how each view of each marker was weighed
    if views:
        page.add("<h3>Views down-weighted or dropped</h3><pre>" + _esc("\n".join(views)) + "</pre>")


def _replay_sections(page: _Page, runs: list[ReplayOutput]) -> None:
    page.add("<h2>Robot runs</h2>")
    rows = []
    for run in runs:
        m = run.metrics
        rows.append({"run": run.name, "scenario": m.get("scenario"), "control": m.get("control"),
                     "final force (N)": m.get("final_force_n"), "reference (N)": m.get("reference_force_n"),
                     "steady-state error (N)": m.get("steady_state_error_n"), "overshoot (%)": m.get("overshoot_pct"),
                     "settling (s)": m.get("settling_time_s"), "RMS error (N)": m.get("rms_error_n"),
                     "peak (N)": m.get("peak_force_n")})
    page.add(_table(pd.DataFrame(rows).set_index("run"), 4))
    if len(runs) > 1:
        page.figure(figs.force_comparison_figure([(r.name, str(r.metrics.get("control", "")), r.table) for r in runs]),
                    "robot-force-comparison", "Contact force of each run on one scale: pure impedance beside fuzzy "
                    "(the paper's Figs. 12-14)")
    for run in runs:
        page.add(f"<h3>{_esc(run.name)}</h3>")
        page.add(_provenance_lines(run.metrics.get("provenance")))
        page.figure(figs.replay_figure(run.table, f"{run.metrics.get('scenario')} ({run.metrics.get('control')})"),
                    f"{run.name}-robot", "Contact force against its reference, and the platform's z: reference, "
                    "modified reference (impedance filter) and actual")


def _study_section(page: _Page, folder: Path) -> None:
    summary = json.loads((folder / STUDY_SUMMARY).read_text())
    page.add(f"<h2>Study {_esc(summary.get('name', ''))}</h2>")
    done = [i for i in summary["inputs"] if i["status"] != "failed"]
    failed = [i for i in summary["inputs"] if i["status"] == "failed"]
    page.add(f"<p>{len(summary['inputs'])} inputs: {len(done)} processed, {len(failed)} failed.</p>")
    if failed:
        page.add("<h3>Failures</h3><ul>" + "".join(
            f'<li class="fail"><b>{_esc(i["id"])}</b>: {_esc(i["reason"])}</li>' for i in failed) + "</ul>")
    for key, title in (("pooled", "Pooled workspace beside Table III"), ("groups", "Workspace per group"),
                       ("subjects", "Workspace per subject")):
        csv = folder / f"workspace_{key}.csv"
        if not csv.is_file():
            continue
        table = pd.read_csv(csv, comment="#", index_col=[0, 1])
        page.add(f"<h3>{_esc(title)}</h3>" + _table(table))
    members = folder / "members.csv"
    if members.is_file():
        page.add("<h3>Members</h3>" + _table(pd.read_csv(members, comment="#", index_col=0)))
    groups = folder / "workspace_groups.csv"
    if groups.is_file():
        table = pd.read_csv(groups, comment="#", index_col=[0, 1])
        named = {g: table.loc[g] for g in pd.unique(table.index.get_level_values(0))}
        page.figure(figs.workspace_figure(named, paper_table("ours"), "paper (our sign)"), "study-workspace-groups",
                    "Each group's workspace beside Table III (our sign convention)")
    muscles = folder / "muscles_summary.csv"
    if muscles.is_file():
        summary_table = pd.read_csv(muscles, comment="#")
        page.add("<h3>Muscle lengths</h3>" + _table(summary_table.set_index(["id", "muscle"]), 3))
        page.figure(figs.muscle_summary_figure(summary_table), "study-muscles",
                    "Each input's muscle length range, by group")


def _drawn_by() -> str:
    """What draws the sections: jawlab's version and commit, and this code (a checkout's edits)."""
    h = hashlib.sha256(json.dumps([provenance.jawlab_version(), *provenance.git_commit()]).encode())
    for module in (__file__, figs.__file__):
        h.update(Path(module).read_bytes())
    return h.hexdigest()


def previous_parts(folder: str | Path, out: str | Path | None = None) -> dict[str, ProcessPart]:
    """The sections of the report already in `out` (default folder/report) that still show the
    outputs below `folder` as they are now (their set manifest unchanged, drawn by this jawlab),
    by their path below `folder`."""
    root = Path(folder)
    dest = Path(out) if out is not None else root / "report"
    try:
        doc = json.loads((dest / SECTIONS).read_text())
        if doc["drawn_by"] != _drawn_by():
            return {}
        parts = {}
        for s in doc["sections"]:
            where = root / s["folder"] if s["folder"] else root
            if s["set_manifest_sha256"] is None or s["set_manifest_sha256"] != _manifest_digest(where):
                continue
            parts[s["folder"]] = ProcessPart(
                name=s["name"], manifest=s["set_manifest_sha256"], html=s["html"],
                figures={rel: (dest / rel).read_bytes() for rel in s["figures"]},
                workspace=read_workspace_csv(where / "workspace.csv"), warnings=list(s["warnings"]))
        return parts
    except (OSError, ValueError, KeyError, TypeError, InputError):  # none, or not one this jawlab wrote
        return {}


def _parts(root: Path, processed: list[Path], given: Mapping[str, ProcessPart]) -> list[tuple[str, ProcessPart]]:
    """Each processed folder's part, by its path below `root`: the one given when drawn from the
    outputs that are there now, else drawn here."""
    parts = []
    for d in processed:
        name = _name(root, d)
        part = given.get(name)
        if part is None or part.manifest is None or part.manifest != _manifest_digest(d):
            stage(f"report: {name or d.name}")
            part = process_part(d, name)
        parts.append((name, part))
    return parts


def report(folder: str | Path, out: str | Path | None = None, *, parts: Mapping[str, ProcessPart] = {}) -> Report:
    """Write the report of the outputs at or below `folder` into `out` (default folder/report).
    `parts`: recordings' sections already drawn (process_part), by their path below `folder`."""
    root = Path(folder)
    if not root.is_dir():
        raise InputError(f"{root}: no such folder (give a folder jawlab wrote: process, replay, study or demo outputs)")
    dest = check_output_folder(Path(out) if out is not None else root / "report", "--out")
    processed, replays = find_outputs(root, skip=dest)
    study_dir = root / "study" if (root / "study" / STUDY_SUMMARY).is_file() else None
    if not processed and not replays and study_dir is None:
        raise InputError(f"{root}: holds no jawlab outputs (no jaw_pose.parquet with workspace.csv, no replay.parquet "
                         f"with metrics.json) at or below it")
    with ResultSet(dest, "report", expected=[REPORT_FILE], option="--out") as rs:
        drawn = _parts(root, processed, {**previous_parts(root, dest), **parts})
        sections = [p for _, p in drawn]
        runs = [read_replay_output(d, _name(root, d) or d.resolve().name) for d in replays]
        warnings = [f"{p.name}: {w}" for p in sections for w in p.warnings]
        title = root.resolve().name
        if study_dir is not None:
            title = "study " + str(json.loads((study_dir / STUDY_SUMMARY).read_text()).get("name", title))
        page = _Page()
        page.add(f"<h1>jawlab report: {_esc(title)}</h1>")
        page.add(f'<p class="note">Made from the files in <code>{_esc(root.resolve())}</code> by jawlab '
                 f"{_esc(provenance.jawlab_version())}: {len(sections)} processed recordings, {len(runs)} robot runs. "
                 f"Every figure is a PNG file in {FIGURES}/ beside this page.</p>")
        if warnings:
            page.add("<h2>Every warning</h2><ul>" + "".join(f'<li class="warn">{_esc(w)}</li>' for w in warnings)
                     + "</ul>")
        if study_dir is not None:
            _study_section(page, study_dir)
        if len(sections) > 1:
            tables = {p.name: p.workspace for p in sections}
            page.add("<h2>Workspace of every recording</h2>")
            page.figure(figs.workspace_figure({**tables, "pooled": pool(list(tables.values()))}, paper_table("ours"),
                                              "paper (our sign)"), "all-workspaces",
                        "Each recording's workspace and the pooled one, beside Table III (our sign convention)")
        for part in sections:
            page.include(part)
        if runs:
            _replay_sections(page, runs)
        text = (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>jawlab report: '
                f"{_esc(title)}</title><style>{_STYLE}</style></head><body>\n"
                + "\n".join(page.parts) + "\n</body></html>\n")
        for rel, png in page.figures.items():
            rs.path(rel).write_bytes(png)
        rs.path(REPORT_FILE).write_text(text, encoding="utf-8")
        write_json(rs.path(SECTIONS), {"drawn_by": _drawn_by(), "sections": [
            {"folder": name, "name": p.name, "set_manifest_sha256": p.manifest, "html": p.html,
             "figures": list(p.figures), "warnings": p.warnings} for name, p in drawn]})
        figures = list(page.figures)
    return Report(dest / REPORT_FILE, [dest / f for f in figures], [p.name for p in sections], [r.name for r in runs],
                  warnings)


def run(args) -> int:
    result = report(args.dir, args.out)
    print(f"report of {len(result.processed)} processed recordings and {len(result.replays)} robot runs, "
          f"{len(result.figures)} figures: {result.html}")
    for w in result.warnings:
        print(f"warning: {w}")
    return 0

