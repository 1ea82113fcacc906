"""Two output folders of jawlab compared by value: was behaviour unchanged by a refactor?

    python -m tests.compare_outputs BEFORE AFTER [--same OLD=NEW ...]

Every file under both folders, matched by relative path:
- Parquet: the table's values (exactly, NaN equal to NaN, same dtypes and column order) and
  every key of the schema metadata but the provenance;
- CSV: every line but the provenance comment, as text;
- JSON: the document without its provenance, its timings (wall_seconds) and a manifest's
  written_at;
- Rerun recordings: every entity's static components and temporal rows (sorted by their
  timelines; rows ids, chunk boundaries and the recording's properties left out);
- anything else (videos, TOML, text): byte for byte.
Paths are compared with each folder named <DIR> (and each --same OLD=NEW pair, e.g. two
checkouts' data folders, made equal). Prints what differs and the files only one side has;
exit status 1 when anything differs.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

TIMINGS = ("wall_seconds", "written_at")


def _plain(value, subst):
    if isinstance(value, str):
        for old, new in subst:
            value = value.replace(old, new)
        return value
    if isinstance(value, dict):
        return {k: _plain(v, subst) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v, subst) for v in value]
    if isinstance(value, float) and math.isnan(value):
        return "NaN"
    return value


def _parquet(a: Path, b: Path, subst) -> list[str]:
    import pyarrow.parquet as pq

    ta, tb = pq.read_table(a), pq.read_table(b)
    out = []
    da, db = ta.to_pandas(), tb.to_pandas()
    if list(da.columns) != list(db.columns) or list(da.dtypes) != list(db.dtypes) or len(da) != len(db):
        return [f"columns or rows differ: {list(da.columns)} x {len(da)} vs {list(db.columns)} x {len(db)}"]
    for c in da.columns:
        if da[c].dtype == object:
            same = [_plain(x, subst) for x in da[c]] == [_plain(x, subst) for x in db[c]]
        else:
            same = da[c].equals(db[c])
        if not same:
            out.append(f"column {c} differs")
    ma = {k: v for k, v in (ta.schema.metadata or {}).items() if k != b"jawlab.provenance"}
    mb = {k: v for k, v in (tb.schema.metadata or {}).items() if k != b"jawlab.provenance"}
    for k in sorted(set(ma) | set(mb)):
        va, vb = (_plain(m.get(k, b"").decode(), subst) for m in (ma, mb))
        if k == b"pandas":
            continue
        if va != vb:
            out.append(f"metadata {k.decode()} differs: {va[:200]!r} vs {vb[:200]!r}")
    return out


def _json(a: Path, b: Path, subst) -> list[str]:
    def load(p):
        doc = json.loads(p.read_text())
        if isinstance(doc, dict):
            doc = {k: v for k, v in doc.items() if k != "provenance" and k not in TIMINGS}
        return _plain(doc, subst)

    ja, jb = load(a), load(b)
    if ja == jb:
        return []
    if isinstance(ja, dict) and isinstance(jb, dict):
        return [f"key {k} differs: {str(ja.get(k))[:200]} vs {str(jb.get(k))[:200]}"
                for k in sorted(set(ja) | set(jb)) if ja.get(k) != jb.get(k)]
    return ["documents differ"]


def _csv(a: Path, b: Path, subst) -> list[str]:
    la, lb = ([line for line in _plain(p.read_text(), subst).splitlines() if not line.startswith("#")] for p in (a, b))
    return [] if la == lb else [f"line {i + 1} differs: {x!r} vs {y!r}" for i, (x, y) in enumerate(zip(la, lb))
                                if x != y][:5] or ["line counts differ"]


def _rrd(a: Path, b: Path, subst) -> list[str]:
    from pipeline.rerun_log.readback import read_rrd

    ea, eb = read_rrd(a), read_rrd(b)
    ea = {k: v for k, v in ea.items() if not k.startswith("/__properties")}
    eb = {k: v for k, v in eb.items() if not k.startswith("/__properties")}
    out = [f"entity {k} only in one" for k in sorted(set(ea) ^ set(eb))]
    for k in sorted(set(ea) & set(eb)):
        x, y = ea[k], eb[k]
        if _plain(x.static, subst) != _plain(y.static, subst):
            out.append(f"entity {k}: static components differ")
        if (x.temporal is None) != (y.temporal is None):
            out.append(f"entity {k}: temporal rows in one only")
        elif x.temporal is not None:
            rows = []
            for t in (x.temporal, y.temporal):
                timelines = [n for n in t.column_names if ":" not in n]
                t = t.sort_by([(n, "ascending") for n in timelines]) if timelines else t
                rows.append(_plain(t.to_pylist(), subst))
            if rows[0] != rows[1]:
                out.append(f"entity {k}: temporal rows differ ({x.num_rows} vs {y.num_rows})")
    return out


def compare_file(a: Path, b: Path, subst) -> list[str]:
    if a.suffix == ".parquet":
        return _parquet(a, b, subst)
    if a.suffix == ".json":
        return _json(a, b, subst)
    if a.suffix == ".csv":
        return _csv(a, b, subst)
    if a.suffix == ".rrd":
        return _rrd(a, b, subst)
    da, db = a.read_bytes(), b.read_bytes()
    if da == db:
        return []
    try:
        ta, tb = _plain(da.decode(), subst), _plain(db.decode(), subst)
    except UnicodeDecodeError:
        return ["bytes differ"]
    return [] if ta == tb else ["text differs"]


def compare(before: Path, after: Path, same: list[tuple[str, str]] = ()) -> tuple[dict[str, list[str]], list, list]:
    """{relative path: what differs} over the files both have, and the files only before / after."""
    subst = [(str(before.resolve()), "<DIR>"), (str(after.resolve()), "<DIR>"), *[(old, new) for old, new in same]]
    files = {p: sorted(q.relative_to(p).as_posix() for q in p.rglob("*") if q.is_file()) for p in (before, after)}
    common = sorted(set(files[before]) & set(files[after]))
    diffs = {}
    for rel in common:
        d = compare_file(before / rel, after / rel, subst)
        if d:
            diffs[rel] = d
    return diffs, sorted(set(files[before]) - set(files[after])), sorted(set(files[after]) - set(files[before]))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    parser.add_argument("--same", action="append", default=[], metavar="OLD=NEW")
    args = parser.parse_args(argv)
    diffs, only_before, only_after = compare(args.before, args.after, [tuple(s.split("=", 1)) for s in args.same])
    n = len({q for q in args.before.rglob("*") if q.is_file()})
    for rel, lines in diffs.items():
        for line in lines:
            print(f"{rel}: {line}")
    for rel in only_before:
        print(f"only in {args.before}: {rel}")
    for rel in only_after:
        print(f"only in {args.after}: {rel}")
    print(f"{n - len(only_before) - len(diffs)} of {n - len(only_before)} files in both equal by value; "
          f"{len(only_before)} only before, {len(only_after)} only after")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
