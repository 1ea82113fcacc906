"""The closed loop: the physics it must show (DESIGN.md), the paper's Figs. 12-14 targets, their
robustness to the environment, the safety layer, and the integration against independent
references (explicit RK4 at a fine step with the full dynamics at every stage; MuJoCo's
closed chain as the plant)."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jawcore.errors import InputError
from replay.scenario import ReferenceMotion, load_scenario
from replay.simulate import SimulationDiverged, motion_reference, simulate, trajectory_reference


def scenario(data_dir, name):
    return load_scenario(data_dir / "scenarios" / f"{name}.toml")


def variants(s):
    """The scenario with k_ez and z_e changed by +-30 % (z_e as its distance from the start
    pose, so every variant still starts out of contact). Nothing else is retuned."""
    k, ze, z0 = s.surface_stiffness, s.surface.z, s.reference.start_z
    return {"nominal": s, "k_ez -30%": s.with_surface(stiffness=0.7 * k), "k_ez +30%": s.with_surface(stiffness=1.3 * k),
            "z_e -30%": s.with_surface(z=z0 + 0.7 * (ze - z0)), "z_e +30%": s.with_surface(z=z0 + 1.3 * (ze - z0))}


def series_spring_force(s, K):
    """Pure impedance's steady force k_e K / (K + k_e) (z_r - z_e) along the surface normal."""
    k = s.surface.stiffness
    return k * K / (K + k) * s.surface.side * (s.reference.target_z - s.surface.z)


def test_at_rest_out_of_contact_the_platform_holds_its_pose(robot, settings, data_dir):
    s = dataclasses.replace(scenario(data_dir, "fuzzy-10N").with_surface(z=0.2), duration=1.0, final_window=0.1,
                            transient=0.0, reference=ReferenceMotion(0.1, 0.1, 0.0, 0.0, 0.0))
    r = simulate(robot, settings, s)[0]
    np.testing.assert_allclose(r.pose, np.tile([0, 0, 0.1, 0, 0, 0], (len(r.time), 1)), atol=1e-9)
    assert not r.force.any()


def test_pure_impedance_settles_at_the_series_spring_force_and_misses_the_reference(robot, settings, data_dir):
    cases = variants(scenario(data_dir, "impedance-10N"))
    runs = simulate(robot, settings, list(cases.values()))
    K = settings.impedance.stiffness
    for (name, s), r in zip(cases.items(), runs):
        expected = series_spring_force(s, K)
        final = r.metrics["final_force_n"]
        assert abs(final - expected) <= 0.005 * expected, (name, final, expected)
        assert final < 0.6 * s.force_ref, name  # Fig. 12: it cannot reach 10 N
        assert not r.force_limited and not r.stroke_limited


def test_fuzzy_10N_step_meets_its_targets_for_any_surface(robot, settings, data_dir):
    cases = variants(scenario(data_dir, "fuzzy-10N"))
    runs = simulate(robot, settings, list(cases.values()))
    for (name, s), r in zip(cases.items(), runs):
        m = r.metrics
        assert abs(m["steady_state_error_n"]) <= 0.01 * s.force_ref, (name, m)
        assert m["settling_time_s"] is not None and m["settling_time_s"] <= 1.5, (name, m)
        assert m["overshoot_pct"] <= 20.0, (name, m)
        assert m["peak_force_n"] <= settings.safety.max_contact_force, (name, m)
        assert m["first_contact_s"] > 0  # started out of contact


def test_fuzzy_5N_sine_tracks_the_force_for_any_surface(robot, settings, data_dir):
    cases = variants(scenario(data_dir, "fuzzy-5N-sine"))
    fuzzy = list(cases.values())
    pure = [dataclasses.replace(s, control="impedance") for s in fuzzy]  # same trajectory, no fuzzy gain
    runs = simulate(robot, settings, fuzzy + pure)
    for i, name in enumerate(cases):
        rf, rp = runs[i], runs[i + len(fuzzy)]
        rms_fuzzy, rms_pure = rf.metrics["rms_error_n"], rp.metrics["rms_error_n"]
        assert rf.metrics["first_contact_s"] < 2.0 and fuzzy[i].transient == 2.0
        assert rms_fuzzy <= 0.05 * fuzzy[i].force_ref, (name, rms_fuzzy)
        assert rms_pure >= 5 * rms_fuzzy, (name, rms_pure, rms_fuzzy)
        # Fig. 14(a): the modified reference moves against the sinusoid while the force holds.
        late = rf.time > 2.0
        assert np.ptp(rf.pose_mod[late, 2] - rf.pose_ref[late, 2]) > 0.5 * 2 * 0.002


def test_safety_keeps_the_strokes_inside_their_limits(robot, settings, data_dir):
    s = dataclasses.replace(scenario(data_dir, "impedance-10N").with_surface(z=0.2), duration=1.5,
                            reference=ReferenceMotion(0.100, 0.1385, 0.5, 0.0, 0.0), final_window=0.5)
    r = simulate(robot, settings, s)[0]  # legs up to 154.8 mm: inside the stroke, not its margin
    assert r.stroke_limited and r.metrics["stroke_limited"] and r.stroke_limited_s > 0.5
    assert robot.stroke_min <= r.leg_lengths.min() and r.leg_lengths.max() <= robot.stroke_max
    assert r.leg_lengths.max() > robot.stroke_max - 2 * settings.safety.stroke_margin  # it went to the limit
    assert not r.metrics["stopped"]
    # a motion that leaves the strokes itself is refused before the run
    far = dataclasses.replace(s, reference=ReferenceMotion(0.100, 0.150, 0.5, 0.0, 0.0))
    with pytest.raises(InputError, match=r"\[reference\] motion .* out of reach .* stroke maximum"):
        simulate(robot, settings, far)


def test_the_reference_force_must_be_below_its_cap(robot, settings, data_dir):
    s = dataclasses.replace(scenario(data_dir, "fuzzy-10N"), force_ref=settings.safety.max_reference_force + 0.5)
    with pytest.raises(InputError, match="max_reference_force_n"):
        simulate(robot, settings, s)


# --- integration against independent references ---------------------------------------------------

def _max_force_difference(run, time, force):
    inside = time <= run.time[-1]
    return float(np.max(np.abs(np.interp(time[inside], run.time, run.force) - force[inside])))


@pytest.mark.slow
def test_the_step_matches_explicit_rk4_at_a_fine_step(robot, settings, data_dir):
    # The tolerance the step was chosen by (data/control.toml): force within 1 % of the
    # reference force of RK4 at reference_time_step_s with M and c at every stage. The window
    # covers the approach, the impact and the transient of the 10 N step.
    s = dataclasses.replace(scenario(data_dir, "fuzzy-10N"), duration=0.6, final_window=0.1, transient=0.0)
    fine = simulate(robot, settings, s, dt=settings.reference_time_step, integrator="rk4")[0]
    ours = simulate(robot, settings, s)[0]
    assert ours.metrics["time_step_s"] == settings.time_step
    assert _max_force_difference(ours, fine.time, fine.force) <= 0.01 * s.force_ref
    # at the same (fine) step, where the controller samples alike, the plant integration alone
    same = simulate(robot, settings, s, dt=settings.reference_time_step)[0]
    assert _max_force_difference(same, fine.time, fine.force) <= 0.001 * s.force_ref


@pytest.mark.parametrize("point", [(0.0, 0.0, 0.0), (0.03, -0.02, 0.01)])
def test_the_closed_loop_matches_mujoco_as_the_plant(robot, settings, data_dir, point):
    # An off-centre contact point puts a moment on the platform (MuJoCo applies it about the
    # platform's COM, independently of our wrench about the origin) and tilts it a little.
    from tests.replay.mujoco_loop import mujoco_closed_loop

    s = dataclasses.replace(scenario(data_dir, "fuzzy-10N"), duration=1.0, final_window=0.1, transient=0.0,
                            contact_point=np.array(point))
    s = s.with_surface()
    peer = mujoco_closed_loop(robot, settings, s, dt=5e-4)
    ours = simulate(robot, settings, s)[0]
    assert _max_force_difference(ours, peer["time"], peer["force"]) <= 0.015 * s.force_ref
    # and the peer settles where ours does, force and tilt (MuJoCo tilts ~4 % more: its soft
    # closure constraints add compliance; ours is the same at 0.5 ms with M, c every step)
    assert peer["force"][-1] == pytest.approx(ours.force[-1], abs=0.01)
    tilt_peer = np.degrees(Rotation.from_matrix(peer["R"][-1]).as_euler("xyz")[:2])
    tilt_ours = np.degrees(ours.pose[-1, 3:5])
    np.testing.assert_allclose(tilt_ours, tilt_peer, atol=0.1 * max(np.abs(tilt_peer).max(), 1e-3))
    if any(point):
        assert np.abs(tilt_peer).max() > 0.02  # the moment does tilt it (degrees)


def test_an_explicit_step_is_unstable_at_the_chosen_step(robot, settings, data_dir):
    s = dataclasses.replace(scenario(data_dir, "fuzzy-10N"), duration=1.0, final_window=0.1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with pytest.raises(SimulationDiverged):
            simulate(robot, settings, s, integrator="explicit")


# --- replaying a jaw trajectory ---------------------------------------------------------------------

def chewing_pose(t, hz=1.0):
    """A jaw opening-closing cycle about rest (m, rad): down 12 mm, back 4 mm, 6 deg about y."""
    phase = 0.5 - 0.5 * np.cos(2 * np.pi * hz * t)
    pose = np.zeros((t.size, 6))
    pose[:, 0] = -0.004 * phase
    pose[:, 2] = -0.012 * phase
    pose[:, 4] = np.radians(6.0) * phase
    pose[:, 1] = 0.002 * np.sin(2 * np.pi * hz * t)
    return pose


def test_a_jaw_trajectory_is_replayed_around_home(robot, settings, data_dir):
    t = np.arange(0, 4.0, 0.01)
    pose = chewing_pose(t, hz=0.5)
    ref = trajectory_reference(robot, t, pose, settings.time_step)
    np.testing.assert_allclose(ref.pose[0], np.r_[robot.home_position, 0, 0, 0], atol=1e-12)
    # The surface at the top of the cycle (closed mouth, the workspace's z limit): force
    # control as the jaw closes on it.
    s = dataclasses.replace(scenario(data_dir, "fuzzy-5N-sine"), duration=ref.time[-1], transient=0.0,
                            final_window=0.2, surface_side=1).with_surface(z=robot.home_position[2])
    far = s.with_surface(z=1.0)  # out of reach: pure position control
    near, free = simulate(robot, settings, [s, far], references=[ref, ref])
    err = np.abs(free.pose - ref.pose)
    assert err[:, :3].max() < 0.5e-3 and np.degrees(err[:, 3:].max()) < 0.2  # the PID tracks it
    assert not free.force.any()
    assert near.force.max() <= settings.safety.max_contact_force
    opened = ref.pose[:, 2] < s.surface.z - 0.008
    assert not near.force[opened].any()  # no force with the mouth open
    assert near.force.max() > 0.8 * s.force_ref  # pressing as it closes


def test_trajectories_out_of_reach_or_broken_are_refused(robot, settings):
    t = np.arange(0, 1.0, 0.01)
    pose = chewing_pose(t)
    far = pose.copy()
    far[:, 2] -= 0.08  # 80 mm down: the legs cannot shorten that much
    with pytest.raises(InputError, match="out of reach"):
        trajectory_reference(robot, t, far, settings.time_step, "jaw.parquet")
    bad = pose.copy()
    bad[10, 3] = np.nan
    with pytest.raises(InputError, match="NaN"):
        trajectory_reference(robot, t, bad, settings.time_step, "jaw.parquet")
    with pytest.raises(InputError, match="increasing"):
        trajectory_reference(robot, t[::-1], pose, settings.time_step, "jaw.parquet")
