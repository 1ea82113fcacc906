"""Shared pieces of the benchmarks: timing over several runs, and one row of the table."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass


@dataclass
class Row:
    """One line of the benchmark table.

    `ours` and `peer` are in `unit` (bigger is better when `higher_is_better`);
    the ratio printed is ours/peer for rates and peer/ours for times, so a ratio
    above 1 always means we beat the peer. `spread` is (min, max) over the runs.
    """

    task: str
    ours: float
    unit: str
    peer: float | None = None
    peer_name: str = ""
    higher_is_better: bool = True
    spread: tuple[float, float] | None = None
    note: str = ""

    @property
    def ratio(self) -> float | None:
        if self.peer is None or self.peer == 0 or self.ours == 0:
            return None
        return self.ours / self.peer if self.higher_is_better else self.peer / self.ours


def run_times(fn: Callable[[], object], repeats: int, warmup: int = 1) -> list[float]:
    """Wall seconds of `repeats` calls of `fn`, after `warmup` calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def run_times_pair(fn: Callable[[], object], peer_fn: Callable[[], object], repeats: int,
                   warmup: int = 1) -> tuple[list[float], list[float]]:
    """Wall seconds of `repeats` calls of `fn` and of `peer_fn`, one of each in turn (after
    `warmup` of each): on a shared machine the load then changes under both alike, where all of
    ours before all of the peer's can put a busy stretch of the machine on one side only."""
    for _ in range(warmup):
        fn()
        peer_fn()
    ours, peer = [], []
    for _ in range(repeats):
        for f, out in ((fn, ours), (peer_fn, peer)):
            t0 = time.perf_counter()
            f()
            out.append(time.perf_counter() - t0)
    return ours, peer


def rate_row(task: str, fn: Callable[[], object], count: float, unit: str, repeats: int,
             peer_fn: Callable[[], object] | None = None, peer_count: float | None = None,
             peer_name: str = "", note: str = "") -> Row:
    """A row of items per second: `count` items per call of `fn` (median over runs), beside the
    peer's (timed in turn with ours, run_times_pair)."""
    peer = None
    if peer_fn is None:
        times = run_times(fn, repeats)
    else:
        times, peer_times = run_times_pair(fn, peer_fn, repeats)
        peer = statistics.median((peer_count if peer_count is not None else count) / t for t in peer_times)
    rates = [count / t for t in times]
    return Row(task, statistics.median(rates), unit, peer, peer_name, True, (min(rates), max(rates)), note)


def format_value(value: float) -> str:
    if value == 0:
        return "0"
    if abs(value) >= 1e6:
        return f"{value / 1e6:.3g} M"
    if abs(value) >= 1e4:
        return f"{value / 1e3:.3g} k"
    return f"{value:.3g}"
