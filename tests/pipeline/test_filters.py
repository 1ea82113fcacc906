"""Moving average and Butterworth against direct computation and their analytic responses."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import filters


def _direct_moving_average(x, window):
    """Mean of the existing samples of i - window//2 .. i + (window-1)//2, one sample at a time."""
    out = np.full_like(x, np.nan)
    for i in range(len(x)):
        lo, hi = max(0, i - window // 2), min(len(x), i + (window - 1) // 2 + 1)
        for j in range(x.shape[1]):
            seg = x[lo:hi, j]
            if np.isfinite(x[i, j]):
                out[i, j] = np.nanmean(seg)
    return out


@pytest.mark.parametrize("window", [1, 4, 5, 200])
def test_moving_average_is_the_centred_mean_of_existing_samples(window):
    rng = np.random.default_rng(window)
    x = rng.normal(size=(500, 3))
    x[100:130, 1] = np.nan
    x[7, 2] = np.nan
    got = filters.moving_average(x, window)
    assert np.allclose(got, _direct_moving_average(x, window), equal_nan=True, atol=1e-12)
    for n in (300, 150, 7, 1):  # also records shorter than the window
        clean = rng.normal(size=(n, 2))
        assert np.allclose(filters.moving_average(clean, window), _direct_moving_average(clean, window), atol=1e-10)


def _dirichlet(f, n, fs):
    """The textbook gain of an n-sample moving average, written out independently."""
    w = 2 * np.pi * f / fs
    return abs(np.sin(n * w / 2) / (n * np.sin(w / 2)))


def _measured_gain(filtered, x, rate, f, margin):
    """Least-squares amplitude of the f-Hz component of filtered/x, away from the edges."""
    t = np.arange(len(x)) / rate
    basis = np.stack([np.cos(2 * np.pi * f * t), np.sin(2 * np.pi * f * t), np.ones_like(t)], 1)[margin:-margin]
    amp = lambda y: np.hypot(*np.linalg.lstsq(basis, y[margin:-margin], rcond=None)[0][:2])
    return amp(filtered) / amp(x)


@pytest.mark.parametrize("rate", [60.0, 120.0, 200.0, 250.0, 500.0, 1000.0, 2000.0])
def test_attenuation_warning_matches_the_analytic_and_the_measured_response(rate):
    window, chew = 200, 1.0
    t = np.arange(int(rate * 20)) / rate
    x = np.sin(2 * np.pi * chew * t + 0.3)
    gain = _measured_gain(filters.moving_average(x[:, None], window)[:, 0], x, rate, chew, window)
    analytic = _dirichlet(chew, window, rate)
    assert gain == pytest.approx(analytic, abs=2e-3)
    assert filters.moving_average_response(chew, window, rate) == pytest.approx(analytic, abs=1e-12)
    warning = filters.attenuation_warning(window, rate, chew, limit=0.05)
    assert (warning is not None) == (analytic < 0.95)
    if warning:
        assert f"{100 * analytic:.0f} %" in warning and f"{rate:g} Hz" in warning


def test_design_figures_for_the_papers_window():
    # DESIGN.md: 76 % of a 1 Hz chewing motion at 500 Hz, 0 % at 200 Hz.
    assert filters.moving_average_response(1.0, 200, 500.0) == pytest.approx(0.757, abs=0.001)
    assert filters.moving_average_response(1.0, 200, 200.0) == pytest.approx(0.0, abs=1e-12)
    assert filters.attenuation_warning(200, 4000.0, 1.0) is None  # 99 % passes


@pytest.mark.parametrize("freq", [1.0, 5.0, 10.0, 20.0])
def test_butterworth_is_zero_phase_with_its_stated_response(freq):
    rate, cutoff, order = 200.0, 10.0, 4
    t = np.arange(4000) / rate
    x = np.sin(2 * np.pi * freq * t)
    y = filters.butterworth(x, cutoff, rate, order)
    gain = _measured_gain(y, x, rate, freq, 200)
    expected = 1.0 / (1.0 + (np.tan(np.pi * freq / rate) / np.tan(np.pi * cutoff / rate)) ** (2 * order))
    assert gain == pytest.approx(expected, abs=2e-3)
    assert filters.butterworth_response(freq, cutoff, rate, order)[0] == pytest.approx(expected, abs=1e-9)
    if expected > 0.1:  # zero phase: the output is in phase with the input
        lag = np.angle(np.sum(y[200:-200] * np.exp(-2j * np.pi * freq * t[200:-200])))
        assert abs(lag - np.angle(np.sum(x[200:-200] * np.exp(-2j * np.pi * freq * t[200:-200])))) < 1e-3


def test_butterworth_keeps_gaps_and_filters_around_them():
    rate = 100.0
    x = np.sin(2 * np.pi * np.arange(1000) / rate)[:, None].repeat(2, 1)
    x[400:450, 0] = np.nan
    y = filters.butterworth(x, 6.0, rate)
    assert np.isnan(y[400:450, 0]).all() and np.isfinite(y[:400, 0]).all() and np.isfinite(y[450:, 0]).all()
    assert np.abs(y[50:-50, 1] - x[50:-50, 1]).max() < 1e-3  # 1 Hz passes a 6 Hz low-pass
    assert np.abs(y[:, 1] - x[:, 1]).max() < 0.02  # edges: odd-reflection padding


def test_chewing_frequency_counts_cycles_through_rest_noise_gaps_and_alternating_strokes():
    rng = np.random.default_rng(5)
    rate = 120.0
    t = np.arange(int(rate * 15)) / rate
    chew = 1.37
    phase = np.clip(t - 2, 0, None) * chew
    cycle, u = np.floor(phase), phase % 1
    # Alternating strokes: a deep opening, then a shallow one with a second bump (grinding).
    deep = 8e-3 * 0.5 * (1 - np.cos(2 * np.pi * np.clip(u / 0.7, 0, 1)))
    shallow = 3e-3 * np.sin(np.pi * np.clip(u / 0.7, 0, 1)) ** 2 * (1 + 0.5 * np.cos(4 * np.pi * u))
    opening = np.where(t > 2, np.where(cycle % 2 == 0, deep, shallow), 0.0)
    opening += rng.normal(0, 5e-5, t.shape)
    opening[(u > 0.25) & (u < 0.45) & (cycle % 2 == 0)] = np.nan  # lost at every full opening
    assert filters.chewing_frequency(opening, rate) == pytest.approx(chew, rel=0.01)
    onsets = filters.cycle_onsets(opening)
    assert len(onsets) == int(phase[-1]) + 1
    assert np.isnan(filters.chewing_frequency(np.zeros(500), rate))
