"""Files on disk: atomic writes (jawcore.atomic), Parquet tables with units in the schema metadata.

Every result is written to a temporary file beside its destination (jawcore.atomic) and renamed
into place, so an interrupted run never leaves a file that looks complete and
never half-overwrites an earlier result.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from jawcore import provenance
from jawcore.atomic import atomic_path, final_text, temporary_beside, write_text  # noqa: F401 (write_text: its home)
from jawcore.errors import InputError

if TYPE_CHECKING:
    import numpy as np
    import pandas as pd


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary folder beside `path`; it replaces `path` only if the block succeeds."""
    path = Path(path)
    tmp = temporary_beside(path, directory=True)
    try:
        yield tmp
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def write_json(path: str | os.PathLike, obj) -> None:
    """Write a JSON file atomically (indented, keys in the given order); a dict gets the run's
    provenance (jawcore.provenance) as its last key "provenance"."""
    record = provenance.as_dict()
    if isinstance(obj, Mapping) and record is not None and "provenance" not in obj:
        obj = {**obj, "provenance": record}
    write_text(path, json.dumps(obj, indent=2) + "\n")


def write_parquet(
    path: str | os.PathLike,
    table: pd.DataFrame | Mapping[str, np.ndarray],
    units: Mapping[str, str],
    metadata: Mapping[str, str] | None = None,
) -> None:
    """Write `table` (a DataFrame, or columns by name: arrays of one length) as Parquet atomically,
    with each column's unit in the schema metadata.

    `units` maps column name to unit ("m", "mm", "deg", "s", "px", "N", "1"); every column
    must have one. `metadata` adds free key/value pairs (conventions, source, ...); the run's
    provenance (jawcore.provenance) goes under `jawlab.provenance`. Paths in the metadata that lie
    in a set being written are recorded by their final names (jawcore.atomic.final_text).
    """
    columns = list(table) if isinstance(table, Mapping) else list(table.columns)
    missing = [c for c in columns if c not in units]
    if missing:
        raise ValueError(f"no unit given for columns {missing}")
    import pyarrow as pa  # here, not above: `jawlab replay` writes its table in a child process (pipeline.forked)
    import pyarrow.parquet as pq

    arrow = pa.table(dict(table)) if isinstance(table, Mapping) else pa.Table.from_pandas(table, preserve_index=False)
    fields = [
        field.with_metadata({"unit": units[field.name]}) for field in arrow.schema
    ]
    meta = dict(arrow.schema.metadata or {})
    meta[b"jawlab.units"] = json.dumps({c: units[c] for c in columns}).encode()
    for key, value in {**provenance.metadata(), **(metadata or {})}.items():
        meta[f"jawlab.{key}".encode()] = final_text(str(value)).encode()
    arrow = arrow.cast(pa.schema(fields, metadata=meta))
    with atomic_path(path) as tmp:
        pq.write_table(arrow, tmp)


def read_parquet(path: str | os.PathLike, required: Sequence[str] = ()) -> pd.DataFrame:
    """Read a Parquet table, raising InputError naming the file if it is unreadable or lacks columns."""
    import pyarrow.parquet as pq

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        table = pq.read_table(path).to_pandas()
    except Exception as exc:  # pyarrow raises several types for corrupt files
        raise InputError(f"{path}: not a readable Parquet file ({exc.__class__.__name__}: {exc})") from None
    absent = [c for c in required if c not in table.columns]
    if absent:
        raise InputError(f"{path}: missing columns {', '.join(absent)}")
    return table


def parquet_metadata(path: str | os.PathLike) -> dict[str, str]:
    """The jawlab key/value metadata of a Parquet file (units as JSON under 'units'); InputError
    naming the file when it is absent or not Parquet."""
    import pyarrow.parquet as pq

    if not Path(path).is_file():
        raise InputError(f"{path}: no such file")
    try:
        meta = pq.read_schema(path).metadata or {}
    except Exception as exc:  # pyarrow raises several types for corrupt files
        raise InputError(f"{path}: not a readable Parquet file ({exc.__class__.__name__}: {exc})") from None
    return {
        k.decode()[len("jawlab."):]: v.decode()
        for k, v in meta.items()
        if k.startswith(b"jawlab.")
    }
