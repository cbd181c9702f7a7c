"""The random ambient deck: each mode's variance and where its power sits."""
import numpy as np
import pytest
from scipy import signal, stats

from drivers.sim.ambient import AmbientDeck, AmbientMode, _band_weights, draw_modes


def test_each_mode_has_its_variance_and_its_peak_at_its_frequency():
    mode = AmbientMode(2.0, 0.01, 1e-3)
    deck = AmbientDeck.draw((mode,), seed=3)
    t = np.arange(0, 1200, 0.02)
    h = deck.height_m(t)
    assert h.std() == pytest.approx(1e-3, rel=0.1)  # one realisation of a narrow-band process
    f, p = signal.welch(h, fs=50.0, nperseg=8192)
    assert f[np.argmax(p)] == pytest.approx(2.0, abs=0.02)
    # power spreads over the half-power band, not one line: a random response
    half = p > 0.5 * p.max()
    assert 0.005 < np.ptp(f[half]) + (f[1] - f[0]) < 0.2


def test_velocity_and_acceleration_are_the_heights_derivatives():
    deck = AmbientDeck.draw(seed=1, duration_s=60.0)
    t = np.arange(0.0, 20.0, 1e-4)
    h, v, a = deck.height_m(t), deck.vel_mps(t), deck.accel_mps2(t)
    # central differences at 0.1 ms are exact to ~1e-8 here; the rest is the interpolation's
    assert np.abs(np.gradient(h, t)[1:-1] - v[1:-1]).max() < 1e-4 * np.abs(v).max()
    assert np.abs(np.gradient(v, t)[1:-1] - a[1:-1]).max() < 3e-4 * np.abs(a).max()
    # on the grid the values are the exact sums; the process repeats after its period only
    k = np.arange(0, 1000, 7)
    np.testing.assert_allclose(deck.height_m(k * deck.step_s), deck.grid[0][k], rtol=1e-12, atol=1e-18)
    assert deck.period_s >= 4 * 60.0
    np.testing.assert_allclose(deck.accel_mps2(t[:500] + deck.period_s), a[:500], rtol=1e-9, atol=1e-12)
    assert deck.modes_hz == sorted(m.freq_hz for m in deck.modes)


def test_the_response_is_gaussian_with_a_continuous_skirt():
    """A real SDOF response's periodogram scatters about its PSD as chi-square(2) at every
    frequency, the far skirt included: no isolated lines with empty bins between them (the
    cosine sum this twin drew before, spaced ever wider away from the peak, left the median
    bin of the skirt beyond ~15 half-power widths at 0.3-17 % of the mean)."""
    mode = AmbientMode(2.0, 0.01, 1e-3)
    for seed in (2, 3, 4):
        deck = AmbientDeck.draw((mode,), seed=seed, duration_s=600.0)
        h = deck.height_m(np.arange(0, 600, 0.02))
        f, p = signal.periodogram(h, fs=50.0, window="hann")
        skirt = ((f > 2.33) & (f < 2.5)) | ((f > 1.45) & (f < 1.7))  # 16-28 half-power widths out
        r = p[skirt] / _band_weights(f[skirt], mode)
        assert 0.5 < np.median(r) / r.mean() < 0.9  # chi-square(2): ln 2 = 0.69
        assert abs(stats.kurtosis(h, fisher=False) - 3.0) < 0.3  # Gaussian
    # and each mode's variance is its rms^2 on average over realisations
    sd = [AmbientDeck.draw((mode,), seed=s, duration_s=1200.0).height_m(np.arange(0, 1200, 0.02)).std()
          for s in range(12)]
    assert np.mean(sd) == pytest.approx(1e-3, rel=0.04)


def test_a_deck_too_long_for_its_grid_is_refused():
    with pytest.raises(ValueError, match="grid points"):
        AmbientDeck.draw(duration_s=30 * 86400.0)


def test_drawn_modes_respect_ranges_and_separation():
    modes = draw_modes(np.random.default_rng(5), 6, freq_range_hz=(1.0, 5.0), min_separation_hz=0.3)
    f = [m.freq_hz for m in modes]
    assert f == sorted(f) and min(np.diff(f)) >= 0.3 and all(1.0 <= x <= 5.0 for x in f)
    assert all(0.005 <= m.damping_ratio <= 0.02 for m in modes)


def test_a_bound_on_acceleration_keeps_the_draws_frequencies_and_damping():
    # the benchmark's bounded set is the plain set with only the too-strong modes made smaller
    for seed in range(10):
        plain = draw_modes(np.random.default_rng(seed))
        bounded = draw_modes(np.random.default_rng(seed), max_accel_rms_mps2=0.2)
        assert [(m.freq_hz, m.damping_ratio) for m in bounded] == [(m.freq_hz, m.damping_ratio) for m in plain]
        for m, p in zip(bounded, plain):
            accel = (2 * np.pi * m.freq_hz) ** 2 * m.rms_m
            assert accel <= 0.2 * (1 + 1e-12) and m.rms_m <= p.rms_m * (1 + 1e-12)
            assert m.rms_m >= min(0.05e-3, 0.2 / (2 * np.pi * m.freq_hz) ** 2) * (1 - 1e-12)
    # and without it the draw is the one it always was: 1.5 mm at 12 Hz is 8.5 m/s^2 RMS
    top = draw_modes(np.random.default_rng(3), 1, freq_range_hz=(12.0, 12.0), rms_range_m=(1.5e-3, 1.5e-3))
    assert top[0].rms_m == pytest.approx(1.5e-3)


def test_a_mode_outside_physics_is_refused():
    with pytest.raises(ValueError, match="damping"):
        AmbientDeck.draw((AmbientMode(2.0, 0.0, 1e-3),))
