"""The Whittle fit of SDOF spectra: Gaussian records of known modes, and what it refuses."""
import numpy as np
from scipy import signal

from fusion.sdof_fit import periodogram, refine_modes

FS = 40.0


def _sdof_record(rng, n, modes, noise=0.0):
    """A Gaussian record: white noise through each mode's discrete resonator (impulse invariance)."""
    x = np.zeros(n)
    for f, z, gain in modes:
        wn = 2 * np.pi * f / FS
        pole = np.exp(-z * wn + 1j * wn * np.sqrt(1 - z * z))
        x += gain * signal.lfilter([1.0], [1.0, -2 * pole.real, abs(pole) ** 2], rng.standard_normal(n))
    return x + noise * rng.standard_normal(n)


def test_the_periodogram_holds_the_variance():
    rng = np.random.default_rng(0)
    y = rng.standard_normal(4000)
    f, p = periodogram(y, FS)
    # Parseval for the one-sided density: sum(p) df ~ mean(y^2) (DC and Nyquist counted twice)
    assert abs(np.sum(p) * (f[1] - f[0]) - np.mean(y ** 2)) < 0.01 * np.mean(y ** 2)


def test_a_close_pair_keeps_each_damping_within_its_stated_uncertainty():
    # 1.72 Hz at 1 % beside a weaker 1.87 Hz at 1.2 % (the Wilford-like pair), 600 s, a white floor;
    # starts 20 % off in damping and 3 mHz off in frequency, as SSI leaves them
    truth = ((1.72, 0.010, 1.0), (1.87, 0.012, 0.5))
    z_err, f_err = [], []
    for seed in range(6):
        rng = np.random.default_rng(seed)
        x = _sdof_record(rng, int(600 * FS), truth, noise=0.02)
        fits = refine_modes(x, FS, [1.723, 1.867], [0.012, 0.0145])
        for (f, z, _), fit in zip(truth, fits):
            assert fit is not None
            z_err.append((fit.damping_ratio - z) / fit.damping_std)
            f_err.append((fit.freq_hz - f) / fit.freq_std_hz)
            # the stated sigma claims no more than the record allows: f sqrt(zeta / (2 pi f T)) is
            # the bound of a mode alone on no noise (the weak one beside its neighbour gets more)
            assert fit.freq_std_hz > 0.7 * f * np.sqrt(z / (2 * np.pi * f * 600.0))
    # the normalised errors of a covariance that tells the truth
    assert np.sqrt(np.mean(np.square(z_err))) < 1.6
    assert np.sqrt(np.mean(np.square(f_err))) < 1.6


def test_a_start_with_no_resonance_under_it_is_refused():
    rng = np.random.default_rng(1)
    x = rng.standard_normal(int(300 * FS))
    fits = refine_modes(x, FS, [3.0], [0.01])
    # nothing to resolve: no fit, a fit run to the damping bound, or one with no damping to state
    assert fits[0] is None or fits[0].broad or fits[0].damping_std > fits[0].damping_ratio


def test_no_modes_give_no_fits():
    assert refine_modes(np.zeros(100), FS, [], []) == []


def test_a_resonance_has_evidence_and_noise_has_none():
    from fusion.sdof_fit import mode_evidence

    rng = np.random.default_rng(3)
    n = int(300 * FS)
    noise = 0.05 * rng.standard_normal(n)
    fit, ev = mode_evidence(_sdof_record(rng, n, ((4.0, 0.01, 0.3),), 0.0) + noise, FS, 4.01, 0.012)
    assert fit is not None and not fit.broad and abs(fit.freq_hz - 4.0) < 0.01
    assert ev > 200  # 282 on this record: well over the identifier's 100
    # white noise, and a smooth coloured one: no resonance to explain, at any of these starts
    red = np.cumsum(rng.standard_normal(n)) * 1e-3
    for x in (noise, red - np.mean(red)):
        for f0 in (2.0, 5.0, 9.0):
            fit, ev = mode_evidence(x, FS, f0, 0.01)
            assert fit is None or fit.broad or not ev >= 100.0, (f0, fit, ev)


def test_a_found_neighbour_inside_the_band_is_fitted_with_the_proposed_mode():
    from fusion.sdof_fit import mode_evidence

    # a weak, broad mode 0.27 Hz above a narrow one (drawn deck 119's 9.27 Hz at 2 % beside 9.00 Hz
    # at 0.5 %): alone in its band the proposed mode's fit runs onto the narrow peak; with the
    # found mode in the fit it stays on its own resonance, and its evidence is over the floor and
    # that mode together
    for seed in range(3):
        rng = np.random.default_rng(seed)
        x = _sdof_record(rng, int(600 * FS), ((9.0, 0.005, 0.02), (9.27, 0.02, 0.03)), noise=0.02)
        alone, _ = mode_evidence(x, FS, 9.33, 0.02)
        assert alone is not None and abs(alone.freq_hz - 9.0) < 0.1  # 9.08-9.10 on these records
        fit, ev = mode_evidence(x, FS, 9.33, 0.02, others=[(9.08, 0.019)])
        assert fit is not None and not fit.broad and abs(fit.freq_hz - 9.27) < 0.06, fit
        assert 150 < ev < 300, ev  # 182-236 on these records


def test_only_fits_the_groups_of_the_flagged_modes_and_those_as_they_are_without_it():
    # the pair is one group, 5 Hz another: flagging 1.87 Hz fits the pair alone, each as in the
    # whole fit (the identifier's step 8 uses only the refits of the modes it flags)
    rng = np.random.default_rng(4)
    x = _sdof_record(rng, int(300 * FS), ((1.72, 0.010, 1.0), (1.87, 0.012, 0.5), (5.0, 0.01, 0.5)), noise=0.02)
    starts = ([1.723, 1.867, 5.004], [0.012, 0.0145, 0.011])
    whole = refine_modes(x, FS, *starts)
    some = refine_modes(x, FS, *starts, only=[False, True, False])
    assert all(w is not None for w in whole)
    assert some[0] == whole[0] and some[1] == whole[1] and some[2] is None
