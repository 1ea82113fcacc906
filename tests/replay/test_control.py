"""The controller pieces (PID, impedance filter, fuzzy-tuned gain, safety guard) and the contact
model, each against closed-form answers; the closed loop with the robot is in test_simulate.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jawcore.errors import InputError
from replay.contact import Surface, contact_force, contact_wrench, normal_force, sensor_wrench
from replay.control import (
    ForceLoop,
    ImpedanceParams,
    PidGains,
    closure_step,
    guard_retreat,
    impedance_discretisation,
    impedance_response,
    load_control,
    pid_forces,
    predicted_force,
    rate_filter_step,
)


def test_paper_numbers_in_the_configuration(settings):
    assert (settings.pid.p, settings.pid.i, settings.pid.d) == (15000.0, 1000.0, 200.0)  # eq. 7
    imp = settings.impedance
    assert (imp.mass, imp.damping, imp.stiffness) == (1.0, 50.0, 600.0)  # Table I
    assert len(settings.fuzzy.terms) == 7 and len(settings.fuzzy.rules) == 7


def test_rule_table_is_table_ii_completed_by_antisymmetry(settings):
    system = settings.fuzzy
    names = system.terms
    table_ii = {  # the paper's rows nl..ps, columns rate nl..pl
        "nl": "z ns nm nl nl nl nl", "nm": "z z ns nm nl nl nl", "ns": "z z z ns ns nm nl",
        "z": "pl pm ps z ns nm nl", "ps": "pl pm ps ps z z z"}
    for row, text in table_ii.items():
        assert [names[k] for k in system.rules[names.index(row)]] == text.split()
    T = len(names)
    for i in range(T):
        for j in range(T):  # out(e, r) = -out(-e, -r): term k <-> term T-1-k
            assert system.rules[i][j] == T - 1 - system.rules[T - 1 - i][T - 1 - j]


def test_pid_is_eq_7():
    gains = PidGains(p=15000.0, i=1000.0, d=200.0)
    e, ed, ei = np.array([1e-3, -2e-3]), np.array([0.01, 0.0]), np.array([0.0, 5e-4])
    np.testing.assert_allclose(pid_forces(gains, e, ed, ei), [15.0 + 2.0, -30.0 + 0.5])


@pytest.mark.parametrize("dt", [1e-4, 2e-3, 2e-2])
def test_impedance_filter_is_exact_for_a_step(dt):
    # M d'' + B d' + K d = F0 from rest: d(t) = F0/K (1 + (r2 e^{r1 t} - r1 e^{r2 t}) / (r1 - r2)),
    # r1, r2 the roots of M s^2 + B s + K (distinct and real for Table I: -20 and -30).
    params = ImpedanceParams(mass=1.0, damping=50.0, stiffness=600.0)
    r1, r2 = np.roots([params.mass, params.damping, params.stiffness])
    F0 = 10.0
    t = np.arange(int(round(0.5 / dt))) * dt
    exact = F0 / params.stiffness * (1 + (r2 * np.exp(r1 * t) - r1 * np.exp(r2 * t)) / (r1 - r2))
    np.testing.assert_allclose(impedance_response(params, np.full(t.size, F0), dt), exact, rtol=0, atol=1e-12)
    # and it settles at F0 / K: the pure-impedance yield of Fig. 12
    Phi, Gam = impedance_discretisation(params, dt)
    steady = np.linalg.solve(np.eye(2) - Phi, Gam * F0)
    np.testing.assert_allclose(steady, [F0 / params.stiffness, 0.0], atol=1e-12)


def test_impedance_discretisation_is_the_matrix_exponential():
    # scipy.linalg.expm of the augmented system matrix, the textbook zero-order hold.
    from scipy.linalg import expm

    for params in (ImpedanceParams(1.0, 50.0, 600.0), ImpedanceParams(0.2, 3.0, 5000.0), ImpedanceParams(2.0, 0.0, 10.0)):
        for dt in (1e-4, 2e-3, 0.05):
            aug = np.zeros((3, 3))
            aug[:2, :2] = [[0.0, 1.0], [-params.stiffness / params.mass, -params.damping / params.mass]]
            aug[1, 2] = 1.0 / params.mass
            E = expm(aug * dt)
            Phi, Gam = impedance_discretisation(params, dt)
            np.testing.assert_allclose(Phi, E[:2, :2], rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(Gam, E[:2, 2], rtol=1e-12, atol=1e-16)


def test_rate_filter_tracks_a_ramp():
    dt, tau, slope = 2e-3, 5e-3, 40.0
    rate, prev = 0.0, 0.0
    for n in range(1, 200):
        force = slope * n * dt
        rate = rate_filter_step(rate, force, prev, dt, tau)
        prev = force
    assert rate == pytest.approx(slope, rel=1e-9)


def _algebraic_loop(settings, fuzzy, k_e, z_e, z_r, force_ref, seconds=4.0, dt=2e-3, side=1.0, motion=None,
                    with_gain=False):
    """ForceLoop closed around an ideal position loop (the platform is where it is told):
    F = k_e max(0, s (z_r + s d - z_e)), z_r a ramp from 0 (or motion(t)). Returns the forces
    (and, with_gain, the filter gain G after each step)."""
    loop = ForceLoop(settings, fuzzy, dt, side * z_e)
    zeta_c = side * 0.0  # start: out of contact
    F = 0.0
    out, gain = [], []
    for n in range(int(seconds / dt)):
        zr = z_r * min(1.0, n * dt / 0.5) if motion is None else motion(n * dt)
        zeta_r = side * zr
        d, _, _ = loop.step(F, zeta_c, force_ref, zeta_r, 0.0)
        zeta_c = zeta_r + float(d[0])
        F = k_e * max(0.0, zeta_c - side * z_e)
        out.append(F)
        gain.append(float(loop.gain[0]))
    return (np.array(out), np.array(gain)) if with_gain else np.array(out)


@pytest.mark.parametrize("k_e", [700.0, 1000.0, 1300.0])
def test_pure_impedance_settles_at_the_series_spring_force(settings, k_e):
    K = settings.impedance.stiffness
    F = _algebraic_loop(settings, False, k_e, z_e=0.002, z_r=0.012, force_ref=10.0)
    assert F[-1] == pytest.approx(k_e * K / (K + k_e) * 0.010, rel=1e-6)


@pytest.mark.parametrize("k_e, z_e", [(700.0, 0.002), (1000.0, 0.002), (1300.0, 0.002), (1000.0, 0.005)])
def test_fuzzy_gain_removes_the_steady_state_error(settings, k_e, z_e):
    F = _algebraic_loop(settings, True, k_e, z_e=z_e, z_r=0.012, force_ref=10.0)
    assert F[-1] == pytest.approx(10.0, abs=1e-3)
    F = _algebraic_loop(settings, True, k_e, z_e=-z_e, z_r=-0.012, force_ref=5.0, side=-1.0)
    assert F[-1] == pytest.approx(5.0, abs=1e-3)


def test_a_reference_that_only_reaches_the_surface_engages_and_lets_go(settings):
    # A jaw closing onto its workspace limit and opening again: the reference touches the
    # surface (z_e = 0) at t = 1 s and leaves; force tracking presses with F_ref meanwhile.
    def closing(t):  # closes in 1 s, stays closed 1 s, opens in 1 s
        return -0.012 * max(0.0, 1.0 - t) if t < 2.0 else -0.012 * min(1.0, t - 2.0)

    dt = 2e-3
    F = _algebraic_loop(settings, True, 1000.0, z_e=0.0, z_r=None, force_ref=5.0, seconds=4.0, dt=dt, motion=closing)
    t = np.arange(F.size) * dt
    assert np.all(np.abs(F[(t > 1.8) & (t < 2.0)] - 5.0) < 0.1)  # pressing with F_ref
    assert not F[t > 2.5].any()  # opened: let go
    pure = _algebraic_loop(settings, False, 1000.0, z_e=0.0, z_r=None, force_ref=5.0, seconds=4.0, dt=dt,
                           motion=closing)
    assert not pure.any()  # pure impedance never makes contact with a reference that only touches


def _closures(gaps, engage=0.002, hysteresis=0.0005):
    closed, extreme, out = False, math.inf, []
    for g in gaps:
        closed, extreme = closure_step(closed, g, extreme, engage, hysteresis)
        out.append(closed)
    return np.array(out)


def test_closure_step_closes_within_reach_and_opens_when_the_reference_moves_away():
    rng = np.random.default_rng(2)
    plateau = 0.0003 + rng.uniform(-0.0002, 0.0002, 200)  # a closed jaw with noise below the hysteresis
    opening = np.linspace(0.0003, 0.010, 50)
    closing = opening[::-1]
    c = _closures(np.r_[np.linspace(0.010, 0.0025, 20), plateau, opening, closing, plateau])
    assert not c[:20].any()  # 2.5 mm and beyond: open
    assert c[20:220].all()  # closed through the noisy plateau, no toggling
    first_open = 220 + np.argmax(opening > plateau.min() + 0.0005)  # 0.5 mm beyond its closest approach
    assert c[220:first_open].all() and not c[first_open + 1:270].any()
    assert c[270 + np.argmax(closing <= 0.002):].all()  # closes again within 2 mm
    assert _closures([0.001])[0]  # a run that starts within reach starts closed
    # Past the surface (gap < 0) the reference presses by itself: it stays closed while it moves
    # there (the sinusoid of Fig. 14) and opens only once back out by the hysteresis.
    sine = -0.005 + 0.002 * np.sin(np.linspace(0, 6 * np.pi, 300))
    back = np.linspace(-0.003, 0.001, 41)
    c = _closures(np.r_[np.linspace(0.002, -0.005, 30), sine, back])
    assert c[:330].all() and c[330 + np.argmax(back > 0.0005) - 1] and not c[330 + np.argmax(back > 0.0005)]


def test_a_second_closing_starts_from_the_gain_the_first_found(settings):
    # An ideal position loop closing onto the surface (z_e = 0) twice: 1 s closed, 0.5 s open
    # (a raised cosine 12 mm down), 0.3 s closed. Open, the gain is held (nothing to learn there) and the filter
    # yields to any force, so the platform follows the jaw away; the second closing needs no
    # integrator run-up.
    def jaw(t):
        if t < 1.0 or t >= 1.5:
            return 0.0
        return -0.006 * (1.0 - math.cos(2.0 * math.pi * (t - 1.0) / 0.5))

    dt = 2e-3
    F, gain = _algebraic_loop(settings, True, 1000.0, z_e=0.0, z_r=None, force_ref=5.0, seconds=1.8, dt=dt,
                              motion=jaw, with_gain=True)
    t = np.arange(len(F)) * dt
    assert abs(F[t < 1.0][-1] - 5.0) < 0.05
    first = t[np.argmax(np.abs(F - 5.0) <= 0.5)]
    opened = (t > 1.15) & (t < 1.35)
    assert not F[opened].any() and np.ptp(gain[opened]) == 0.0  # let go, gain held
    later = t >= 1.5
    second = t[later][np.argmax(np.abs(F[later] - 5.0) <= 0.5)] - 1.5
    assert first > 0.2 and second < 0.1  # the integrator's run-up, then none
    assert np.all(np.abs(F[t > 1.6] - 5.0) <= 0.5), F[t > 1.5][::10]


def test_force_guard_holds_an_ideal_loop_below_the_maximum(settings):
    # Pure impedance told 60 mm into a stiff surface would make 3000*600/3600*0.058 = 29 N.
    F = _algebraic_loop(settings, False, 3000.0, z_e=0.002, z_r=0.060, force_ref=10.0)
    assert 3000 * 600 / 3600 * 0.058 > settings.safety.max_contact_force
    assert F.max() < settings.safety.max_contact_force
    assert F[-1] > 0.9 * settings.safety.guard_force  # held at the guard, not backed off


def test_the_guard_predicts_the_force_and_retreats_to_the_guard_force():
    assert predicted_force(np.array([10.0, 10.0]), np.array([500.0, -500.0]), 0.004).tolist() == [12.0, 10.0]
    # 4 mm past the last height out of contact at 12 N on a 3000 N/m surface (truly 1 mm past
    # the surface): the secant says 3000 N/m... here 12 N / 4 mm, so the retreat is at least enough.
    zeta, free = np.array([0.004]), np.array([0.0])
    depth = guard_retreat(zeta, np.array([12.0]), np.array([14.0]), free, 10.0)
    assert depth[0] == pytest.approx(0.004 - 4.0 / (12.0 / 0.004))
    assert guard_retreat(zeta, np.array([5.0]), np.array([5.0]), free, 10.0)[0] == pytest.approx(0.004)


def test_gain_integrates_only_when_engaged(settings):
    loop = ForceLoop(settings, True, 2e-3, zeta_surface=0.0)
    far = -settings.force_control.engage_distance - 0.001
    for _ in range(100):  # reference far from the surface: nothing
        loop.step(0.0, far, 10.0, far, 0.0)
    assert loop.gain == 0.0 and loop.delta == 0.0
    loop.step(0.0, -0.001, 10.0, -0.001, 0.0)  # within reach, not touching: the guarded approach
    assert loop.gain == pytest.approx(2e-3 * settings.impedance.stiffness * settings.force_control.approach_speed / 10)
    g = loop.gain
    loop.step(1.0, 0.001, 10.0, 0.0, 0.0)  # in contact, far below F_ref: the fuzzy block pushes
    assert loop.gain > g
    pure = ForceLoop(settings, False, 2e-3, zeta_surface=0.0)
    for _ in range(100):
        pure.step(2.0, 0.002, 10.0, 0.0, 0.0)
    assert pure.gain == 0.0 and pure.delta < 0.0  # yields to the force


# --- the environment (eq. 9) ------------------------------------------------------------------

def test_contact_force_is_eq_9():
    above = Surface(z=0.102, side=1, stiffness=1000.0)
    np.testing.assert_allclose(contact_force(above, [0.100, 0.102, 0.107]), [0.0, 0.0, 5.0])
    below = Surface(z=0.095, side=-1, stiffness=1000.0)
    np.testing.assert_allclose(contact_force(below, [0.100, 0.095, 0.090]), [0.0, 0.0, 5.0])


def test_contact_wrench_and_the_sensor_reading():
    surface = Surface(z=0.102, side=1, stiffness=1000.0, point=np.array([0.01, -0.02, 0.03]))
    R = Rotation.from_euler("xyz", [0.05, -0.2, 0.3]).as_matrix()[None]
    p = np.array([[0.001, 0.002, 0.09]])
    c = p[0] + R[0] @ surface.point
    F, w = contact_wrench(surface, p, R)
    assert F[0] == pytest.approx(1000.0 * (c[2] - 0.102))
    f = np.array([0.0, 0.0, -F[0]])  # pushes the platform down, out of the surface above
    np.testing.assert_allclose(w[0], np.r_[f, np.cross(c - p[0], f)], atol=1e-15)
    reading = sensor_wrench(R, w)
    np.testing.assert_allclose(reading[0, :3], R[0].T @ f, atol=1e-15)  # in platform axes
    assert normal_force(surface, R, reading)[0] == pytest.approx(F[0])
    F_out, w_out = contact_wrench(surface, p - [0, 0, 0.05], R)
    assert F_out[0] == 0.0 and not np.any(w_out)


def test_control_file_errors_name_file_and_key(tmp_path, data_dir):
    text = (data_dir / "control.toml").read_text()
    cases = {
        "unknown": (text.replace("[pid]\n", "[pid]\nf_n = 3.0\n"), "pid.f_n"),
        "typo": (text.replace("d_n_s_per_m = 200.0\n", "d_n_s_per_n = 200.0\n"), "did you mean 'pid.d_n_s_per_m'"),
        "table": (text.replace("[pid]\n", "[pid.extra]\nx = 1\n[pid]\n"), "pid.extra"),
        "type": (text.replace("p_n_per_m = 15000.0", 'p_n_per_m = "stiff"'), "pid.p_n_per_m"),
        "negative": (text.replace("stiffness_n_per_m = 600.0", "stiffness_n_per_m = -600.0"),
                     "impedance.stiffness_n_per_m"),
        "section": (text.replace("[safety]", "[safty]"), "safty"),
    }
    for name, (body, key) in cases.items():
        path = tmp_path / f"{name}.toml"
        path.write_text(body)
        with pytest.raises(InputError) as info:
            load_control(path)
        assert str(path) in str(info.value) and key in str(info.value), (name, str(info.value))
    # A user's file holds what it changes; the rest is data/control.toml's (layered over it).
    few = tmp_path / "few.toml"
    few.write_text("[pid]\np_n_per_m = 20000.0\n")
    mine = load_control(few)
    assert mine.pid.p == 20000.0 and mine.pid.d == 200.0 and mine.source == str(few)
    with pytest.raises(InputError, match="no such file"):
        load_control(tmp_path / "absent.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[pid\n")
    with pytest.raises(InputError, match="not valid TOML"):
        load_control(bad)
