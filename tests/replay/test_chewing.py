"""Replaying chewing: the platform follows a jaw trajectory in six DOF, presses with the reference
force each time the jaw closes onto the contact surface at the workspace limit (eq. 9), and lets
go as it opens.

The trajectory is built here with its phases known exactly: a closed rest, then cycles of a
raised-cosine opening, a closing, and a pause in occlusion at the closed position (the
surface). Everything asserted is a property of that motion and of the physics (the reference
force, the safety maximum, when the jaw is open), not a figure the code under test produced.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from replay.scenario import load_scenario, phase_runs
from replay.simulate import simulate, trajectory_reference

REST, PERIOD, OPENING, CLOSING = 0.6, 0.8, 0.32, 0.28  # s; the pause in occlusion is the rest of a cycle
CYCLES = 5
DEPTH = 0.015  # m, the incisor's drop at full opening


def opening(t: np.ndarray) -> np.ndarray:
    """How open the jaw is, 0 (closed, in occlusion) to 1, at times t (s)."""
    ph = (t - REST) % PERIOD
    s = np.where(ph < OPENING, 0.5 * (1 - np.cos(np.pi * ph / OPENING)),
                 np.where(ph < OPENING + CLOSING, 0.5 * (1 + np.cos(np.pi * (ph - OPENING) / CLOSING)), 0.0))
    return np.where(t < REST, 0.0, s)


def chewing(t: np.ndarray, closed_z: np.ndarray | float = 0.0) -> np.ndarray:
    """Jaw pose (m, rad) about rest: every DOF moves as it opens (down, back, a little sideways,
    the hinge rotation about y and small rolls); closed at height closed_z (m)."""
    s = opening(t)
    pose = np.zeros((t.size, 6))
    pose[:, 0] = -0.004 * s
    pose[:, 1] = 0.0015 * np.sin(np.pi * s)
    pose[:, 2] = -DEPTH * s + closed_z * (1 - s)
    pose[:, 3] = np.radians(0.5) * np.sin(np.pi * s)
    pose[:, 4] = np.radians(10.0) * s
    pose[:, 5] = np.radians(0.3) * s
    return pose


def pauses(t: np.ndarray) -> list[tuple[int, int]]:
    """Index runs of the closed phases: the rest, then each cycle's pause in occlusion."""
    ph = (t - REST) % PERIOD
    return phase_runs((t < REST) | (ph >= OPENING + CLOSING))


def replay(robot, settings, data_dir, poses, stiffness=1000.0, above=0.0):
    """One batched run per pose trajectory (sampled at 100 Hz like a processed recording), the
    surface at home + the trajectory's max z, as chewing-replay.toml sets it from the workspace
    (or `above` m higher)."""
    t = np.arange(0.0, REST + CYCLES * PERIOD + 1e-9, 0.01)
    refs = [trajectory_reference(robot, t, pose(t), settings.time_step) for pose in poses]
    base = load_scenario(data_dir / "scenarios" / "chewing-replay.toml")
    stiff = stiffness if isinstance(stiffness, list) else [stiffness] * len(poses)
    scens = [dataclasses.replace(base.with_surface(z=robot.home_position[2] + pose(t)[:, 2].max() + above, stiffness=k),
                                 duration=float(refs[0].time[-1])) for pose, k in zip(poses, stiff)]
    return simulate(robot, settings, scens, references=refs), base


@pytest.fixture(scope="module")
def runs(robot, settings, data_dir):
    """The same chewing on the nominal surface and with its stiffness -30 % and +30 % (no retuning)."""
    return replay(robot, settings, data_dir, [chewing] * 3, stiffness=[1000.0, 700.0, 1300.0])


def opened_phase(r, settings, after: float) -> np.ndarray:
    """Where the jaw is open: from `after` s past the end of a pause until the closing brings the
    reference back within the engage distance of the closed position (the surface)."""
    t = r.time
    ph = (t - REST) % PERIOD
    gap = r.pose_ref[0, 2] - r.pose_ref[:, 2]
    return (t > REST) & (ph > after) & (ph < OPENING + CLOSING) & (gap > settings.force_control.engage_distance)


def test_the_platform_follows_the_jaw_in_six_dof(runs, settings):
    results, _ = runs
    for r in results:
        err = r.pose - r.pose_ref
        assert np.abs(err[:, :2]).max() < 0.5e-3 and np.degrees(np.abs(err[:, 3:]).max()) < 0.2
        # z too once the jaw has opened: the impedance filter's release (its slower pole, 20 1/s
        # in Table I, leaves 5 e^-3 = 0.25 mm of a 5 mm press after 0.15 s; measured 0.53 mm: the
        # force loop holds the modified reference at the surface while the jaw presses past it)
        assert np.abs(err[opened_phase(r, settings, 0.15), 2]).max() < 0.8e-3
        assert np.ptp(r.pose[:, 2]) > 0.9 * DEPTH and np.ptp(np.degrees(r.pose[:, 4])) > 9.0  # it does chew


def test_it_presses_with_the_reference_force_in_every_closed_phase(runs, settings):
    results, scenario = runs
    F_ref, band = scenario.force_ref, 0.1
    for r, k in zip(results, (1000.0, 700.0, 1300.0)):
        closed = pauses(r.time)
        assert len(closed) == CYCLES + 1
        for i, (a, b) in enumerate(closed):
            F = r.force[a:b]
            in_band = np.abs(F - F_ref) <= band * F_ref
            if i == 0:
                # The rest: the first contact with a surface the controller has not met takes
                # the fuzzy integrator's own time (~0.4 s), then holds the force.
                assert in_band[-int(0.1 / settings.time_step):].all(), k
            else:
                # Later closings start from the gain the last one found: in contact throughout
                # the pause and within +-10 % of F_ref for most of it.
                assert (F > 0).all(), (k, i)
                assert in_band.mean() >= 0.75, (k, i, in_band.mean())
        assert r.force.max() <= 1.3 * F_ref and r.force.max() < settings.safety.max_contact_force, k
        assert r.metrics["contact_count"] == CYCLES + 1, k  # one contact per closing, no chatter


def test_it_lets_go_when_the_jaw_opens(runs, settings):
    results, _ = runs
    for r in results:
        # from 0.12 s after the pause ends (the filter lets go of the 5 mm press in ~0.1 s)
        opened = opened_phase(r, settings, 0.12)
        assert opened.sum() > 0.3 * r.time.size
        assert not r.force[opened].any()


def test_closings_that_vary_or_stop_short_still_press(robot, settings, data_dir):
    # A recorded pose does not close to one height every cycle: the filter rounds the closings
    # off, the bite varies. The surface is at the highest closing (the workspace's max z);
    # the other closings stop short of it by up to 1.5 mm, within the engage distance.
    short = np.array([0.0, -1.5e-3, -0.3e-3, -0.9e-3, 0.0, -1.2e-3])

    def varying(t):
        # each closing's level holds from full opening (where it does not enter the pose) to the next
        cycle = np.clip(np.floor((t - REST - OPENING) / PERIOD) + 1, 0, CYCLES).astype(int)
        return chewing(t, closed_z=short[cycle])

    rng = np.random.default_rng(3)
    noise = rng.normal(0.0, 0.05e-3, 1000)  # a noisy closed plateau: marker noise on the pose

    def noisy(t):
        pose = chewing(t)
        pose[:, 2] += noise[: t.size] * (opening(t) < 0.05)
        return pose

    results, scenario = replay(robot, settings, data_dir, [varying, noisy])
    for r, name in zip(results, ("varying", "noisy")):
        for i, (a, b) in enumerate(pauses(r.time)[1:], start=1):
            # in contact throughout; a closing up to 1.5 mm off the last one needs up to ~10 % more
            # or less gain than it found there, which the integrator supplies within the pause (the
            # 1.5 mm one ends 8-10 % short of F_ref: measured 4.50-4.59 N of 5 N)
            assert (r.force[a:b] > 0).all(), (name, i)
            late = slice(b - (b - a) // 4, b)
            assert np.all(np.abs(r.force[late] - scenario.force_ref) <= 0.12 * scenario.force_ref), (name, i)
        assert r.metrics["contact_count"] == CYCLES + 1, name
        assert r.force.max() < settings.safety.max_contact_force


def test_a_jaw_that_never_reaches_the_surface_does_not_touch_it(robot, settings, data_dir):
    # The surface 4 mm above every closing (beyond the engage distance): position control only,
    # and the run says why (the closings between openings, all short of the surface).
    # (A workspace whose max z is one sample 4 mm above the rest would be a jump the legs cannot
    # make, refused before the run: the surface is put there directly.)
    results, _ = replay(robot, settings, data_dir, [chewing], above=0.004)
    r = results[0]
    assert not r.force[r.time > 0.05].any()
    assert r.metrics["short_closing_count"] == CYCLES - 1  # the last pause ends the record: no opening after it
    assert r.metrics["short_closing_min_gap_m"] == pytest.approx(0.004, abs=1e-4)
