"""`jawlab workspace DIR... [--out FILE] [--paper]`: the pooled workspace table over
processed sessions (each DIR holds the workspace.csv that `jawlab process` wrote),
printed in Table III's layout and, with --out, written as CSV.

The warnings each session's processing gave (in its jaw_pose.parquet metadata) come with
the pooled table: printed under it, on stderr, and, with --out, in a file beside the CSV
(FILE with the suffix .warnings.txt), so a pooled range is never read without them.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from jawcore.atomic import check_output_file, write_text
from jawcore.errors import InputError

from .tables import read_workspace_csv, write_workspace_csv
from .workspace import format_table, pool


def session_tables(dirs: list[Path]) -> list:
    tables = []
    for d in dirs:
        d = Path(d)
        if not d.is_dir():
            raise InputError(f"{d}: no such folder (give the output folders of `jawlab process`)")
        tables.append(read_workspace_csv(d / "workspace.csv"))
    return tables


def session_warnings(folder: Path) -> list[str]:
    """The warnings `jawlab process` recorded for the session in `folder` ([] when none or
    when its jaw_pose.parquet is absent: a workspace.csv from elsewhere)."""
    from .files import parquet_metadata

    path = Path(folder) / "jaw_pose.parquet"
    if not path.is_file():
        return []
    try:
        return list(json.loads(parquet_metadata(path).get("warnings", "[]")))
    except Exception:  # an unreadable file: say so with the table rather than fail the pooling
        return [f"{path}: its metadata could not be read, so its warnings are unknown"]


def warnings_path(out: Path) -> Path:
    return out.with_name(out.name + ".warnings.txt") if out.suffix == "" else out.with_suffix(".warnings.txt")


@dataclass(frozen=True, kw_only=True)
class PooledWorkspace:
    """The pooled table (rows min, max; x_mm ... rz_deg), the warnings of the sessions pooled
    ("DIR: text"), the table as printed (Table III's layout; `paper`: the paper's beside it)
    and the files written (none without `out`)."""

    table: pd.DataFrame
    warnings: tuple[str, ...]
    text: str
    files: tuple[Path, ...] = ()


def pooled_workspace(dirs, *, out: str | Path | None = None, paper: bool = False) -> PooledWorkspace:
    """The workspace pooled over the output folders `dirs` of `jawlab process`; with `out`, written
    as CSV (and the warnings beside it, warnings_path)."""
    dirs = [Path(d) for d in dirs]
    out = Path(out) if out is not None else None
    if out is not None:
        check_output_file(out)
    pooled = pool(session_tables(dirs))
    warnings = tuple(f"{d}: {w}" for d in dirs for w in session_warnings(d))
    title = (f"Jaw workspace, pooled over {len(dirs)} sessions" if len(dirs) > 1
             else f"Jaw workspace of {dirs[0]}")
    files = []
    if out is not None:
        write_workspace_csv(out, pooled)
        files.append(out)
        if warnings or warnings_path(out).exists():
            write_text(warnings_path(out), "".join(f"warning: {w}\n" for w in warnings))
            files.append(warnings_path(out))
    return PooledWorkspace(table=pooled, warnings=warnings, text=format_table(pooled, title, with_paper=paper),
                           files=tuple(files))


def run(args) -> int:
    result = pooled_workspace(args.dirs, out=args.out, paper=bool(getattr(args, "paper", False)))
    print(result.text)
    for w in result.warnings:
        print(f"warning: {w}")
    if args.out is not None:
        print(f"written: {args.out}" + (f", {warnings_path(Path(args.out))}" if result.warnings else ""))
    sys.stdout.flush()
    for w in result.warnings:
        print(f"jawlab workspace: warning: {w}", file=sys.stderr)
    return 0
