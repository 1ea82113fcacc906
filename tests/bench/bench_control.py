"""Benchmarks of the force control: the fuzzy block beside scikit-fuzzy, and the closed loop's
real-time factor beside a MuJoCo plant stepped from Python with the same PID and controller.

`make bench` (tests/bench/run.py) prints these rows; each peer is measured in the same run.
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import time

import numpy as np

from replay.control import load_control
from replay.fuzzy import evaluate, evaluate_batch
from replay.robot import load_robot
from replay.scenario import load_scenario
from replay.simulate import simulate
from pipeline.paths import DATA_DIR
from tests.bench.common import Row, rate_row


def _inputs(n: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.2, 1.2, n), rng.uniform(-1.2, 1.2, n)


def _interleaved(fn, count: float, peer_fn, peer_count: float, repeats: int) -> tuple[dict, dict]:
    """Rates (count per second) of `fn` and of `peer_fn`, timed in alternation after a warm-up so
    that on a shared machine both see the same load (common.rate_row times all of ours, then all
    of the peer's). Returns {"ours": [...], "peer": [...]} by the wall clock and by this process's
    CPU time (what the figure is when the shared machine's other work does not take the core away;
    wall time counts that too)."""
    fn(), peer_fn()  # warm-up
    wall = {"ours": [], "peer": []}
    cpu = {"ours": [], "peer": []}
    for _ in range(repeats):
        for who, f, n in (("ours", fn, count), ("peer", peer_fn, peer_count)):
            c0, w0 = time.process_time(), time.perf_counter()
            f()
            cpu[who].append(n / (time.process_time() - c0))
            wall[who].append(n / (time.perf_counter() - w0))
    return wall, cpu


def _interleaved_row(task: str, fn, count: float, peer_fn, peer_count: float, peer_name: str, unit: str,
                     repeats: int, note: str = "") -> Row:
    """Like common.rate_row, but ours and the peer timed in alternation (`_interleaved`, wall clock)."""
    wall, _ = _interleaved(fn, count, peer_fn, peer_count, repeats)
    ours = wall["ours"]
    return Row(task, statistics.median(ours), unit, statistics.median(wall["peer"]), peer_name, True,
               (min(ours), max(ours)), note)


def bench(repeats: int) -> list[Row]:
    from tests.replay.mujoco_loop import mujoco_closed_loop
    from tests.replay.test_fuzzy import skfuzzy_simulation

    settings = load_control()
    system = settings.fuzzy
    rows = []

    # --- the fuzzy block -------------------------------------------------------------------------
    e1, r1 = _inputs(20000)
    e_sk, r_sk = _inputs(20, seed=2)
    sim = skfuzzy_simulation(system)
    out_name, e_name, r_name = system.gain.name, system.error.name, system.rate.name

    def ours_one():
        for a, b in zip(e1.tolist(), r1.tolist()):
            evaluate(system, a, b)

    def skfuzzy_one():
        for a, b in zip(e_sk, r_sk):
            sim.input[e_name] = a
            sim.input[r_name] = b
            sim.compute()
            sim.output[out_name]

    rows.append(_interleaved_row("fuzzy block, one evaluation at a time", ours_one, e1.size, skfuzzy_one, e_sk.size,
                                 "skfuzzy compute()", "eval/s", repeats,
                                 note="Mamdani max-min, 7x7 rules, centroid on a 301-point output universe; "
                                      "target >= 1000x"))

    eb, rb = _inputs(100000, seed=3)
    eb_sk, rb_sk = _inputs(500, seed=4)
    sim_arr = skfuzzy_simulation(system)

    def skfuzzy_array():
        sim_arr.input[e_name] = eb_sk
        sim_arr.input[r_name] = rb_sk
        sim_arr.compute()

    batched = _interleaved_row("fuzzy block, batched (100k inputs)", lambda: evaluate_batch(system, eb, rb), eb.size,
                               skfuzzy_array, eb_sk.size, "skfuzzy array input", "eval/s", repeats)
    batched.note = (f"{batched.ours / rows[0].peer:.3g}x skfuzzy one at a time" if rows[0].peer else "")
    rows.append(batched)

    # --- the closed loop -----------------------------------------------------------------------------
    robot = load_robot()
    scenario = load_scenario(DATA_DIR / "scenarios" / "fuzzy-10N.toml")
    peer_scenario = dataclasses.replace(scenario, duration=1.0, final_window=0.1)  # MuJoCo: 1 s of it

    # Ours and the peer in alternation, each timed by the wall clock and by CPU time.
    wall, cpu = _interleaved(lambda: simulate(robot, settings, scenario), scenario.duration,
                             lambda: mujoco_closed_loop(robot, settings, peer_scenario, dt=5e-4),
                             peer_scenario.duration, repeats)
    task = f"closed loop, fuzzy 10 N scenario ({scenario.duration:g} s, step {settings.time_step * 1e3:g} ms)"
    peer_name = "MuJoCo 0.5 ms, PID in Python"
    rows.append(Row(task, statistics.median(wall["ours"]), "sim s / wall s", statistics.median(wall["peer"]),
                    peer_name, True, (min(wall["ours"]), max(wall["ours"])),
                    "real-time factor; target >= 20. Peer: A's closed-chain MuJoCo model, RK4, same controller"))
    rows.append(Row("closed loop, fuzzy 10 N scenario, by CPU time", statistics.median(cpu["ours"]), "sim s / CPU s",
                    statistics.median(cpu["peer"]), peer_name, True, (min(cpu["ours"]), max(cpu["ours"])),
                    f"load average {os.getloadavg()[0]:.1f} at the end"))

    variants = [scenario, scenario.with_surface(stiffness=700.0), scenario.with_surface(stiffness=1300.0),
                scenario.with_surface(z=0.1014), scenario.with_surface(z=0.1026)]
    rows.append(rate_row("closed loop, 5 runs in one call (per run)", lambda: simulate(robot, settings, variants),
                         scenario.duration * len(variants), "sim s / wall s", repeats,
                         peer_fn=lambda: simulate(robot, settings, variants, batched=True),
                         peer_name="the same step vectorised", note="the +-30 % k_ez / z_e variants"))
    return rows
