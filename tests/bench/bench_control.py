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
from jawcore.paths import DATA_DIR
from tests.bench.common import Row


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

    e_np, r_np = _inputs(2000, seed=5)
    grid_np = system.gain.universe

    def numpy_one():  # the honest peer: plain numpy Mamdani on the sampled universe, one pair at a time
        from replay.fuzzy import memberships

        masks = system._np.rule_masks
        out_mu = memberships(system.gain, grid_np)  # (G, T)
        for a, b in zip(e_np, r_np):
            me = memberships(system.error, np.array([a]))[0]
            mr = memberships(system.rate, np.array([b]))[0]
            strength = np.minimum(me[:, None], mr[None, :])
            cut = np.array([strength[m].max() if m.any() else 0.0 for m in masks])
            agg = np.max(np.minimum(out_mu, cut[None, :]), axis=1)
            float(np.sum(agg * grid_np) / np.sum(agg))

    rows.append(_interleaved_row("fuzzy block, one at a time, beside plain numpy", ours_one, e1.size, numpy_one,
                                 e_np.size, "plain numpy one at a time", "eval/s", repeats,
                                 note="peer: min/max over the sampled universe, discrete centroid"))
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
    batched.note = (f"{batched.ours / rows[1].peer:.3g}x skfuzzy one at a time" if rows[1].peer else "")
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

    # MuJoCo at the product's own step, and at its own largest stable step (searched, not assumed):
    # per simulated second, each beside ours in the same run.
    same = dataclasses.replace(scenario, duration=1.0, final_window=0.1)

    def mujoco_holds(dt: float) -> bool:
        out = mujoco_closed_loop(robot, settings, same, dt=dt)
        return bool(np.all(np.isfinite(out["force"])) and np.abs(out["force"]).max() < 1e3)

    stable = mujoco_holds(settings.time_step)
    candidates = [settings.time_step * f for f in (1.0, 0.75, 0.5, 0.375, 0.25, 0.125)]
    largest = next((dt for dt in candidates if mujoco_holds(dt)), None)
    for dt, what in ((settings.time_step, f"the same {settings.time_step * 1e3:g} ms step"),
                     (largest, f"its largest stable step ({largest * 1e3:g} ms)" if largest else None)):
        if dt is None:
            continue
        wall_dt, _ = _interleaved(lambda: simulate(robot, settings, same), same.duration,
                                  lambda dt=dt: mujoco_closed_loop(robot, settings, same, dt=dt), same.duration,
                                  repeats)
        ours_s = [1.0 / r for r in wall_dt["ours"]]  # wall s per simulated s
        rows.append(Row(f"closed loop beside MuJoCo at {what}, per simulated second",
                        statistics.median(ours_s), "wall s / sim s", statistics.median(1.0 / r for r in wall_dt["peer"]),
                        f"MuJoCo {dt * 1e3:g} ms, PID in Python", False, (min(ours_s), max(ours_s)),
                        ("MuJoCo at this step: " + ("stable" if stable else "diverges (force not finite or "
                                                    "past 1 kN)")) if dt == settings.time_step else
                        f"largest of {', '.join(f'{c * 1e3:g}' for c in candidates)} ms where MuJoCo's force "
                        f"stays finite and under 1 kN over 1 s; ours at its {settings.time_step * 1e3:g} ms"))

    # The sweep's batches: 100 runs of the 4 s step in one closed loop, beside the same runs one at a time
    grid = [dataclasses.replace(scenario, force_ref=f).with_surface(stiffness=k)
            for f in np.linspace(1.0, 20.0, 10) for k in np.geomspace(300.0, 3000.0, 10)]
    few = grid[:5]
    wall_sw, cpu_sw = _interleaved(lambda: simulate(robot, settings, grid), len(grid),
                                   lambda: [simulate(robot, settings, s) for s in few], len(few), max(1, repeats // 3))
    for clock, rates, unit in (("wall", wall_sw, "runs/s"), ("CPU time", cpu_sw, "runs/CPU s")):
        rows.append(Row(f"sweep: 100 runs of 4 s in one batch, by {clock}", statistics.median(rates["ours"]), unit,
                        statistics.median(rates["peer"]), "the same runs one at a time", True,
                        (min(rates["ours"]), max(rates["ours"])),
                        "1000 runs in <= 60 s needs >= 16.7 runs/s" if clock == "wall"
                        else f"load average {os.getloadavg()[0]:.1f} at the end"))
    # The sweep as the command runs it (pipeline.sweep.simulate_points): 500 runs in its batches of 250,
    # the second batch in the forked helper, beside the same batches one after the other in one process.
    from pipeline.sweep import simulate_points
    from replay.simulate import motion_reference

    big = [dataclasses.replace(scenario, force_ref=f, control=c).with_surface(stiffness=k)
           for f in np.linspace(1.0, 20.0, 10) for k in np.geomspace(300.0, 3000.0, 25) for c in ("fuzzy", "impedance")]
    refs = [motion_reference(robot, scenario, settings.time_step)] * len(big)
    wall_cmd, _ = _interleaved(lambda: simulate_points(robot, settings, big, refs, fork=True), len(big),
                               lambda: simulate_points(robot, settings, big, refs, fork=False), len(big),
                               max(1, repeats // 3))
    rows.append(Row("sweep as `jawlab sweep` runs it: 500 runs of 4 s, batches of 250, one in a forked helper",
                    statistics.median(wall_cmd["ours"]), "runs/s", statistics.median(wall_cmd["peer"]),
                    "the same batches in one process", True, (min(wall_cmd["ours"]), max(wall_cmd["ours"])),
                    f"1000 runs in <= 60 s needs >= 16.7 runs/s; load average {os.getloadavg()[0]:.1f} at the end"))
    rows.extend(_replay_command_rows(repeats))
    return rows


def _replay_command_rows(repeats: int) -> list[Row]:
    """`jawlab replay fuzzy-10N` as a whole command (a fresh Python: imports, the 4 s simulation,
    writing its three files), beside a fresh Python that only imports, one after the other, the
    libraries it cannot do without (numpy; pandas, pyarrow and rerun to write the table and the
    recording: pyarrow imports pandas to convert any numpy array): wall seconds and the CPU
    seconds of the command's processes (it writes from a child forked at the start, pipeline.forked)."""
    import resource
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    command = "import sys; from pipeline.cli import main; sys.exit(main(sys.argv[1:]))"
    imports = "import numpy, pandas, pyarrow.parquet, rerun"

    def timed(code: str, *args: str) -> tuple[float, float]:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", code, *args], cwd=root, check=True, capture_output=True)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)

    ours, peer = [], []
    with tempfile.TemporaryDirectory(prefix="bench-replay-") as tmp:
        for k in range(repeats + 1):  # the first of each warms the file cache
            ours.append(timed(command, "replay", "fuzzy-10N", "--out", f"{tmp}/r{k}"))
            peer.append(timed(imports))
    ours, peer = ours[1:], peer[1:]
    rows = []
    for i, clock in enumerate(("wall", "CPU time")):
        o = [t[i] for t in ours]
        rows.append(Row(f"jawlab replay fuzzy-10N (4 s step) as a command, {clock}", statistics.median(o), "s",
                        statistics.median(t[i] for t in peer), "its libraries' imports alone", False,
                        (min(o), max(o)), "target <= 1 s wall, imports and writing included" if i == 0
                        else f"load average {os.getloadavg()[0]:.1f} at the end"))
    return rows
