"""The fuzzy block against scikit-fuzzy's Mamdani ControlSystem built from the same configuration."""

from __future__ import annotations

import numpy as np
import pytest

from jawcore.errors import InputError
from replay.control import load_control
from replay.fuzzy import FuzzyVariable, check_variable, evaluate, evaluate_batch

skfuzzy = pytest.importorskip("skfuzzy")
from skfuzzy import control as ctrl  # noqa: E402


def skfuzzy_simulation(system, cache: bool = False) -> ctrl.ControlSystemSimulation:
    """scikit-fuzzy's ControlSystem from a replay.fuzzy.FuzzySystem: the same universes (np.linspace
    over each variable's resolution), triangles (trimf, shoulders at the universe edges) and rules;
    skfuzzy's defaults do the rest (min AND, min implication, max aggregation, centroid)."""
    variables = []
    for var, kind in ((system.error, ctrl.Antecedent), (system.rate, ctrl.Antecedent), (system.gain, ctrl.Consequent)):
        v = kind(var.universe, var.name)
        p = var.peaks
        for k, term in enumerate(system.terms):
            left = p[k - 1] if k > 0 else p[0]
            right = p[k + 1] if k < len(p) - 1 else p[-1]
            v[term] = skfuzzy.trimf(v.universe, [left, p[k], right])
        variables.append(v)
    error, rate, gain = variables
    gain.defuzzify_method = "centroid"
    rules = [ctrl.Rule(error[system.terms[i]] & rate[system.terms[j]], gain[system.terms[system.rules[i][j]]])
             for i in range(len(system.terms)) for j in range(len(system.terms))]
    return ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules), cache=cache)


def skfuzzy_outputs(system, error: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """scikit-fuzzy's outputs for arrays of inputs (its array path: the same find_memberships and
    centroid per element as its scalar path, checked below)."""
    sim = skfuzzy_simulation(system)
    sim.input[system.error.name] = np.asarray(error, dtype=float)
    sim.input[system.rate.name] = np.asarray(rate, dtype=float)
    sim.compute()
    return np.asarray(sim.output[system.gain.name], dtype=float)


def cross_check_inputs(system) -> tuple[np.ndarray, np.ndarray]:
    """>= 1000 input pairs: every pair of MF peaks and universe edges, peaks with off-grid and
    out-of-range partners, points just beside peaks, random points, far out of range."""
    rng = np.random.default_rng(7)
    pe, pr = np.asarray(system.error.peaks), np.asarray(system.rate.peaks)
    e_grid, r_grid = np.meshgrid(pe, pr, indexing="ij")  # 49 peak pairs, incl. the 4 corners
    specials = np.array([-5.0, -1.5, -1.0000001, 1.0000001, 1.5, 5.0, 0.5, -0.5, 1 / 6, -1 / 6])
    e = [e_grid.ravel(), np.repeat(pe, specials.size), np.tile(specials, pe.size),
         pe[rng.integers(0, pe.size, 200)] + rng.choice([-1e-9, 1e-9, -1e-3, 1e-3], 200),
         rng.uniform(-1.3, 1.3, 600), rng.uniform(-0.2, 0.2, 100)]
    r = [r_grid.ravel(), np.tile(specials, pe.size), np.repeat(pr, specials.size),
         rng.uniform(-1.2, 1.2, 200), rng.uniform(-1.3, 1.3, 600), rng.uniform(-0.2, 0.2, 100)]
    return np.concatenate(e), np.concatenate(r)


@pytest.fixture(scope="module")
def system():
    return load_control().fuzzy


@pytest.fixture(scope="module")
def reference(system):
    e, r = cross_check_inputs(system)
    return e, r, skfuzzy_outputs(system, e, r)


def test_scalar_path_equals_scikit_fuzzy(system, reference):
    e, r, expected = reference
    assert e.size >= 1000
    ours = np.array([evaluate(system, a, b) for a, b in zip(e, r)])
    np.testing.assert_allclose(ours, expected, rtol=0, atol=1e-9)


def test_batched_path_equals_scikit_fuzzy(system, reference):
    e, r, expected = reference
    np.testing.assert_allclose(evaluate_batch(system, e, r), expected, rtol=0, atol=1e-9)


def test_scikit_fuzzy_array_path_is_its_scalar_path(system, reference):
    # The oracle above uses skfuzzy's array inputs (fast); its one-at-a-time compute() agrees.
    e, r, expected = reference
    sim = skfuzzy_simulation(system)
    idx = np.r_[0:4, 48:52, 700:704]  # peak pairs, out-of-range partners, random points
    for k in idx:
        sim.input[system.error.name] = e[k]
        sim.input[system.rate.name] = r[k]
        sim.compute()
        assert sim.output[system.gain.name] == pytest.approx(expected[k], abs=1e-12)


def test_the_discretised_centroid_is_what_is_matched(system):
    # On a coarser output universe skfuzzy's answer moves by far more than 1e-9, and ours with it:
    # the match above is of the sampled centroid, not an accident of a fine grid.
    from dataclasses import replace

    coarse = replace(system, gain=replace(system.gain, resolution=13))
    e, r = np.array([0.21, -0.47, 0.05]), np.array([0.33, 0.12, -0.61])
    fine_sk, coarse_sk = skfuzzy_outputs(system, e, r), skfuzzy_outputs(coarse, e, r)
    assert np.max(np.abs(fine_sk - coarse_sk)) > 1e-4
    np.testing.assert_allclose(evaluate_batch(coarse, e, r), coarse_sk, rtol=0, atol=1e-9)


def test_rule_base_antisymmetry_and_saturation(system):
    rng = np.random.default_rng(3)
    e, r = rng.uniform(-1.2, 1.2, 300), rng.uniform(-1.2, 1.2, 300)
    np.testing.assert_allclose(evaluate_batch(system, e, r), -evaluate_batch(system, -e, -r), atol=1e-12)
    assert evaluate(system, 0.0, 0.0) == pytest.approx(0.0, abs=1e-15)
    assert evaluate(system, 7.0, -3.0) == evaluate(system, 1.0, -1.0)  # shoulders saturate


def test_nan_input_is_refused(system):
    with pytest.raises(ValueError):
        evaluate(system, float("nan"), 0.0)
    with pytest.raises(ValueError):
        evaluate_batch(system, np.array([0.0, np.nan]), np.zeros(2))


def test_variable_checks():
    peaks = tuple(np.linspace(-1, 1, 7))
    assert check_variable(FuzzyVariable("x", peaks, 61, 1.0), 7) is None
    assert "grid" in check_variable(FuzzyVariable("x", peaks, 100, 1.0), 7)
    assert "increasing" in check_variable(FuzzyVariable("x", peaks[::-1], 61, 1.0), 7)
    assert "7 peaks" in check_variable(FuzzyVariable("x", peaks[:5], 61, 1.0), 7)
    assert "scale" in check_variable(FuzzyVariable("x", peaks, 61, 0.0), 7)


def test_configuration_errors_name_file_and_key(tmp_path, data_dir):
    text = (data_dir / "control.toml").read_text()
    cases = {
        "off-grid": (text.replace("resolution = 301", "resolution = 300"), "fuzzy.gain_rate.resolution"),
        "bad term": (text.replace('["z",  "ns", "nm", "nl"', '["z",  "nx", "nm", "nl"', 1), "fuzzy.rules"),
        "unknown key": (text.replace("[fuzzy.force_error]", "[fuzzy.force_error]\nwidth = 2", 1),
                        "fuzzy.force_error.width"),
        "typo": (text.replace("scale = 10.0\n", "scal = 10.0\n", 1), "did you mean 'fuzzy.rate_of_force.scale'"),
    }
    for name, (body, key) in cases.items():
        path = tmp_path / f"{name}.toml"
        path.write_text(body)
        with pytest.raises(InputError) as info:
            load_control(path)
        message = str(info.value)
        assert str(path) in message and key in message, (name, message)
        assert "\n" not in message
