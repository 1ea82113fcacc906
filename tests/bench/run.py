"""`make bench`: run every tests/bench/bench_*.py and print one table.

Each module has `bench(repeats: int) -> list[Row]`. Figures are medians over
`repeats` runs (spread in brackets); the peer is measured in the same run.
"""

from __future__ import annotations

import argparse
import importlib
import platform
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))

from tests.bench.common import Row, format_value  # noqa: E402


def print_table(title: str, rows: list[Row]) -> None:
    print(f"\n## {title}")
    header = f"| {'task':<58} | {'ours':>16} | {'peer':>26} | {'ratio':>6} | unit |"
    print(header)
    print("|" + "-" * 60 + "|" + "-" * 18 + "|" + "-" * 28 + "|" + "-" * 8 + "|------|")
    for r in rows:
        ours = format_value(r.ours)
        if r.spread:
            ours += f" [{format_value(r.spread[0])}-{format_value(r.spread[1])}]"
        peer = f"{format_value(r.peer)} {r.peer_name}" if r.peer is not None else (r.peer_name or "-")
        ratio = f"{r.ratio:.3g}" if r.ratio is not None else "-"
        print(f"| {r.task:<58} | {ours:>16} | {peer:>26} | {ratio:>6} | {r.unit} |")
        if r.note:
            print(f"|   {r.note}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=5, help="runs per figure (median reported)")
    parser.add_argument("only", nargs="*", help="names of bench modules to run (default: all)")
    args = parser.parse_args()
    print(f"# jawlab benchmarks — {platform.processor() or platform.machine()}, "
          f"Python {platform.python_version()}, {args.repeats} runs per figure")
    print("ratio > 1 means jawlab beats the peer measured in the same run")
    failed = []
    for path in sorted(HERE.glob("bench_*.py")):
        name = path.stem
        if args.only and name not in args.only and name.removeprefix("bench_") not in args.only:
            continue
        t0 = time.perf_counter()
        try:
            module = importlib.import_module(f"tests.bench.{name}")
            rows = module.bench(args.repeats)
        except Exception as exc:  # report and go on: one broken bench must not hide the others
            print(f"\n## {name}: FAILED ({exc.__class__.__name__}: {exc})")
            failed.append(name)
            continue
        print_table(f"{name.removeprefix('bench_')} ({time.perf_counter() - t0:.0f} s)", rows)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
