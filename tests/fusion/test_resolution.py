"""fusion.resolution: the least damping a record resolves, against what the identifier makes of
steady sines (lines: their damping falls below the floor) and the Whittle fit of a damped mode."""
import numpy as np
import pytest

from fusion.resolution import damping_floor
from fusion.oma import OmaSettings, identify_modes
from fusion.pipeline import mode_dict
from fusion.sdof_fit import refine_modes


def test_the_floor_is_one_bin_as_a_half_width_and_unknown_lengths_have_none():
    assert damping_floor(2.0, 300.0) == 1.0 / 600.0
    np.testing.assert_allclose(damping_floor([1.0, 10.0], 100.0), [0.01, 0.001])
    assert np.isnan(damping_floor(2.0, 0.0)) and np.isnan(damping_floor(0.0, 300.0))


def test_steady_sines_are_identified_below_the_floor_and_a_damped_mode_above_it():
    fs, T = 25.0, 300.0
    t = np.arange(0, T, 1 / fs)
    rng = np.random.default_rng(3)
    # two steady sines (the default simulated deck's kind of mode): the identifier gives them a
    # damping of ~1e-6 with a sigma as small, which the record cannot tell from a line
    lines = 1e-3 * (np.sin(2 * np.pi * 1.73 * t) + np.sin(2 * np.pi * 4.3 * t)) + 2e-5 * rng.standard_normal(len(t))
    found = identify_modes(lines, fs, OmaSettings(0.5, 10.0))
    assert [round(m.freq_hz, 2) for m in found] == [1.73, 4.3]
    for m in found:
        assert m.damping_ratio < 0.01 * damping_floor(m.freq_hz, T), m
        # each mode carries the floor of the record it came from, and the report gives it
        assert m.damping_floor == pytest.approx(damping_floor(m.freq_hz, T), rel=1e-3), m
        assert mode_dict(m)["damping_floor"] == m.damping_floor
    # a mode at 2 % (white noise through its SDOF filter): well above the floor of 300 s at 2 Hz
    from scipy import signal
    w0, z = 2 * np.pi * 2.0, 0.02
    b, a = signal.bilinear([1.0], [1.0 / w0 ** 2, 2 * z / w0, 1.0], fs)
    resp = signal.lfilter(b, a, rng.standard_normal(len(t)))
    (fit,) = refine_modes(resp, fs, [2.0], [0.02])
    assert fit is not None and fit.damping_ratio > 5 * damping_floor(2.0, T), fit
