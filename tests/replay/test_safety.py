"""Safety and honest figures of the closed loop on any surface (issue 12).

Every bound here is physics or the safety settings (data/control.toml [safety]), or a figure
measured once and pinned at about 1.5x (the comment gives the measured value); the stiff-contact
accuracy is checked against explicit RK4 at a plant step 100 times finer (an independent
integrator of the same equations)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from jawcore.errors import InputError
from replay.scenario import ReferenceMotion, load_scenario
from replay.simulate import simulate

STIFFNESS = np.logspace(2, 6, 5)  # N/m: a soft bolus to a tooth


def step(base, force, stiffness, target=0.112, ramp=0.5, duration=3.0, control=None, start=0.100):
    s = dataclasses.replace(base, force_ref=force, duration=duration, transient=duration / 2, final_window=0.5,
                            reference=ReferenceMotion(start, target, ramp, 0.0, 0.0),
                            control=control or base.control)
    return s.with_surface(stiffness=stiffness)


@pytest.fixture(scope="module")
def fuzzy_10n(data_dir):
    return load_scenario(data_dir / "scenarios" / "fuzzy-10N.toml")


@pytest.mark.slow
def test_the_force_never_passes_its_maximum_on_any_surface(robot, settings, fuzzy_10n):
    # stiffness 1e2-1e6 N/m x reference 1, 10, 20 N x a 0.5 s ramp and a 0.2 s slam 28 mm into the
    # surface (from 0.5 mm away) x fuzzy and pure impedance; one batch per stiffness (its sub-steps)
    maximum = settings.safety.max_contact_force
    worst = 0.0
    for k in STIFFNESS:
        cases = [step(fuzzy_10n, F, k, target=target, ramp=ramp, control=control, start=0.1015, duration=2.0)
                 for F in (1.0, 10.0, 20.0) for target, ramp in ((0.112, 0.5), (0.130, 0.2))
                 for control in ("fuzzy", "impedance")]
        for s, r in zip(cases, simulate(robot, settings, cases)):
            assert r.force.max() < maximum, (k, s.force_ref, s.reference, s.control, r.force.max())
            worst = max(worst, r.force.max())
    assert worst > 0.8 * settings.safety.max_reference_force  # the grid does press hard


@pytest.mark.slow
def test_stiff_contact_matches_a_fine_step_reference(robot, settings, fuzzy_10n):
    # The impact and the force loop's transient on 1e5 and 1e6 N/m: the product's sub-stepped
    # semi-implicit step against explicit RK4 at 20 us (100 per control step; 0.026 rad of the
    # 1e6 N/m contact's natural frequency per step), the same controller sampling at 2 ms.
    cases = [step(fuzzy_10n, 10.0, k, target=0.104, ramp=0.05, duration=0.4, start=0.1019) for k in (1e5, 1e6)]
    ours = simulate(robot, settings, cases)
    fine = simulate(robot, settings, cases, integrator="rk4", plant_step=2e-5)
    for a, b, s in zip(ours, fine, cases):
        assert a.metrics["contact_substeps"] > 1 and b.force.max() > 5.0  # in contact, sub-stepped
        assert np.abs(a.force - b.force).max() <= 0.02 * b.force.max(), (s.surface.stiffness,
                                                                          np.abs(a.force - b.force).max())


def test_a_surface_too_stiff_to_simulate_faithfully_is_refused(robot, settings, fuzzy_10n):
    with pytest.raises(InputError, match=r"too stiff to simulate faithfully.*max_substeps"):
        simulate(robot, settings, step(fuzzy_10n, 10.0, 1e8))


def test_no_overshoot_for_any_reference_surface_or_approach(robot, settings, fuzzy_10n):
    # reference 1-20 N x stiffness 0.3-3x the scenario's x an approach that by itself asks less
    # (0.5 mm into the surface), the reference force (12 mm on 1000 N/m) or more (28 mm), slow or fast
    cases = [step(fuzzy_10n, F, k, target=target, ramp=ramp, duration=4.0)
             for k in (300.0, 1000.0, 3000.0) for F in (1.0, 2.0, 3.0, 5.0, 10.0, 20.0)
             for target in (0.1025, 0.112, 0.130) for ramp in (0.5, 0.2)]
    runs = simulate(robot, settings, cases)
    overshoot = []
    for s, r in zip(cases, runs):
        m = r.metrics
        if s.force_ref / s.surface.stiffness > settings.force_control.max_offset:
            # 20 N on 300 N/m needs 67 mm: beyond the force loop's bound, and it says so
            assert not m["reached"] and "too soft" in m["not_reached_reason"], m["not_reached_reason"]
            continue
        assert m["reached"], (s.force_ref, s.surface.stiffness, m["not_reached_reason"])
        assert m["settling_time_vs_reference_s"] is not None and m["settling_time_vs_reference_s"] <= 1.5
        overshoot.append(m["overshoot_vs_reference_pct"])
    assert len(overshoot) == len(cases) - 6
    assert max(overshoot) <= 0.003  # % (the issue asks <= 5 %; measured 0.0019 %)


def test_no_overshoot_for_a_small_force_between_the_grid_stiffnesses(robot, settings, fuzzy_10n):
    # `jawlab sweep fuzzy-10N --grid stiffness=300:3000:25:log --grid force=1:20:20` found 1 N on
    # 1.5-2.3 kN/m overshooting 3-8.5 % (the first approach met the surface at ~19 mm/s: the anchor
    # at its approach limit and G growing at once); the scenario's own approach, between the
    # stiffnesses the test above takes
    cases = [dataclasses.replace(fuzzy_10n, force_ref=F).with_surface(stiffness=k)
             for F in (1.0, 2.0) for k in np.geomspace(1400.0, 2400.0, 6)]
    overshoot = [r.metrics["overshoot_vs_reference_pct"] for r in simulate(robot, settings, cases)]
    assert max(overshoot) <= 0.003  # % (the issue asks <= 5 %; measured 0.0018 %, 8.5 % before)


def test_the_sinusoid_is_tracked_at_chewing_rates(robot, settings, data_dir):
    # Fig. 14's 5 N with the reference's 2 mm sinusoid at 1 and 2 Hz (the paper's is slower)
    base = load_scenario(data_dir / "scenarios" / "fuzzy-5N-sine.toml")
    cases = [dataclasses.replace(base, reference=dataclasses.replace(base.reference, sine_frequency=f))
             for f in (1.0, 2.0)]
    cases += [dataclasses.replace(s, control="impedance") for s in cases]
    runs = simulate(robot, settings, cases)
    for s, r in zip(cases[:2], runs[:2]):
        rms_pct = 100 * r.metrics["rms_error_n"] / s.force_ref
        assert rms_pct <= 0.003, (s.reference.sine_frequency, rms_pct)  # measured 0.0017 % (asked: 3 %)
    for r in runs[2:]:  # pure impedance moves with the sinusoid and misses the reference
        assert r.metrics["rms_error_n"] > 0.5 * base.force_ref


def test_a_run_that_cannot_reach_its_reference_says_why(robot, settings, data_dir, fuzzy_10n):
    pure = load_scenario(data_dir / "scenarios" / "impedance-10N.toml")
    soft = step(fuzzy_10n, 10.0, 100.0, duration=4.0)  # 100 mm needed, 35 mm allowed
    r_pure, r_soft = simulate(robot, settings, [dataclasses.replace(pure, duration=4.0), soft])
    assert not r_pure.metrics["reached"] and "pure impedance" in r_pure.metrics["not_reached_reason"]
    assert not r_soft.metrics["reached"] and "too soft" in r_soft.metrics["not_reached_reason"]
    # overshoot and settling against the reference: none for a run that stays short of it
    assert r_soft.metrics["overshoot_vs_reference_pct"] == 0.0
    assert r_soft.metrics["settling_time_vs_reference_s"] is None
    assert r_soft.force.max() == pytest.approx(100.0 * settings.force_control.max_offset, rel=0.02)


def test_a_motion_the_legs_cannot_follow_is_refused_before_the_run(robot, settings, fuzzy_10n):
    # 30 mm down in 50 ms: the legs would have to move at ~0.8 m/s (their top speed is 0.25 m/s)
    with pytest.raises(InputError, match=r"too fast for robot .* beyond its 250 mm/s"):
        simulate(robot, settings, step(fuzzy_10n, 10.0, 1000.0, target=0.070, ramp=0.05).with_surface(z=0.2))


def test_a_run_that_leaves_the_limits_is_stopped_and_says_so(fuzzy_10n, settings, tmp_path, data_dir):
    # The reference stands still 1.5 mm below the surface: only the force loop moves the platform
    # (its guarded approach at ~10 mm/s), which a robot whose legs top out at 5 mm/s cannot follow.
    from replay.robot import load_robot

    slow = tmp_path / "robot.toml"
    slow.write_text((data_dir / "robot.toml").read_text().replace("max_speed_m_s = 0.25", "max_speed_m_s = 0.005"))
    robot = load_robot(slow)
    s = step(fuzzy_10n, 10.0, 1000.0, target=0.100, ramp=0.0, duration=1.0).with_surface(z=0.1015)
    r = simulate(robot, settings, s)[0]
    m = r.metrics
    assert m["stopped"] and "beyond its 5 mm/s" in m["stop_reason"] and not m["reached"], m["stop_reason"]
    stop = int(round(m["stopped_at_s"] / m["time_step_s"]))
    assert r.stopped_steps[stop:].all() and not r.stopped_steps[:stop].any()
    assert "stopped" in m["not_reached_reason"]
    # the legs are held where they were when it stopped (within 0.1 mm from then on)
    assert np.abs(r.leg_lengths[stop:] - r.leg_lengths[stop]).max() < 1e-4
