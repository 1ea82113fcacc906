"""A study's own tables, from its inputs' outputs on disk (DIR/<id>/), into DIR/study/:

- workspace_subjects.csv, workspace_groups.csv: each subject's and each group's
  workspace (Table III layout), pooled over its inputs, with its members listed;
- workspace_pooled.csv: the pooled table over every input beside the paper's Table III
  (as printed, and with its y-rotation flipped into our sign), members listed;
- members.csv: every input, its subject, group, session, path and status;
- muscles_summary.csv: per input and muscle, rest length, range (mm, % of rest) and the
  R² of its per-cycle harmonic series; muscles_groups.csv: their mean and SD per group;
- study.json: the study's definition and every input's status, failure reason, seconds.

Written as one set (jawcore.atomic.ResultSet); when what decides them (each input's
status, reason and resume key, the study's definition) is what the set's manifest
records, nothing is rewritten.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from jawcore import provenance
from jawcore.atomic import ResultSet, read_manifest

from .files import parquet_metadata, write_json, write_text
from .muscles import length_changes
from .tables import WORKSPACE_COLUMNS, WORKSPACE_ROWS, read_muscles, read_workspace_csv
from .workspace import PAPER_TABLE_III, paper_table, pool


def _members_table(named: dict[str, list[tuple[str, pd.DataFrame]]]) -> pd.DataFrame:
    """Rows (name, min/max): each name's workspace pooled over its members, with their ids."""
    rows = []
    for name, members in named.items():
        pooled = pool([t for _, t in members])
        for bound in WORKSPACE_ROWS:
            rows.append({"name": name, "bound": bound, "members": ";".join(i for i, _ in members),
                         **pooled.loc[bound, list(WORKSPACE_COLUMNS)].to_dict()})
    return pd.DataFrame(rows).set_index(["name", "bound"])


def workspace_tables(done: Sequence) -> dict[str, pd.DataFrame]:
    """Per subject, per group and pooled workspace tables of the inputs in `done` (InputResults)."""
    tables = {r.input.id: read_workspace_csv(r.folder / "workspace.csv") for r in done}
    subjects: dict[str, list] = {}
    groups: dict[str, list] = {}
    for r in done:
        subjects.setdefault(r.input.subject, []).append((r.input.id, tables[r.input.id]))
        groups.setdefault(r.input.group, []).append((r.input.id, tables[r.input.id]))
    pooled = _members_table({"pooled": [(r.input.id, tables[r.input.id]) for r in done]})
    paper = []
    for label, table in (("paper Table III, as printed", PAPER_TABLE_III),
                         ("paper, y-rotation flipped into ours", paper_table("ours"))):
        for bound in WORKSPACE_ROWS:
            paper.append({"name": label, "bound": bound, "members": "Table III",
                          **table.loc[bound, list(WORKSPACE_COLUMNS)].to_dict()})
    return {"subjects": _members_table(subjects), "groups": _members_table(groups),
            "pooled": pd.concat([pooled, pd.DataFrame(paper).set_index(["name", "bound"])])}


def muscle_tables(done: Sequence) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(per input and muscle, per group and muscle) length summaries."""
    rows = []
    for r in done:
        _, names, lengths = read_muscles(r.folder / "muscles.parquet")
        fits = json.loads(parquet_metadata(r.folder / "muscles.parquet").get("harmonic_fits", "{}"))
        for change in length_changes(names, lengths):
            fit = fits.get(change["muscle"], {})
            rows.append({"id": r.input.id, "subject": r.input.subject, "group": r.input.group, **change,
                         "harmonic_r2": fit.get("r2", np.nan), "harmonics": fit.get("harmonics", np.nan)})
    summary = pd.DataFrame(rows, columns=["id", "subject", "group", "muscle", "rest_mm", "range_mm", "range_pct",
                                          "harmonic_r2", "harmonics"])
    grouped = (summary.groupby(["group", "muscle"], sort=False)
               .agg(inputs=("id", "count"), rest_mm=("rest_mm", "mean"), range_mm=("range_mm", "mean"),
                    range_mm_sd=("range_mm", "std"), range_pct=("range_pct", "mean"),
                    harmonic_r2_min=("harmonic_r2", "min")))
    return summary, grouped


def _status(result) -> str:
    """An input's status in the study's files: processed (its outputs are there, made now or
    before) or failed; whether this run made them is the run's, not the study's."""
    return "failed" if result.status == "failed" else "processed"


def _csv(path: Path, table: pd.DataFrame, index: bool = True) -> None:
    """A study table as CSV, its first line the provenance comment (as workspace.csv)."""
    write_text(path, provenance.csv_header() + table.to_csv(float_format="%.4f", index=index))


def study_key(study, results: Sequence) -> str:
    """What decides the study's own files: its definition and each input's status and result."""
    return provenance.digest({
        "name": study.name, "source": str(Path(study.source).resolve()),
        "inputs": [{"id": r.input.id, "subject": r.input.subject, "group": r.input.group,
                    "session": r.input.session, "path": str(r.input.path),
                    "status": _status(r), "reason": r.reason, "key": r.key}
                   for r in results]})


def write_study_set(folder: Path, study, results: Sequence, record: provenance.Provenance) -> bool:
    """Write the study's tables into `folder` as one set, unless its manifest already records
    the same study key; returns whether anything was written."""
    key = study_key(study, results)
    manifest = read_manifest(folder) if folder.is_dir() else None
    if manifest is not None and manifest.get("study_key") == key and all((folder / f).exists()
                                                                           for f in manifest["files"]):
        return False
    done = [r for r in results if r.status != "failed"]
    definition = {"name": study.name, "source": str(study.source), "config": str(study.config or ""),
                  "settings": study.settings, "inputs": [{"id": r.input.id, "settings": r.input.settings}
                                                         for r in results]}
    with provenance.scope(record, settings=definition, inputs=()):
        rs = ResultSet(folder, "study", option="--out")
        try:
            _write_tables(rs, study, results, done)
            rs.commit(manifest={"study_key": key})
        except BaseException:
            rs.abort()
            raise
    return True


def _write_tables(rs: ResultSet, study, results: Sequence, done: Sequence) -> None:
    members = pd.DataFrame([{"id": r.input.id, "subject": r.input.subject, "group": r.input.group,
                             "session": r.input.session, "path": str(r.input.path), "status": _status(r),
                             "reason": r.reason} for r in results]).set_index("id")
    _csv(rs.path("members.csv"), members)
    if done:
        for name, table in workspace_tables(done).items():
            _csv(rs.path(f"workspace_{name}.csv"), table)
        summary, grouped = muscle_tables(done)
        _csv(rs.path("muscles_summary.csv"), summary, index=False)
        _csv(rs.path("muscles_groups.csv"), grouped)
    write_json(rs.path("study.json"), {
        "name": study.name, "source": str(study.source), "ignored": list(study.ignored),
        "inputs": [{"id": r.input.id, "path": str(r.input.path), "subject": r.input.subject,
                    "group": r.input.group, "session": r.input.session, "status": _status(r),
                    "reason": r.reason, "internal": r.internal, "key": r.key,
                    "seconds": round(r.seconds, 3)} for r in results]})
