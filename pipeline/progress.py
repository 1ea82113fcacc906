"""Progress on a terminal, silence when output is not a terminal."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")


def progress(items: Iterable[T], total: int | None = None, label: str = "") -> Iterator[T]:
    """Yield `items`, drawing a one-line counter on stderr when it is a terminal."""
    if not sys.stderr.isatty():
        yield from items
        return
    if total is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    last = 0.0
    count = 0
    for count, item in enumerate(items, 1):
        now = time.monotonic()
        if now - last > 0.1:
            shown = f"{count}/{total}" if total else f"{count}"
            print(f"\r{label} {shown}", end="", file=sys.stderr, flush=True)
            last = now
        yield item
    print(f"\r{label} {count}/{total or count} done", file=sys.stderr, flush=True)


def stage(message: str) -> None:
    """Announce a stage of long work on a terminal."""
    if sys.stderr.isatty():
        print(message, file=sys.stderr, flush=True)
