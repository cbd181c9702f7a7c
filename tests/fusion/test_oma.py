"""The OMA identifier: SSI-cov on closed forms, free decays, ambient decks and noise."""
import dataclasses

import numpy as np
import pytest

from drivers.sim.ambient import AmbientDeck, AmbientMode, draw_modes
from drivers.sim.motion import DampedMode, ModeSum
from fusion.errors import FusionError
from fusion.oma import OmaSettings, identify_modes, prepare
from fusion.ssi import block_toeplitz, correlations, left_singular_vectors, ssi_cov

FS = 50.0
BAND = OmaSettings(fmin_hz=0.2, fmax_hz=15.0)


def drawn_deck(deck: int, *, duration_s: float = 600.0, fs_hz: float = FS, bounded: bool = False):
    """The benchmark's drawn deck ``deck`` (benchmarks/ambient_modes.py): its modes and its height
    record (m) at ``fs_hz``; ``bounded``: each mode at most 0.2 m/s^2 RMS (``--sets bounded``)."""
    modes = draw_modes(np.random.default_rng(deck), **({"max_accel_rms_mps2": 0.2} if bounded else {}))
    x = AmbientDeck.draw(modes, seed=10_000 + deck, duration_s=duration_s).height_m(np.arange(0, duration_s, 1 / fs_hz))
    return modes, x


def miss_hz(x, freq_hz: float, settings: OmaSettings = BAND, fs_hz: float = FS) -> tuple[float, list[float]]:
    """How far the identifier's nearest mode on ``x`` lies from ``freq_hz`` (Hz), and what it found."""
    found = [m.freq_hz for m in identify_modes(x, fs_hz, settings)]
    return min((abs(f - freq_hz) for f in found), default=np.inf), found


def assert_kept_and_lost_with(deck: int, k: int, **changed) -> None:
    """Drawn deck ``deck``'s mode ``k`` is found (within 0.01 Hz) with the settings, and lost
    (nothing within 0.1 Hz) with the settings ``changed``."""
    import dataclasses

    modes, x = drawn_deck(deck)
    miss, found = miss_hz(x, modes[k].freq_hz)
    assert miss < 0.01, found
    miss, found = miss_hz(x, modes[k].freq_hz, dataclasses.replace(BAND, **changed))
    assert miss > 0.1, found


def test_correlations_are_the_unbiased_lagged_products():
    rng = np.random.default_rng(0)
    y = rng.standard_normal(500)
    r = correlations(y, 7)
    for k in (0, 1, 7):
        assert r[k] == pytest.approx(np.dot(y[k:], y[:len(y) - k]) / (len(y) - k), rel=1e-12)
    t = block_toeplitz(np.arange(10.0), 3)
    assert t.tolist() == [[3, 2, 1], [4, 3, 2], [5, 4, 3]]


def test_the_hankel_eigenvectors_span_the_svds_subspaces():
    # one channel's Toeplitz matrix with its columns reversed is symmetric: its eigenvectors by
    # |eigenvalue| span the same leading subspaces as the SVD's left singular vectors, at every order
    rng = np.random.default_rng(1)
    lags = np.arange(241) / FS
    r = sum(np.exp(-z * 2 * np.pi * f * lags) * np.cos(2 * np.pi * f * lags + ph)
            for f, z, ph in ((1.3, 0.02, 0.3), (4.1, 0.01, 1.0), (7.7, 0.015, 2.0)))
    r = r + 1e-3 * rng.standard_normal(len(r))  # a noise subspace too
    t = block_toeplitz(r, 120)
    u_svd = np.linalg.svd(t)[0]
    u = left_singular_vectors(t)
    for n in (2, 6, 20, 60):
        cos = np.linalg.svd(u_svd[:, :n].T @ u[:, :n], compute_uv=False)
        assert cos.min() > 1 - 1e-9, f"order {n}: subspaces differ (least cosine {cos.min():.12f})"
    # a matrix that is no channel's Toeplitz: the general SVD
    m = rng.standard_normal((5, 5))
    assert np.allclose(np.abs(left_singular_vectors(m)), np.abs(np.linalg.svd(m)[0]))


def test_ssi_gives_the_exact_poles_of_noise_free_decaying_cosines():
    # correlations of a sum of modes are decaying cosines with the modes' poles: give them directly
    lags = np.arange(201) / FS
    modes = ((1.3, 0.02), (4.1, 0.01))
    r = sum(np.exp(-z * 2 * np.pi * f * lags) * np.cos(2 * np.pi * f * np.sqrt(1 - z * z) * lags + 0.3)
            for f, z in modes)
    p = ssi_cov(None, FS, block_rows=100, orders=range(2, 9, 2), r=r)
    at4 = p.order == 4
    assert sorted(p.freq_hz[at4]) == pytest.approx([1.3, 4.1], rel=1e-6)
    assert p.damping[at4][np.argsort(p.freq_hz[at4])] == pytest.approx([0.02, 0.01], rel=1e-5)
    assert p.stable[p.order == 6].sum() >= 2  # the two modes persist at the next order


def test_stability_in_frequency_alone_ignores_the_damping_criterion():
    # a weak mode's damping wanders between orders before its frequency does: the poles matched in
    # frequency are the same whatever the damping criterion, and hold every fully stable pole
    rng = np.random.default_rng(2)
    t = np.arange(0, 300, 1 / FS)
    x = AmbientDeck.draw((AmbientMode(1.72, 0.010, 1.0e-3), AmbientMode(1.87, 0.012, 0.4e-3)),
                         seed=3, duration_s=300.0).height_m(t) + 2e-5 * rng.standard_normal(len(t))
    y, fs = prepare(x, FS, BAND)
    kw = dict(block_rows=120, orders=range(2, 41, 2))
    p = ssi_cov(y, fs, **kw)
    none = ssi_cov(y, fs, damping_tol=0.0, **kw)
    assert not none.stable.any()
    assert np.array_equal(none.freq_stable, p.freq_stable)
    assert np.all(p.freq_stable[p.stable]) and p.freq_stable.sum() > p.stable.sum()


def test_free_decays_give_back_their_damping_within_the_stated_uncertainty():
    # people jumping every 20 s: each kick a free decay of 1.5 % damping at 2.3 Hz
    rng = np.random.default_rng(3)
    zeta = 0.015
    mode = DampedMode(2.3, 0.0, zeta, 0.0, tuple((5.0 + 20.0 * k, 0.004) for k in range(15)))
    t = np.arange(0, 300, 1 / FS)
    x = ModeSum((mode,)).height_m(t) + 2e-5 * rng.standard_normal(len(t))
    modes = identify_modes(x, FS, BAND)
    assert len(modes) == 1
    m = modes[0]
    assert m.freq_hz == pytest.approx(2.3, abs=0.005)
    assert np.isfinite(m.damping_std) and 0 < m.damping_std < 0.2 * zeta
    assert abs(m.damping_ratio - zeta) <= 3 * m.damping_std
    # natural or damped frequency: they differ by 0.3 mHz here
    assert abs(m.freq_hz - 2.3) <= 3 * m.freq_std_hz + 3e-4


def test_an_ambient_deck_fused_from_the_sensors_gives_every_mode_within_0p01_hz():
    from drivers.sim.trials import ambient_trial
    from fusion import pipeline

    # 600 s records: a mode's frequency scatters from record to record by about
    # f sqrt(zeta / (2 pi f T)) whatever the estimator (5 mHz for 10.05 Hz at 1 %, 2.4 mHz for
    # 1.87 Hz at 1.2 %), so 0.01 Hz is a hard bound only for the modes it is three of those
    # for. Of those, the weak 1.87 Hz (0.4 mm, 0.15 Hz above 1.72 Hz at 1 mm) is missed on some
    # Gaussian records (a stable pole group SSI does not form, or too little evidence over the
    # neighbour's skirt): in 6 of these 8, 70 % of the benchmark's 20. The stated uncertainty
    # must cover the error of every mode found; at most one spurious per record.
    found_in = {}
    for seed in range(8):
        d = ambient_trial(seed=seed)
        r = pipeline.run(d.t_accel_s, d.accel_mps2, d.t_gnss_s, d.height_m, d.quality, d.sigma_m)
        found = r.modes["fused"]
        truth = d.motion.modes
        assert sum(not any(abs(m.freq_hz - tm.freq_hz) < 0.01 for tm in truth) for m in found) <= 1
        for tm in truth:
            best = min(found, key=lambda m: abs(m.freq_hz - tm.freq_hz))
            scatter_hz = tm.freq_hz * np.sqrt(tm.damping_ratio / (2 * np.pi * tm.freq_hz * 600.0))
            if abs(best.freq_hz - tm.freq_hz) < 0.01:
                found_in[tm.freq_hz] = found_in.get(tm.freq_hz, 0) + 1
                assert abs(best.freq_hz - tm.freq_hz) < 3 * best.freq_std_hz + 1e-3, (seed, tm, best)
                assert 0 < best.damping_ratio < 0.05
            else:
                assert 3 * scatter_hz >= 0.01 or tm.freq_hz == 1.87, (seed, tm, best)
        rep = r.report()["modes"]["fused"]
        assert all(set(m) >= {"freq_hz", "freq_std_hz", "damping_ratio", "damping_std"} for m in rep)
    assert found_in[1.72] == found_in[2.104] == 8 and found_in[1.87] >= 6, found_in


def test_closely_spaced_ambient_modes_keep_their_damping():
    deck = AmbientDeck.draw((AmbientMode(1.72, 0.010, 1.0e-3), AmbientMode(1.87, 0.012, 0.5e-3),
                             AmbientMode(6.4, 0.008, 0.05e-3)), seed=5)
    t = np.arange(0, 900, 1 / FS)
    modes = identify_modes(deck.height_m(t), FS, BAND)
    assert [round(m.freq_hz, 1) for m in modes] == [1.7, 1.9, 6.4]
    for m, z in zip(modes, (0.010, 0.012, 0.008)):
        assert m.damping_ratio == pytest.approx(z, rel=0.35)


@pytest.mark.parametrize("colour", ["white", "red"])
def test_noise_alone_gives_no_mode(colour):
    rng = np.random.default_rng(11)
    x = rng.standard_normal(int(300 * FS))
    if colour == "red":  # integrated twice: the spectrum of a double-integrated accelerometer noise
        x = np.cumsum(np.cumsum(x)) * 1e-6
    assert identify_modes(x, FS, BAND) == []


def test_bad_input_says_what_is_wrong():
    with pytest.raises(FusionError, match="too short"):
        identify_modes(np.zeros(200), FS, BAND)
    x = np.zeros(20000)
    x[123] = np.nan
    with pytest.raises(FusionError, match="sample 123"):
        identify_modes(x, FS, BAND)
    with pytest.raises(FusionError, match="fmin_hz < fmax_hz"):
        OmaSettings(fmin_hz=5.0, fmax_hz=1.0)


def test_a_record_made_elsewhere_gives_its_six_modes_as_koma_does():
    # E. Cheynet's Lysefjord-bridge buffeting record (tests/data/modes/README.md): the
    # targets are still-air modes, the wind adds aerodynamic stiffness, so 3 % in frequency;
    # koma's covssi on this record gives 0.2050 0.3187 0.4385 0.5834 0.8548 1.1706 Hz
    import os

    d = np.load(os.path.join(os.path.dirname(__file__), "..", "data", "modes", "lysefjord_sim_rz1.npz"))
    st = OmaSettings(fmin_hz=0.1, fmax_hz=1.5, lag_s=40.0, block_min_s=300.0, floor_width_hz=0.3)
    modes = identify_modes(d["rz_m"].astype(float), float(d["fs_hz"]), st)
    assert len(modes) == 6
    koma_hz = [0.2050, 0.3187, 0.4385, 0.5834, 0.8548, 1.1706]
    assert [m.freq_hz for m in modes] == pytest.approx(koma_hz, abs=0.002)
    assert [m.freq_hz for m in modes] == pytest.approx(list(d["target_fn_hz"]), rel=0.03)
    assert all(0.0025 < m.damping_ratio < 0.01 for m in modes)


def test_a_weak_mode_on_the_skirt_of_a_strong_one_is_found_on_every_record():
    # the Wilford-like pair: 1.87 Hz at 0.4 mm, 0.15 Hz above 1.72 Hz at 1 mm; 600 s records
    # with a white floor. Per mode, the record leaves a frequency scatter of ~2 mHz, so 0.01 Hz
    # holds on every seed; damping scatters ~20 % (1.87 Hz at 1.2 %), so its errors are held
    # to the stated sigmas and their median to 25 %
    t = np.arange(0, 600, 1 / FS)
    truth = (AmbientMode(1.72, 0.010, 1.0e-3), AmbientMode(1.87, 0.012, 0.4e-3))
    z_rel, z_norm = [], []
    for seed in range(6):
        x = AmbientDeck.draw(truth, seed=seed).height_m(t) + 2e-5 * np.random.default_rng(seed).standard_normal(len(t))
        modes = identify_modes(x, FS, BAND)
        assert len(modes) == 2, (seed, modes)
        for m, tm in zip(modes, truth):
            assert abs(m.freq_hz - tm.freq_hz) < 0.01, (seed, m)
            z_rel.append(abs(m.damping_ratio - tm.damping_ratio) / tm.damping_ratio)
            z_norm.append((m.damping_ratio - tm.damping_ratio) / m.damping_std)
    assert np.median(z_rel) < 0.25
    assert np.sqrt(np.mean(np.square(z_norm))) < 2.0



@pytest.mark.parametrize("seed", [4, 19])
def test_the_paper_trial_gives_its_three_modes_and_no_hump_above_the_cutoff(seed):
    # The paper trial's fused height: its error is the GNSS's white noise up to the fusion's
    # crossover (~0.3 Hz with that accelerometer) and falls as f^-4 above it. The identifier's
    # high-pass at 0.2 Hz times that falling spectrum is a hump at 0.25-0.3 Hz that SSI put a
    # pole on in these seeds; the record has no mode there.
    from benchmarks.paper_trial import TRUE_MODES, readings
    from drivers.sim.trials import paper_trial
    from fusion.pipeline import run

    prof, cfg = readings("gm")
    d = paper_trial(seed, profile=prof)
    off = run(d.t_accel_s, d.accel_mps2, d.t_gnss_s, d.height_m, d.quality, None, "offline", cfg)
    found = [m.freq_hz for m in off.modes["fused"]]
    assert len(found) == len(TRUE_MODES), found
    assert found == pytest.approx(list(TRUE_MODES), abs=0.01)


def test_a_low_mode_over_the_noise_plateau_is_kept():
    # the plateau's rule (a peak's lower half-power point inside the band) must not lose a real
    # low mode: 0.45 Hz at 1 % standing over band-limited noise like the fused height's error
    from scipy import signal

    fs = 100.0
    t = np.arange(0, 60, 1 / fs)
    sos = signal.butter(2, 0.3, "lowpass", fs=fs, output="sos")
    sines = 0.010 * np.sin(2 * np.pi * 2.0 * t) + 0.005 * np.sin(2 * np.pi * 0.8 * t + 1.0)
    noise = signal.sosfiltfilt(sos, 0.01 * np.random.default_rng(0).standard_normal(len(t)))
    st = OmaSettings(fmin_hz=0.2, fmax_hz=15.0)
    assert [round(m.freq_hz, 2) for m in identify_modes(sines + noise, fs, st)] == [0.8, 2.0]
    low = AmbientDeck.draw((AmbientMode(0.45, 0.01, 0.002),), seed=1).height_m(t)
    found = [m.freq_hz for m in identify_modes(sines + noise + low, fs, st)]
    assert len(found) == 3 and found[0] == pytest.approx(0.45, abs=0.02), found


def test_two_overlapping_resonances_are_found_though_their_bodies_fill_the_running_floor():
    # two modes of equal strength half a hertz apart at 10 Hz, 1.7 % damping (half-power
    # widths 0.34 Hz), Gaussian records of 600 s: any running quantile of the spectrum around
    # them is their own bodies, 3 dB under their peaks, so a floor that does not take the
    # resonances out finds them in 3 of these 16 (and both of a pair in no record); judged over
    # the noise plus the other's skirt, they stand. In some records SSI puts one pole group
    # between the two (at order 60 with 4 s of lags it does not resolve them): those are lost
    # either way. A record scatters each by ~7 mHz (f sqrt(zeta / (2 pi f T))), so 0.025 Hz is
    # ~3.5 sigma
    from scipy import signal

    fs = 40.0
    truth = (9.745, 10.255)
    both = found = 0
    for seed in range(8):
        rng = np.random.default_rng(seed)
        n = int(600 * fs)
        x = 0.01 * rng.standard_normal(n)
        for f0, amp in ((3.0, 0.5), (truth[0], 1.0), (truth[1], 1.0)):
            zeta = 0.01 if f0 == 3.0 else 0.017
            wn = 2 * np.pi * f0 / fs
            pole = np.exp(-zeta * wn + 1j * wn * np.sqrt(1 - zeta * zeta))
            x += amp * signal.lfilter([1.0], [1.0, -2 * pole.real, abs(pole) ** 2], rng.standard_normal(n))
        modes = identify_modes(x, fs, BAND)
        assert any(abs(m.freq_hz - 3.0) < 0.01 for m in modes), (seed, modes)
        assert len(modes) <= 4, (seed, modes)
        hit = [any(abs(m.freq_hz - f0) < 0.025 for m in modes) for f0 in truth]
        found += sum(hit)
        both += all(hit)
    assert found >= 7 and both >= 3, (found, both)


def test_a_weak_mode_the_floor_drops_is_kept_where_its_fit_explains_the_periodogram():
    # the benchmark's drawn deck 111 (a tuning deck): 8.171 Hz at 0.065 mm between 6.47 Hz and
    # 9.40 Hz; its peak stays under the floor's threshold over the neighbours' skirts, but its
    # SDOF fit explains the periodogram (step 6); without that step it is lost
    assert_kept_and_lost_with(111, 3, min_evidence=0.0)


def test_a_fit_that_runs_from_its_start_is_searched_again_from_fitted_levels():
    # drawn deck 106 (a tuning deck): 11.80 Hz at 0.73 %, 0.14 mm, 0.2 Hz above 11.60 Hz at 1.4 mm.
    # Fitted from the truth itself, with the levels started at a peak bin and a low quantile, its
    # damping ran to 14 times the truth's (a mode swallowing its band); searched again with the
    # levels fitted first, it stays at its resonance (step 5)
    from fusion.sdof_fit import refine_modes

    modes, x = drawn_deck(106)
    y, fs = prepare(x, FS, BAND)
    fits = refine_modes(y, fs, [m.freq_hz for m in modes], [m.damping_ratio for m in modes], fmin_hz=BAND.fmin_hz)
    for ft, m in zip(fits, modes):
        assert ft is not None and abs(ft.freq_hz - m.freq_hz) < 0.01, (m, ft)
        assert 0.5 < ft.damping_ratio / m.damping_ratio < 1.5, (m, ft)


def test_a_dropped_candidate_is_fitted_with_its_found_neighbours():
    # the bounded drawn deck 119 (a tuning deck): 9.973 Hz at 1.8 %, 0.05 mm, 0.7 Hz above 9.27 Hz
    # at 2 % and 1.5 Hz below 11.51 Hz. The floor drops it; fitted alone in its band its evidence
    # fell short beside the found modes' peaks; with the found modes in the fit, with and without
    # it (step 6), it is kept. (So with one BLAS thread and with several; deck 107's 8.064 Hz,
    # the example before, held with several only.)
    modes, x = drawn_deck(119, bounded=True)
    miss, found = miss_hz(x, modes[3].freq_hz)
    assert miss < 0.01, found


def test_a_fit_that_finds_no_resonance_is_no_neighbour_in_the_evidence_fit():
    # drawn deck 104 (a tuning deck), 1800 s of its motion: 10.19 Hz at 1.7 %, 0.105 mm, fails the
    # floor; an 8.83 Hz pole group passes it and its fit runs to max_damping (no resonance). Left
    # among the found modes, that fit's band (+-6 half-widths of 10 % damping) reached over
    # 10.19 Hz, the evidence fit without the candidate took its resonance, and it was lost; out of
    # the found set before step 6, it is kept (where the record puts it: the oracle's fit from the
    # truth gives 10.182 Hz)
    fs = 125.0
    modes, x = drawn_deck(104, duration_s=1800.0, fs_hz=fs)
    found = [m.freq_hz for m in identify_modes(x, fs, BAND)]
    assert min(abs(g - modes[4].freq_hz) for g in found) < 0.015, found
    assert all(min(abs(g - m.freq_hz) for m in modes) < 0.05 for g in found), found


def test_a_weak_isolated_mode_is_kept_on_a_likelihood_ratio_of_50():
    # drawn deck 109 (a tuning deck): 4.514 Hz at 0.8 %, 0.084 mm, 2.4 Hz below its nearest
    # neighbour; SSI holds it at 7 of 30 orders (a weak group: the likelihood test's alone), and
    # its fit's ratio (~80) is under the 100 the identifier asked on the twin of summed cosines,
    # over the 50 it asks on the Gaussian twin
    assert_kept_and_lost_with(109, 0, min_evidence=100.0)


def test_a_fit_wider_than_its_start_is_fitted_again_in_its_own_band():
    # drawn deck 116 (a tuning deck), 1800 s of its motion: 10.622 Hz at 1.93 %, started at SSI's
    # 10.628 Hz, 0.79 %; in a band of +-6 of those half-widths (2.5 of its own) the fit came to
    # 1.87 % at 10.610 Hz, 11 mHz off; fitted again from its fit (step 8), in its own band:
    # 10.618 Hz, 1.94 %
    modes, x = drawn_deck(116, duration_s=1800.0)
    miss, found = miss_hz(x, modes[3].freq_hz)
    assert miss < 0.006, found
    miss, found = miss_hz(x, modes[3].freq_hz, dataclasses.replace(BAND, refit_widened=0.0))
    assert miss > 0.01, found


def test_one_resonance_split_between_two_kept_modes_is_one_mode():
    # drawn deck 128 (a tuning deck): 5.324 Hz at 1.8 % and 5.656 Hz at 1.0 %. Three pole groups
    # there pass the floor, and their joint fit shares 5.656 Hz's peak between two (5.585 and
    # 5.674 Hz) and pulls 5.324 Hz to 5.352 Hz; the weaker of the pair adds less than
    # split_evidence to the fit and is dropped (step 7): every mode within 0.01 Hz, nothing else
    modes, x = drawn_deck(128)
    for st, every in ((BAND, True), (dataclasses.replace(BAND, split_widths=0.0), False)):
        found = [m.freq_hz for m in identify_modes(x, FS, st)]
        hit = [min(abs(g - m.freq_hz) for g in found) < 0.01 for m in modes]
        assert all(hit) is every, (st.split_widths, found)
        assert (len(found) == len(modes)) is every, (st.split_widths, found)


def test_two_true_modes_closer_than_two_half_widths_are_both_kept():
    # drawn deck 129 (a tuning deck), 1800 s of its motion: 9.493 Hz at 0.79 % and 9.677 Hz at
    # 0.57 %, 0.18 Hz apart (1.4 of their summed half-power widths): 9.68 Hz adds 48 to the fit
    # with the other, under step 6's bar and over step 7's, and both stay
    modes, x = drawn_deck(129, duration_s=1800.0)
    found = [m.freq_hz for m in identify_modes(x, FS, BAND)]
    assert min(abs(g - modes[2].freq_hz) for g in found) < 0.01, found
    assert min(abs(g - modes[3].freq_hz) for g in found) < 0.02, found
    found = [m.freq_hz for m in identify_modes(x, FS, dataclasses.replace(BAND, split_evidence=50.0))]
    assert min(abs(g - modes[3].freq_hz) for g in found) > 0.05, found
