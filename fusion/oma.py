"""Operational modal analysis of one channel: frequency, damping and their uncertainties.

What an OMA engineer does by hand, made automatic:

1. The series is high-passed at ``fmin_hz`` (the long-period GNSS error lives
   below it) and decimated to a rate a few times ``fmax_hz`` (anti-aliased,
   zero phase), so the model spends its order on the band of interest and a
   run costs little.
2. Covariance-driven SSI (``fusion.ssi``, Peeters & De Roeck 1999) over a range
   of model orders gives the stabilisation diagram; stable poles are grouped by
   frequency, and a group seen at enough orders is a candidate mode (Brincker
   & Ventura 2015, section 11.4: physical modes persist across orders, noise
   modes wander).
3. A candidate is kept only where the Welch spectrum of the same series has a
   peak above its local noise floor by the false-alarm threshold
   (``fusion.spectrum.noise_floor`` / ``detection_threshold``: the same floor
   and false-alarm logic as the peak picker), so a record of noise gives no
   mode, and a pole that models coloured noise (a hump, a filter edge) is not
   reported. One mode per spectral peak. The spectrum is the decimated series'
   *before* the high-pass: a falling noise spectrum times the filter's rising edge
   is a hump just above ``fmin_hz`` that no structure made (on the paper trial the
   fused height's error is the GNSS's white noise up to the fusion's crossover,
   ~0.3 Hz, and falls as f^-4 above it: SSI put a pole on that hump in six seeds
   of twenty). A peak whose lower half-power point lies below ``fmin_hz`` is the
   top of the long-period error, not a mode the band resolves.
   The floor a candidate is judged on is the noise under it plus its neighbours'
   skirts, not a running quantile of the spectrum (``_judge``): each candidate's
   SDOF spectrum is taken out of the spectrum, the residual's running quantile is
   the noise (``fusion.spectrum.residual_floor``), and the other candidates'
   spectra are added back at its bin; the weakest candidate under the threshold
   is dropped and the rest judged again. Where two resonances overlap, their
   bodies fill any quantile of the spectrum around them, and both were lost.
4. Uncertainty from the scatter between blocks (Reynders, Pintelon & De Roeck
   2008/2012, "Uncertainty bounds on modal parameters obtained from stochastic
   subspace identification", MSSP 22(4) and Reynders 2012 "System
   identification methods for (operational) modal analysis", Arch. Comput.
   Methods Eng. 19): the correlations are the mean of ``n_blocks`` blocks' own
   correlations, so the full-record estimate's standard error is the
   block-to-block standard deviation of the same identification over
   ``sqrt(n_blocks)``. (Reynders propagates the block covariance of the
   correlations to first order; this is its sampling counterpart, cheaper and
   without linearisation.)

5. Each mode's frequency and damping are then refined by a maximum-likelihood
   (Whittle) fit of its SDOF spectrum and a local floor to the window's raw
   periodogram (``fusion.sdof_fit``; close modes together), with uncertainties
   from the fit's Fisher information. SSI's damping comes from a few seconds of
   lags and scattered beyond what the record allows; SSI's values and block
   scatter stay where the fit does not converge (a steady sine: no width to
   fit), and a candidate whose fit runs to ``max_damping`` is no resonance (the
   high-pass edge at ``fmin_hz``, a hump) and is dropped. A fit that runs far from its start
   (its centre more than a half-power half-width off, its damping more than doubled) is searched
   again with its levels fitted first, and the better optimum kept (``fusion.sdof_fit``).
6. A candidate the floor dropped in step 3 is a mode still where its own SDOF spectrum
   explains the periodogram: fitted alone in its band with the local power-law floor
   (``fusion.sdof_fit.mode_evidence``; a neighbour's skirt is smooth there and the floor takes
   it; a found mode whose band overlaps the candidate's is in the fit, with and without the
   candidate, or a weak broad mode's fit runs onto a narrow neighbour's peak), twice the
   log-likelihood ratio against the floor alone at least ``min_evidence``, on a
   resonance of its own (not run onto a found mode), and not broad. A peak test looks at a
   bin or two; the likelihood ratio sums the mode's whole width, so a weak mode a few dB over
   a strong neighbour's skirt (8.17 Hz at 0.065 mm between 6.47 and 9.40 Hz, drawn deck 111)
   is kept where its stable poles and the periodogram agree. A chi-square of three degrees
   of freedom would need 16 for 0.1 %: the margin is for spectra an SDOF sum does not model
   exactly. (100 was chosen on the twin of summed cosines, whose isolated lines in a mode's
   skirt no SDOF spectrum models; on the Gaussian twin, over the Wilford-like, drawn and bounded
   decks 100-159 at 600 s and 1800 s, 50 finds 6 more of the 1500 modes than 100, with no more
   false ones.)
   A pole group stable at fewer orders than ``min_stable_frac`` asks (but at least
   ``min_weak_count``) is weighed by this test alone, never by the floor: SSI's few seconds of
   lags do not hold a weak mode beside a strong one still at every order (1.87 Hz at 0.4 mm
   beside 1.72 Hz at 1 mm: 7 of 30 orders on one Gaussian record in twenty). So is a group
   stable in frequency alone (``weak_freq_only``) on a peak no stable group sits on: a weak
   mode's damping wanders between orders before its frequency does (the same 1.87 Hz at 1.874,
   1.880, 1.884, 1.882 Hz over four orders, its damping 0.54-0.64 %, never within 5 %).
7. One resonance, one mode: two kept modes fitted within ``split_widths`` half-power widths
   of each other are held to the likelihood test, each against the fit with the others and
   without it, and the weaker one under ``split_evidence`` is dropped and the rest fitted
   again. SSI splits one resonance into two or three pole groups at high orders, and where two
   pass the floor, their joint fit shares the peak and puts both off it, or one beside it.
   (Both passed the floor, so the bar is lower than step 6's: on the tuning decks a split
   resonance's second mode added at most 24, two true modes 0.18 Hz apart 48.)
8. A fit is made in a band of +-6 half-power widths of its *start*; a mode whose fitted
   damping is ``refit_widened`` times SSI's or more was fitted in a band too narrow for it (its
   skirts in the floor's power law, its centre where that floor put it), and is fitted again
   from its fit.

Free decays and forced bursts have correlations made of the same decaying
cosines, so the same steps serve them. Pure numpy/scipy: no I/O.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from .errors import FusionError
from .resolution import damping_floor
from .sdof_fit import MIN_START_DAMPING, mode_evidence, refine_modes, sdof_psd
from .spectrum import (Mode, Spectrum, _half_width_hz, detection_threshold, noise_floor, peak_amplitude,
                       residual_floor, welch_spectrum)
from .ssi import Poles, correlations, ssi_cov


@dataclass(frozen=True)
class OmaSettings:
    """How the identifier looks at a window (the band is the caller's: ``FusionConfig.oma_settings``)."""

    fmin_hz: float  # below: long-period GNSS error, removed by a high-pass
    fmax_hz: float  # the top mode of interest; the series is decimated to a few times it
    lag_s: float = 4.0  # correlation lags in the Toeplitz matrix: several periods of a 1 Hz mode
    max_order: int = 60  # highest model order of the stabilisation diagram (30 pole pairs)
    order_step: int = 2
    min_stable_frac: float = 0.25  # a mode's pole is stable in at least this share of the orders
    freq_tol: float = 0.01  # stability: relative frequency change between orders
    damping_tol: float = 0.05  # stability: relative damping change between orders
    max_damping: float = 0.1  # a deck's mode is lightly damped
    # the false-alarm threshold guards against noise; a stable pole group is asked for too,
    # so a weak mode (a few dB over the floor) can still be reported
    min_snr_db: float = 6.0
    p_false: float = 0.01
    floor_width_hz: float = 1.0
    floor_quantile: float = 0.25  # below the median: closely spaced modes' skirts do not raise the floor
    # a candidate (stable poles on a peak) is fitted and judged if its peak stands this far over
    # the plain running floor; it is kept if it stands min_snr_db / p_false over its own floor
    candidate_snr_db: float = 0.0
    window_s: float | None = None  # Welch window of the check spectrum (None: fusion.spectrum's choice)
    n_blocks: int = 4  # blocks for the uncertainty (each at least block_min_s long)
    block_min_s: float = 60.0
    max_modes: int = 12
    # frequency and damping from a Whittle fit of the SDOF spectra to the window's periodogram
    # (``fusion.sdof_fit``), SSI's values where the fit fails: see the module docstring, step 5
    refine: bool = True
    # a candidate the floor drops (``_judge``) is a mode still where its SDOF spectrum explains the
    # window's periodogram: twice the log-likelihood ratio of its fit against the floor alone
    # (``fusion.sdof_fit.mode_evidence``) at least this (step 6; 0: no such test)
    min_evidence: float = 50.0
    # a pole group stable in fewer orders than min_stable_frac but at least this many is weighed
    # by that test alone (step 6), never by the floor: a weak mode beside a strong one whose
    # poles SSI's short lags do not hold still at every order (0: none)
    min_weak_count: int = 3
    # and so is a group stable in frequency alone (its damping wandering between orders) on a peak
    # no stable group sits on: a weak mode's damping moves between orders before its frequency
    weak_freq_only: bool = True
    # two kept modes fitted within this many half-power half-widths (the sum of both) of each
    # other are one resonance unless each adds split_evidence to the fit (step 7; 0: no test)
    split_widths: float = 2.0
    # less than min_evidence: both passed the floor already. On tuning decks 100-159 (600 s) one
    # resonance split in two gave at most 24; two true modes 0.18 Hz apart (deck 129's 9.49 and
    # 9.68 Hz at 1800 s) 48
    split_evidence: float = 30.0
    # a mode whose fitted damping is this many times its start's is fitted again from its fit
    # (step 8; 0: never)
    refit_widened: float = 1.5

    def __post_init__(self):
        if not (0 < self.fmin_hz < self.fmax_hz):
            raise FusionError(f"OMA band needs 0 < fmin_hz < fmax_hz, got {self.fmin_hz}, {self.fmax_hz}")
        if self.max_order < 4 or self.order_step < 1:
            raise FusionError(f"OMA max_order must be >= 4 and order_step >= 1, got {self.max_order}, "
                              f"{self.order_step}")


def decimate(x: np.ndarray, fs_hz: float, st: OmaSettings) -> tuple[np.ndarray, float]:
    """Detrended and decimated so that ``fmax_hz`` sits at 0.4 of the new rate (anti-aliased, zero phase)."""
    x = np.asarray(x, dtype=float)
    if x.ndim != 1 or not np.all(np.isfinite(x)):
        bad = np.flatnonzero(~np.isfinite(x))
        raise FusionError(f"OMA series must be finite and 1-D; sample {bad[0] if len(bad) else '?'} is not")
    if not fs_hz > 0:
        raise FusionError(f"OMA sample rate must be positive, got {fs_hz}")
    x = signal.detrend(x)
    q = int(fs_hz // (st.fmax_hz / 0.4))
    if q >= 2:
        x = signal.decimate(x, q, ftype="fir", zero_phase=True)
        fs_hz = fs_hz / q
    return x, fs_hz


def high_pass(x: np.ndarray, fs_hz: float, st: OmaSettings) -> np.ndarray:
    """``x`` high-passed at ``fmin_hz`` (4th-order Butterworth, forward and backward)."""
    if st.fmin_hz < 0.5 * fs_hz:
        sos = signal.butter(4, st.fmin_hz, "highpass", fs=fs_hz, output="sos")
        x = signal.sosfiltfilt(sos, x)
    return x


def prepare(x: np.ndarray, fs_hz: float, st: OmaSettings) -> tuple[np.ndarray, float]:
    """Decimated (``decimate``) and then high-passed at ``fmin_hz`` (the shorter series)."""
    x, fs_hz = decimate(x, fs_hz, st)
    return high_pass(x, fs_hz, st), fs_hz


def check_spectrum(x_dec: np.ndarray, fs_hz: float, st: OmaSettings):
    """The Welch spectrum a candidate mode is checked on: of the decimated series *before*
    the high-pass (see step 3 of the module docstring: the filter's edge is no peak)."""
    return welch_spectrum(x_dec, fs_hz, st.window_s)


def _clusters(p: Poles, gap_rel: float, stable: np.ndarray | None = None) -> list[np.ndarray]:
    """Indices of stable poles (``stable``: which count; ``p.stable`` by default) grouped by
    frequency (a gap of more than ``gap_rel`` splits)."""
    idx = np.flatnonzero(p.stable if stable is None else stable)
    if not len(idx):
        return []
    idx = idx[np.argsort(p.freq_hz[idx])]
    f = p.freq_hz[idx]
    cuts = np.flatnonzero(np.diff(f) > gap_rel * f[1:]) + 1
    return np.split(idx, cuts)


def _lower_half_power_hz(psd: np.ndarray, f: np.ndarray, i: int) -> float:
    """Frequency of the first bin below bin ``i`` at or under half its power (0 if none)."""
    below = np.flatnonzero(psd[:i] <= 0.5 * psd[i])
    return float(f[below[-1]]) if len(below) else 0.0


def _robust(values: np.ndarray) -> float:
    """Median of one pole group (the poles of one mode at many orders)."""
    return float(np.median(values))


def _block_estimate(p: Poles, f0: float, tol_rel: float) -> tuple[float, float]:
    """This block's (frequency, damping) of the mode at ``f0``: its pole nearest it, or NaNs."""
    if not len(p.freq_hz):
        return np.nan, np.nan
    j = int(np.argmin(np.abs(p.freq_hz - f0)))
    if abs(p.freq_hz[j] - f0) >= tol_rel * f0:
        return np.nan, np.nan
    return float(p.freq_hz[j]), float(p.damping[j])


def _no_resonance(fit, duration_s: float) -> bool:
    """A fit that runs to max_damping is no resonance (see step 5), nor one of a width the
    record resolves whose frequency it does not place within that width (a steady sine has no
    width: its Fisher sigma says nothing). No fit (None) is no such verdict."""
    return fit is not None and (fit.broad or (fit.damping_ratio >= damping_floor(fit.freq_hz, duration_s)
                                              and not fit.freq_std_hz <= fit.damping_ratio * fit.freq_hz))


@dataclass(frozen=True)
class _Candidate:
    """A stable pole group on a spectral peak of its own: a mode until the floor says otherwise."""

    peak: int  # bin of its peak in the check spectrum
    freq_hz: float  # SSI's: the median of the group
    damping: float
    count: int  # poles in the group: how many orders see it


def _candidates(p: Poles, sp: Spectrum, ratio: np.ndarray, band: np.ndarray, fmax: float,
                st: OmaSettings, min_count: int, stable: np.ndarray | None = None) -> list[_Candidate]:
    """Stable pole groups seen at ``min_count`` orders or more, each on a lightly damped peak of
    its own in the band: the candidates ``_judge`` then holds against the floor. At most one per
    peak (the group seen at most orders), the ``2 max_modes`` seen at most orders. ``stable``:
    which poles count (``_clusters``)."""
    f, psd = sp.freq_hz, sp.psd
    df = f[1] - f[0]
    pre = 10 ** (st.candidate_snr_db / 10)
    by_peak: dict[int, _Candidate] = {}
    for grp in _clusters(p, st.freq_tol, stable):
        if len(grp) < min_count:
            continue
        fm, zm = _robust(p.freq_hz[grp]), _robust(p.damping[grp])
        if not st.fmin_hz <= fm <= fmax:
            continue
        # the spectral peak this pole group sits on: within its half-power width or two bins
        tol = max(2.0 * df, 2.0 * zm * fm)
        win = np.flatnonzero(np.abs(f - fm) <= tol)
        # a peak of its own, the local maximum nearest the poles: the skirt of a neighbouring
        # peak is no evidence of this pole (and the window's highest bin may lie on that skirt:
        # 1.87 Hz beside a 1.72 Hz mode 2.5 times its amplitude)
        peaks = [k for k in win if 0 < k < len(psd) - 1 and psd[k] >= psd[k - 1] and psd[k] >= psd[k + 1]]
        if not peaks:
            continue
        i = int(min(peaks, key=lambda k: abs(f[k] - fm)))
        if not (band[i] and ratio[i] > pre):
            continue
        # a broad hump (coloured noise) is no lightly damped resonance
        if _half_width_hz(f, psd, i) > max(4.0 * df, st.max_damping * f[i]):
            continue
        # and a resonance falls to half its power on both sides inside the band: a peak whose
        # spectrum stays above half of it down to fmin_hz is the top of the long-period error
        # (below the fusion's crossover the fused height is the GNSS's, white noise there), not
        # a mode the band can resolve
        if _lower_half_power_hz(psd, f, i) < st.fmin_hz:
            continue
        if i not in by_peak or len(grp) > by_peak[i].count:
            by_peak[i] = _Candidate(i, fm, zm, len(grp))
    return sorted(by_peak.values(), key=lambda c: -c.count)[:2 * st.max_modes]


def _judge(sp: Spectrum, raw_floor: np.ndarray, cands: list[_Candidate], thr: float,
           st: OmaSettings) -> tuple[list[int], dict[int, np.ndarray]]:
    """The candidates that stand over their own floor by ``thr`` (the ``max_modes`` seen at
    most orders), and the floor each was judged on.

    A candidate's floor is the noise under it plus the other candidates' skirts: each
    candidate's SDOF spectrum (``fusion.sdof_fit.sdof_psd``: SSI's frequency and damping, its
    peak's height over ``raw_floor``), the others' added to the residual floor
    (``fusion.spectrum.residual_floor``) of the spectrum with all of them taken out. A running
    quantile of the spectrum itself is filled by a neighbour's skirt where two resonances
    overlap (two of 1.4 mm half a hertz apart at 10 Hz, 1.7 % damping, stood 3 dB over it), and
    a mode then fails against its neighbour's body, not against the noise. The floor is never
    above the plain running quantile ``raw_floor``: where the model puts more in a bin than the
    record holds (an SDOF skirt reaching further than the structure's, a damping SSI
    overestimated), the record's own floor is taken. The weakest candidate under the threshold
    is dropped and the rest judged again without its skirt, until all stand."""
    f, psd = sp.freq_hz, sp.psd
    shapes = []
    for c in cands:
        z = max(c.damping, 1e-3)
        level = max(psd[c.peak] - raw_floor[c.peak], 0.0) * (2.0 * z) ** 2
        shapes.append(sdof_psd(f, c.freq_hz, z, level))
    alive = list(range(len(cands)))
    floors: dict[int, np.ndarray] = {}
    while alive:
        total = np.sum([shapes[j] for j in alive], axis=0)
        noise = residual_floor(sp, total, st.floor_width_hz, st.floor_quantile)
        floors = {j: np.minimum(noise + total - shapes[j], raw_floor) for j in alive}
        snr = {j: psd[cands[j].peak] / floors[j][cands[j].peak] for j in alive}
        worst = min(alive, key=snr.__getitem__)
        if snr[worst] > thr:
            break
        alive.remove(worst)
    kept = sorted(alive, key=lambda j: -cands[j].count)[:st.max_modes]
    return kept, floors


# a group stable in frequency alone is a weak mode's only with a damping no steady line has: at
# the ~0.05 % of the lines SSI puts on noise, its evidence fit (a band of a few bins, often run to
# max_damping) costs as much as the rest of a window's identification and never finds a mode
WEAK_MIN_DAMPING = 2e-3


def _start(c: _Candidate, fit) -> tuple[float, float]:
    """A kept mode's (frequency, damping): its fit's, SSI's where it has none."""
    return (c.freq_hz, c.damping) if fit is None else (fit.freq_hz, fit.damping_ratio)


def _one_per_resonance(y: np.ndarray, fs: float, cands: list[_Candidate], kept: list[int], fits: list,
                       st: OmaSettings) -> tuple[list[int], list]:
    """Of two kept modes fitted within ``split_widths`` half-power half-widths (the sum of
    both) of each other, the one the model needs least is dropped where it adds less than
    ``split_evidence`` (step 7): twice the log-likelihood ratio of the fit with it against the
    fit without it, its neighbours in both (``mode_evidence``). The rest are fitted again and
    the test repeated.

    At high orders SSI splits one resonance of a Gaussian record into two or three pole groups
    (the periodogram's scatter on the peak is a shape its model follows), and where two of them
    pass the floor, their joint fit shares the one peak: both land off the resonance, or one is
    a false mode beside it (drawn deck 141 at 600 s: 11.970 Hz as 11.955 and 11.982 Hz, 7 more
    in log-likelihood than one mode; decks 1-20 at 1800 s: 11.445 Hz as 11.425 and 11.580 Hz,
    one mode alone at 11.446 Hz). Two true modes that close each keep their evidence: each
    explains a part of the band the other's SDOF shape cannot."""
    while True:
        fz = [_start(cands[j], ft) for j, ft in zip(kept, fits)]
        close = set()
        for a in range(len(kept)):
            for b in range(a + 1, len(kept)):
                (fa, za), (fb, zb) = fz[a], fz[b]
                if abs(fa - fb) < st.split_widths * (max(za, 0.0) * fa + max(zb, 0.0) * fb):
                    close.update((a, b))
        if not close:
            return kept, fits
        ev = {}
        for a in close:
            others = [fz[b] for b in range(len(kept)) if b != a]
            _, ev[a] = mode_evidence(y, fs, fz[a][0], fz[a][1], max_damping=st.max_damping,
                                     fmin_hz=st.fmin_hz, others=others)
        worst = min(close, key=lambda a: ev[a] if np.isfinite(ev[a]) else -np.inf)
        if ev[worst] >= st.split_evidence:
            return kept, fits
        kept = kept[:worst] + kept[worst + 1:]
        fits = refine_modes(y, fs, [cands[j].freq_hz for j in kept], [cands[j].damping for j in kept],
                            max_damping=st.max_damping, fmin_hz=st.fmin_hz)


def _refit_widened(y: np.ndarray, fs: float, cands: list[_Candidate], kept: list[int], fits: list,
                   st: OmaSettings) -> list:
    """The modes whose fitted damping is ``refit_widened`` times their start's or more fitted again
    from their fit (step 8): the fit's band is +-6 half-power widths of its *start*
    (``fusion.sdof_fit.BAND_HALF_WIDTHS``), and from SSI's damping a third of the true one the
    band holds two of the mode's own half-widths, its skirts go to the floor's power law, and
    the centre goes where that floor puts it (drawn deck 19 at 1800 s: 11.170 Hz at 1.4 %,
    started at SSI's 0.44 %, fitted at 11.182 Hz, 1.2 %; from there 11.174 Hz, 1.39 %). The
    others keep their starts; a refit that finds no resonance or none at all keeps the fit."""
    z_lo = MIN_START_DAMPING  # refine_modes' floor under a start's damping
    wide = [ft is not None and not ft.broad and ft.damping_ratio >= st.refit_widened * max(cands[j].damping, z_lo)
            for j, ft in zip(kept, fits)]
    if not any(wide):
        return fits
    starts = [_start(cands[j], ft) if w else (cands[j].freq_hz, cands[j].damping)
              for j, ft, w in zip(kept, fits, wide)]
    again = refine_modes(y, fs, [s[0] for s in starts], [s[1] for s in starts],
                         max_damping=st.max_damping, fmin_hz=st.fmin_hz, only=wide)  # (the others are not used)
    return [g if (w and g is not None and not g.broad) else ft for ft, g, w in zip(fits, again, wide)]


def identify_modes(x: np.ndarray, fs_hz: float, st: OmaSettings) -> list[Mode]:
    """Modes of one channel with damping and uncertainties, sorted by frequency (see module docstring)."""
    return identify_modes_and_spectrum(x, fs_hz, st)[0]


def identify_modes_and_spectrum(x: np.ndarray, fs_hz: float, st: OmaSettings) -> tuple[list[Mode], Spectrum]:
    """The modes, and the spectrum they were checked on (what the status page shows beside them)."""
    x_dec, fs = decimate(x, fs_hz, st)
    y = high_pass(x_dec, fs, st)
    duration_s = len(y) / fs
    # lags of lag_s, fewer on a short record (correlations need many times their length of data)
    block_rows = max(st.max_order + 2, min(int(round(st.lag_s * fs)), len(y) // 16))
    n_lags = 2 * block_rows
    if len(y) < 8 * n_lags:
        raise FusionError(f"series too short for OMA: {duration_s:.1f} s at {fs:g} Hz after decimation; "
                          f"needs {16 * (st.max_order + 2) / fs:.0f} s for model order {st.max_order}")
    orders = range(st.order_step * max(1, 2 // st.order_step), st.max_order + 1, st.order_step)
    n_blocks = int(min(st.n_blocks, duration_s // st.block_min_s))
    n_blocks = n_blocks if n_blocks >= 2 and len(y) // n_blocks >= 8 * n_lags else 1
    edges = np.linspace(0, len(y), n_blocks + 1).astype(int)
    r_blocks = [correlations(y[a:b], n_lags) for a, b in zip(edges[:-1], edges[1:])]
    r = np.mean(r_blocks, axis=0)
    kw = dict(block_rows=block_rows, orders=orders, freq_tol=st.freq_tol, damping_tol=st.damping_tol,
              max_damping=st.max_damping)
    poles = ssi_cov(y, fs, r=r, **kw)

    sp = check_spectrum(x_dec, fs, st)
    f, psd = sp.freq_hz, sp.psd
    floor = noise_floor(sp, st.floor_width_hz, st.floor_quantile)
    fmax = min(st.fmax_hz, 0.45 * fs)
    band = (f >= st.fmin_hz) & (f <= fmax)
    thr = detection_threshold(sp, int(band.sum()), st.min_snr_db, st.p_false)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(floor > 0, psd / floor, 0.0)

    min_count = max(3, int(np.ceil(st.min_stable_frac * len(poles.orders))))
    # the weak groups (held at fewer orders) are step 6's alone: after the floor's, not in its judgement
    weakest = min(min_count, st.min_weak_count) if st.min_weak_count else min_count
    every = _candidates(poles, sp, ratio, band, fmax, st, weakest)
    cands = [c for c in every if c.count >= min_count]
    kept, floors = _judge(sp, floor, cands, thr, st)
    cands += [c for c in every if c.count < min_count]
    # and the groups stable in frequency alone, on peaks no group above sits on: step 6's too
    if st.min_weak_count and st.weak_freq_only:
        seen = {c.peak for c in every}
        cands += [c for c in _candidates(poles, sp, ratio, band, fmax, st, st.min_weak_count, poles.freq_stable)
                  if c.peak not in seen and c.damping >= WEAK_MIN_DAMPING]
    fits = (refine_modes(y, fs, [cands[j].freq_hz for j in kept], [cands[j].damping for j in kept],
                         max_damping=st.max_damping, fmin_hz=st.fmin_hz)
            if st.refine else [None] * len(kept))
    dropped = [j for j in range(len(cands)) if j not in kept]
    # a fit that says no resonance (step 5) leaves the found set before step 6: its damping
    # band (a broad fit's spans half the window) would otherwise be a found mode in every
    # candidate's evidence fit, the model without the candidate would take the candidate's
    # resonance into it, and the evidence fall short (drawn deck 104: 10.19 Hz beside an 8.83 Hz
    # pole group fitted broad)
    keep = [not _no_resonance(ft, duration_s) for ft in fits]
    kept = [j for j, k in zip(kept, keep) if k]
    fits = [ft for ft, k in zip(fits, keep) if k]
    if st.refine and st.min_evidence > 0 and dropped:
        taken = [(cands[j].freq_hz if ft is None else ft.freq_hz) for j, ft in zip(kept, fits)]
        taken_z = [(cands[j].damping if ft is None else ft.damping_ratio) for j, ft in zip(kept, fits)]
        new = []
        for j in dropped:
            # the found modes whose bands overlap the candidate's are in the fit (step 6)
            ft, ev = mode_evidence(y, fs, cands[j].freq_hz, cands[j].damping, max_damping=st.max_damping,
                                   fmin_hz=st.fmin_hz, others=list(zip(taken, taken_z)))
            if ft is None or ft.broad or not ev >= st.min_evidence:
                continue
            # a fit run onto a found mode's resonance is that mode
            if any(abs(g - ft.freq_hz) < max(ft.damping_ratio * ft.freq_hz, 2.0 * (f[1] - f[0])) for g in taken):
                continue
            taken.append(ft.freq_hz)
            taken_z.append(ft.damping_ratio)
            new.append(j)
            floors[j] = floor  # judged on the periodogram: its SNR is over the plain floor
        if new:
            kept = kept + new
            fits = refine_modes(y, fs, [cands[j].freq_hz for j in kept], [cands[j].damping for j in kept],
                                max_damping=st.max_damping, fmin_hz=st.fmin_hz)
    if st.refine and kept and st.split_widths > 0:
        kept, fits = _one_per_resonance(y, fs, cands, kept, fits, st)
    if st.refine and kept and st.refit_widened > 0:
        fits = _refit_widened(y, fs, cands, kept, fits, st)
    fit_of = dict(zip(kept, fits))
    # each block's model at the highest order only: the modes are known by now, a block
    # need only say where it puts each of them (one SVD and one eigenproblem per block);
    # made only when a mode is left to SSI's values (no fit)
    kw["orders"] = (orders[-1],)
    block_poles: list[Poles] | None = None
    modes = []
    for j in kept:
        c, fit, fl = cands[j], fit_of[j], floors[j]
        if _no_resonance(fit, duration_s):
            continue
        amp = peak_amplitude(sp, fl, c.peak)
        snr_db = float(10 * np.log10(psd[c.peak] / fl[c.peak]))
        if fit is not None:
            modes.append(Mode(fit.freq_hz, amp, snr_db, damping_ratio=fit.damping_ratio,
                              freq_std_hz=fit.freq_std_hz, damping_std=fit.damping_std,
                              damping_floor=float(damping_floor(fit.freq_hz, duration_s))))
            continue
        if block_poles is None:
            block_poles = [ssi_cov(y, fs, r=rb, **kw) for rb in r_blocks] if n_blocks > 1 else []
        fm, zm = c.freq_hz, c.damping
        est = np.array([_block_estimate(bp, fm, 2.0 * st.freq_tol + zm) for bp in block_poles])
        ok = np.isfinite(est[:, 0]) if len(est) else np.zeros(0, bool)
        if ok.sum() >= 2:
            f_std = float(np.std(est[ok, 0], ddof=1) / np.sqrt(ok.sum()))
            z_std = float(np.std(est[ok, 1], ddof=1) / np.sqrt(ok.sum()))
        else:
            f_std = z_std = float("nan")
        # SSI keeps poles a little below zero damping (a steady sine's); a damping ratio
        # below zero is no structure's, so it is reported as 0 with its uncertainty
        modes.append(Mode(fm, amp, snr_db, damping_ratio=max(zm, 0.0), freq_std_hz=f_std, damping_std=z_std,
                          damping_floor=float(damping_floor(fm, duration_s))))
    return sorted(modes, key=lambda m: m.freq_hz), sp

