"""Mode extraction on synthetic multi-mode signals with damping, noise and bursts."""
import numpy as np
import pytest

from drivers.sim.motion import DampedMode, ModeSum
from fusion.spectrum import find_modes, resample_uniform, welch_spectrum

FS = 100.0


def freqs(modes):
    return [m.freq_hz for m in modes]


def test_steady_modes_are_found_precisely_with_their_amplitude():
    rng = np.random.default_rng(0)
    t = np.arange(0, 120, 1 / FS)
    x = 0.01 * np.sin(2 * np.pi * 1.7 * t) + 0.004 * np.sin(2 * np.pi * 3.3 * t + 1) \
        + 0.002 * rng.standard_normal(len(t))
    modes = find_modes(x, FS)
    assert len(modes) == 2
    assert freqs(modes) == pytest.approx([1.7, 3.3], abs=0.005)
    assert modes[0].amplitude == pytest.approx(0.01, rel=0.2)
    assert modes[1].amplitude == pytest.approx(0.004, rel=0.2)
    assert modes[0].snr_db > modes[1].snr_db > 10


def test_a_small_high_mode_is_found_beside_a_large_low_one():
    # Wilford's 10.05 Hz: 60 dB below the main mode, above its own local floor
    rng = np.random.default_rng(1)
    t = np.arange(0, 200, 1 / FS)
    x = 0.02 * np.sin(2 * np.pi * 1.72 * t) + 2e-5 * np.sin(2 * np.pi * 10.05 * t) \
        + 2e-5 * rng.standard_normal(len(t))
    assert freqs(find_modes(x, FS)) == pytest.approx([1.72, 10.05], abs=0.005)


def test_damped_modes_in_noise():
    rng = np.random.default_rng(2)
    t = np.arange(0, 300, 1 / FS)
    motion = ModeSum([DampedMode(1.72, 0.004, 0.01, 0.3, ((100.0, 0.012),)),
                      DampedMode(1.87, 0.0008, 0.01, 2.0, ((100.0, 0.0015),)),
                      DampedMode(2.905, 0.0004, 0.015, 0.7, ((100.0, 0.0008),))])
    x = motion.height_m(t) + 2e-5 * rng.standard_normal(len(t))
    assert freqs(find_modes(x, FS)) == pytest.approx([1.72, 1.87, 2.905], abs=0.01)


@pytest.mark.parametrize("seed", range(5))
def test_noise_alone_has_no_mode(seed):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal(int(120 * FS))
    assert find_modes(x, FS) == []
    red = np.cumsum(rng.standard_normal(int(120 * FS))) * 1e-3  # random-walk drift
    assert find_modes(red, FS) == []


def test_edges_of_a_burst_are_not_modes():
    rng = np.random.default_rng(3)
    t = np.arange(0, 120, 1 / FS)
    burst = (t > 50) & (t < 56)  # six seconds of a 2.5 Hz tone, hard edges
    x = np.where(burst, 0.01 * np.sin(2 * np.pi * 2.5 * t), 0.0) + 1e-5 * rng.standard_normal(len(t))
    assert freqs(find_modes(x, FS)) == pytest.approx([2.5], abs=0.02)


def test_a_broad_hump_is_not_a_mode():
    rng = np.random.default_rng(4)
    from scipy import signal
    sos = signal.butter(2, [0.8, 1.6], btype="band", fs=FS, output="sos")  # a wide resonance, Q ~ 1.5
    x = signal.sosfilt(sos, rng.standard_normal(int(200 * FS)))
    assert find_modes(x, FS) == []


def test_spectrum_and_resampling_helpers():
    t = np.cumsum(np.full(1000, 0.01)) + np.random.default_rng(0).uniform(-1e-4, 1e-4, 1000)
    x = np.sin(2 * np.pi * 3 * t)
    xu, fs = resample_uniform(t, x)
    assert fs == pytest.approx(100.0, rel=1e-3)
    sp = welch_spectrum(xu, fs, window_s=4.0)
    assert sp.freq_hz[np.argmax(sp.psd)] == pytest.approx(3.0, abs=0.25)
    with pytest.raises(ValueError):
        welch_spectrum(np.zeros(5), 100.0)
