"""Read a written .rrd back into arrays, per entity (for tests and checks, not for logging).

Uses `rerun.chunk.RrdReader`, which refuses a file without its footer.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa
import rerun.chunk as rrc


@dataclass
class Entity:
    """What one entity holds: static components (first row) and the temporal rows, sorted.

    `static` maps "Archetype:field" to the pyarrow value of its one static row;
    `temporal` is a pyarrow Table with one column per timeline and component.
    """

    path: str
    static: dict[str, pa.Array] = field(default_factory=dict)
    temporal: pa.Table | None = None

    @property
    def num_rows(self) -> int:
        return 0 if self.temporal is None else self.temporal.num_rows

    def column(self, component: str) -> list:
        """The temporal rows of `component` ("Archetype:field") as Python lists."""
        if self.temporal is None or component not in self.temporal.column_names:
            raise KeyError(f"{self.path} has no temporal {component}")
        return self.temporal[component].to_pylist()

    def array(self, component: str) -> np.ndarray:
        """The temporal rows of `component` as a float array (rows, values...), NaN for nulls."""
        rows = [np.nan if r is None else r for r in self.column(component)]
        return np.array(rows, dtype=float)

    def times(self, timeline: str) -> np.ndarray:
        """The temporal rows' values on `timeline` (int64: sequence, or nanoseconds)."""
        col = self.temporal[timeline]
        if pa.types.is_duration(col.type) or pa.types.is_timestamp(col.type):
            col = col.cast(pa.int64())
        return np.asarray(col.to_numpy(zero_copy_only=False))

def read_rrd(path: str | os.PathLike) -> dict[str, Entity]:
    """Every entity of the (one) recording in `path`, keyed by entity path ("/world/markers")."""
    reader = rrc.RrdReader(str(path))
    static: dict[str, dict[str, pa.Array]] = {}
    batches: dict[str, list[pa.Table]] = {}
    for chunk in reader.stream():
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if not n.startswith("rerun.controls")]
        table = pa.Table.from_batches([batch]).select(names)
        entity = chunk.entity_path
        if chunk.is_static:
            comps = static.setdefault(entity, {})
            for n in names:
                comps[n] = table[n][table.num_rows - 1].as_py()
        else:
            batches.setdefault(entity, []).append(table)
    out: dict[str, Entity] = {}
    for entity in set(static) | set(batches):
        temporal = None
        if entity in batches:
            temporal = pa.concat_tables(batches[entity], promote_options="default")
            timeline = _first_timeline(temporal)
            if timeline is not None:
                temporal = temporal.sort_by(timeline)
        out[entity] = Entity(entity, static.get(entity, {}), temporal)
    return out


def _first_timeline(table: pa.Table) -> str | None:
    for name in table.column_names:
        if ":" not in name:
            return name
    return None


def timelines(path: str | os.PathLike) -> dict[str, str]:
    """Timeline name -> kind ("sequence", "duration", "timestamp") of the recording in `path`."""
    kinds: dict[str, set[str]] = {}
    for chunk in rrc.RrdReader(str(path)).stream():
        schema = chunk.to_record_batch().schema
        for name in chunk.timeline_names:
            t = schema.field(name).type
            kind = "duration" if pa.types.is_duration(t) else "timestamp" if pa.types.is_timestamp(t) else "sequence"
            kinds.setdefault(name, set()).add(kind)
    return {name: "/".join(sorted(k)) for name, k in kinds.items()}


def verify(path: str | os.PathLike) -> tuple[bool, str]:
    """Run `rerun rrd verify` on `path`: (passed, its output)."""
    import subprocess

    from ..view import viewer_executable

    exe = viewer_executable()
    if exe is None:
        raise RuntimeError("no rerun executable to verify with")
    proc = subprocess.run([str(exe), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    return proc.returncode == 0, (proc.stdout + proc.stderr).strip()
