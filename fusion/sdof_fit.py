"""Modes refined by a maximum-likelihood fit of their SDOF spectra (Whittle) to the periodogram.

SSI-cov (``fusion.ssi``) finds the modes, but its damping comes from a model fitted
to a few seconds of correlation lags, and its frequency from one model order's
eigenvalues: both scatter more than the record allows (on the Wilford-like deck's
true motion the 1.72 Hz mode's damping was within 25 % in half the seeds, where a
parametric fit of the spectrum was within 25 % in all of them;
``benchmarks/ambient_modes.py`` prints both). Around each found mode the raw
periodogram of the whole window (``I_k`` at ``f_k = k / T``, no taper, so the
ordinates are independent: a Lorentzian's own tails dominate the rectangular
window's leakage by ``2 pi T zeta f``, 84 for 1.87 Hz at 1.2 % over 600 s) is fitted
with the sum of the modes' SDOF displacement spectra and a local power-law floor,

    S(f) = sum_j a_j / ((1 - r_j^2)^2 + (2 zeta_j r_j)^2) + c f^p,   r_j = f / f_j,

by minimising Whittle's negative log-likelihood ``sum_k log S(f_k) + I_k / S(f_k)``
(Whittle 1953; for modal parameters Pintelon, Guillaume & Schoukens 2007,
"Uncertainty calculation in (operational) modal analysis", MSSP 21(6)). Modes
whose bands overlap are fitted together, so a weak mode beside a strong one keeps
its own width. Standard uncertainties are the inverse of the Whittle Fisher
information ``sum_k g_k g_k^T`` with ``g_k = d log S(f_k) / d theta``: the
Cramer-Rao bound of a Gaussian record (for 10.05 Hz at 1 % over 600 s it is the
5 mHz of ``f sqrt(zeta / (2 pi f T))``). ``mode_evidence`` fits one proposed mode alone in
its band and gives twice the log-likelihood ratio of that fit against the floor alone: the
evidence a mode the identifier's peak test rejected still has in the periodogram.
Pure numpy/scipy: no I/O.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import optimize

BAND_HALF_WIDTHS = 6.0  # each mode's band: +-6 half-power half-widths (zeta f) around it
# a start's damping is raised to this at least: SSI's near-zero damping of a line is no width to fit from
MIN_START_DAMPING = 2e-3
MIN_BAND_BINS = 12  # and at least this many periodogram bins either side


@dataclass(frozen=True)
class SdofFit:
    """One mode's fitted natural frequency and damping ratio with their standard uncertainties."""

    freq_hz: float
    damping_ratio: float
    freq_std_hz: float
    damping_std: float
    # the fit ran to the damping bound: the spectrum there is no lightly damped resonance
    # (a filter edge, a hump of coloured noise), whatever poles SSI put on it
    broad: bool = False


def sdof_psd(f_hz, freq_hz: float, damping_ratio: float, level: float) -> np.ndarray:
    """One mode's term of S(f) in the module docstring, ``level / ((1 - r^2)^2 + (2 zeta r)^2)``,
    ``r = f / freq_hz``: its displacement spectrum, flat at ``level`` well below resonance."""
    r = np.asarray(f_hz, dtype=float) / freq_hz
    one = 1.0 - r * r
    return level / (one * one + (2.0 * damping_ratio * r) ** 2)


def periodogram(y: np.ndarray, fs_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """One-sided raw periodogram (no taper, unit^2/Hz) of a zero-mean series: (freq_hz, psd)."""
    y = np.asarray(y, dtype=float)
    spec = np.fft.rfft(y)
    return np.fft.rfftfreq(len(y), 1.0 / fs_hz), 2.0 * np.abs(spec) ** 2 / (fs_hz * len(y))


def _groups(freq_hz: np.ndarray, half_hz: np.ndarray) -> list[list[int]]:
    """Indices (ascending frequency) of modes whose bands overlap, chained."""
    order = np.argsort(freq_hz)
    out: list[list[int]] = []
    top = -np.inf
    for j in order:
        if out and freq_hz[j] - half_hz[j] <= top:
            out[-1].append(int(j))
            top = max(top, freq_hz[j] + half_hz[j])
        else:
            out.append([int(j)])
            top = freq_hz[j] + half_hz[j]
    return out


def _model(theta: np.ndarray, f: np.ndarray, f0: np.ndarray, fc: float) -> tuple[np.ndarray, np.ndarray]:
    """S at the bins and its Jacobian d log S / d theta (bins x parameters), in closed form.

    theta: per mode the relative frequency offset x 1e3, the log damping and the log
    amplitude, then the floor's log level at ``fc`` and its slope; scaled so that each
    moves the likelihood comparably (L-BFGS-B is not scale-free)."""
    n = len(f0)
    fn = f0 * (1.0 + 1e-3 * theta[:n])
    z = np.exp(theta[n:2 * n])
    a = np.exp(theta[2 * n:3 * n])
    r = f[:, None] / fn[None, :]
    one = 1.0 - r * r
    d = one * one + (2.0 * z * r) ** 2
    s_modes = a / d
    lf = np.log(f / fc)
    s_floor = np.exp(theta[3 * n] + theta[3 * n + 1] * lf)
    s = s_modes.sum(axis=1) + s_floor
    jac = np.empty((len(f), 3 * n + 2))
    dd_dr = -4.0 * r * one + 8.0 * z * z * r
    jac[:, :n] = s_modes / d * dd_dr * r * (1e-3 * f0 / fn)  # dr/dt = -r 1e-3 f0 / fn
    jac[:, n:2 * n] = -s_modes / d * 8.0 * (z * r) ** 2
    jac[:, 2 * n:3 * n] = s_modes
    jac[:, 3 * n] = s_floor
    jac[:, 3 * n + 1] = s_floor * lf
    return s, jac / s[:, None]


def _fit_group(f: np.ndarray, p: np.ndarray, f0: np.ndarray, z0: np.ndarray, floor0: float,
               max_damping: float, nll_out: list | None = None) -> list[SdofFit] | None:
    """One group's fit (``refine_modes``); ``nll_out``, if given, gets the negative log-likelihood
    at the optimum appended."""
    n = len(f0)
    fc = float(np.mean(f0))
    # start: each mode's amplitude from its peak over the floor, the floor from the band's low quantile
    a0 = [max(np.max(p[np.abs(f - fm) <= max(0.5 * zm * fm, f[1] - f[0])]) - floor0, floor0) * (2 * zm) ** 2
          for fm, zm in zip(f0, z0)]
    theta0 = np.r_[np.zeros(n), np.log(z0), np.log(a0), np.log(floor0), 0.0]

    def nll(theta):
        sm, jac = _model(theta, f, f0, fc)
        q = p / sm
        return float(np.sum(np.log(sm) + q)), (1.0 - q) @ jac

    lo_z, hi_z = np.log(1e-4), np.log(max_damping)
    bounds = ([(-1e3 * 3 * z, 1e3 * 3 * z) for z in z0] + [(lo_z, hi_z)] * n + [(None, None)] * n
              + [(None, None), (-8.0, 8.0)])
    res = optimize.minimize(nll, theta0, jac=True, method="L-BFGS-B", bounds=bounds)
    # a fit that ran far from its start (a mode's centre by more than its start's half-power
    # half-width, or its damping up by more than a factor 2: a mode swallowing the band) is searched again from a second start, the levels
    # fitted first with each mode's frequency and damping held: a peak bin and a low quantile are
    # far from the levels (a periodogram ordinate is exponential about its density), and from there
    # the first steps can throw a mode's width and centre into a worse optimum than the one next to
    # the start (drawn deck 109: 4.514 Hz at 0.8 %, started at SSI's 4.522 Hz, 0.9 %, fitted at
    # 4.553 Hz, 2.5 %, 16 worse in log-likelihood than 4.519 Hz, 0.9 %). The better optimum is kept.
    moved = np.abs(res.x[:n]) > 1e3 * z0
    moved |= res.x[n:2 * n] - theta0[n:2 * n] > np.log(2.0)
    if np.any(moved) or not np.isfinite(res.fun):
        lv = np.r_[2 * n:3 * n + 2]

        # (a second search from levels far off can try absurd amplitudes on the way: no warning for that)
        def nll_levels(t_lv):
            th = theta0.copy()
            th[lv] = t_lv
            v, g = nll(th)
            return v, g[lv]

        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            r_lv = optimize.minimize(nll_levels, theta0[lv], jac=True, method="L-BFGS-B",
                                     bounds=[bounds[k] for k in lv])
        if np.isfinite(r_lv.fun):
            theta1 = theta0.copy()
            theta1[lv] = r_lv.x
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                res1 = optimize.minimize(nll, theta1, jac=True, method="L-BFGS-B", bounds=bounds)
            if np.isfinite(res1.fun) and not res1.fun >= res.fun:
                res = res1
    if not np.isfinite(res.fun) or res.fun > nll(theta0)[0]:
        return None
    th = res.x
    if nll_out is not None:
        nll_out.append(float(res.fun))
    # Fisher information of the Whittle likelihood: sum over bins of the outer products
    # of d log S / d theta
    _, g = _model(th, f, f0, fc)
    try:
        cov = np.linalg.inv(g.T @ g)
    except np.linalg.LinAlgError:
        return None
    out = []
    for j in range(n):
        fn = f0[j] * (1.0 + 1e-3 * th[j])
        z = float(np.exp(th[n + j]))
        if th[n + j] >= hi_z - 1e-6:
            out.append(SdofFit(float(fn), z, float("nan"), float("nan"), broad=True))
            continue
        at_bound = th[n + j] <= lo_z + 1e-6 or abs(th[j]) >= 1e3 * 3 * z0[j] * 0.999
        if at_bound or not (cov[j, j] > 0 and cov[n + j, n + j] > 0):
            out.append(None)
            continue
        out.append(SdofFit(float(fn), z, float(f0[j] * 1e-3 * np.sqrt(cov[j, j])),
                           float(z * np.sqrt(cov[n + j, n + j]))))
    return out


def refine_modes(y: np.ndarray, fs_hz: float, freq_hz, damping, *, max_damping: float = 0.1,
                 fmin_hz: float = 0.0, only=None) -> list[SdofFit | None]:
    """Each mode's (frequency, damping) refined on the periodogram of ``y``, in the order given.

    ``freq_hz``/``damping``: the modes' starting values (the identifier's). A mode whose
    fit does not converge inside its start's neighbourhood (three half-power widths in
    frequency, damping above 1e-4) gets None: keep its start. One whose damping runs to
    ``max_damping`` is marked ``broad``: no mode. ``only`` (one flag per mode): fit only the
    groups that hold a flagged mode, the others None (each group is fitted alone, so a fitted
    group's result is what it is without ``only``).
    """
    f0 = np.asarray(freq_hz, dtype=float)
    z0 = np.clip(np.asarray(damping, dtype=float), MIN_START_DAMPING, 0.5 * max_damping)
    out: list[SdofFit | None] = [None] * len(f0)
    if not len(f0):
        return out
    f, p = periodogram(y, fs_hz)
    df = f[1] - f[0]
    half = np.maximum(BAND_HALF_WIDTHS * z0 * f0, MIN_BAND_BINS * df)
    for grp in _groups(f0, half):
        if only is not None and not any(only[j] for j in grp):
            continue
        lo = max(min(f0[j] - half[j] for j in grp), fmin_hz, df)
        hi = max(f0[j] + half[j] for j in grp)
        sel = (f >= lo) & (f <= hi)
        if sel.sum() < 4 * len(grp) + 4:
            continue
        fk, pk = f[sel], p[sel]
        floor0 = float(np.quantile(pk, 0.1))
        if not floor0 > 0:
            continue
        fits = _fit_group(fk, pk, f0[grp], z0[grp], floor0, max_damping)
        if fits is not None:
            for j, fit in zip(grp, fits):
                out[j] = fit
    return out


def mode_evidence(y: np.ndarray, fs_hz: float, freq_hz: float, damping: float, *, max_damping: float = 0.1,
                  fmin_hz: float = 0.0, others=()) -> tuple[SdofFit | None, float]:
    """One proposed mode fitted in its band with a power-law floor (a neighbour's skirt is smooth
    there, and the floor takes it), and twice the log-likelihood ratio of that fit against the
    floor alone: (its fit or None, the ratio; NaN where no fit).

    ``others``: (frequency, damping) of modes already found. Those whose band overlaps the proposed
    mode's are fitted with it, in the model with it and in the one without, over the union of
    their bands: a found mode's peak inside the band is no skirt a power law takes, and alone the
    proposed mode's fit runs onto it (drawn deck 119: 9.27 Hz at 2 % 0.27 Hz above 9.00 Hz at
    0.5 %, fitted at 9.05 Hz)."""
    f, p = periodogram(y, fs_hz)
    df = f[1] - f[0]
    z0 = float(np.clip(damping, MIN_START_DAMPING, 0.5 * max_damping))
    half = max(BAND_HALF_WIDTHS * z0 * freq_hz, MIN_BAND_BINS * df)
    lo, hi = freq_hz - half, freq_hz + half
    of, oz = [], []
    for fo, zo in others:
        zo = float(np.clip(zo, MIN_START_DAMPING, 0.5 * max_damping))
        ho = max(BAND_HALF_WIDTHS * zo * fo, MIN_BAND_BINS * df)
        if fo - ho <= freq_hz + half and fo + ho >= freq_hz - half:
            of.append(float(fo))
            oz.append(zo)
            lo, hi = min(lo, fo - ho), max(hi, fo + ho)
    sel = (f >= max(lo, fmin_hz, df)) & (f <= hi)
    if sel.sum() < 8 + 4 * len(of):
        return None, float("nan")
    fk, pk = f[sel], p[sel]
    floor0 = float(np.quantile(pk, 0.1))
    if not floor0 > 0:
        return None, float("nan")
    nll_with: list[float] = []
    # a proposed mode on no resonance can send the search to absurd amplitudes (an infinite NLL,
    # which it backs off from): no warning for that
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        fits = _fit_group(fk, pk, np.array(of + [freq_hz]), np.array(oz + [z0]), floor0, max_damping, nll_with)
    if fits is None or fits[-1] is None:
        return None, float("nan")
    if of:
        nll_without: list[float] = []
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            _fit_group(fk, pk, np.array(of), np.array(oz), floor0, max_damping, nll_without)
        if not nll_without:
            return None, float("nan")
        return fits[-1], float(2.0 * (nll_without[0] - nll_with[0]))

    def nll_floor(theta):  # the same model with no mode: the floor's level at freq_hz and slope
        with np.errstate(over="ignore", invalid="ignore"):
            sm, jac = _model(theta, fk, np.empty(0), freq_hz)
            q = pk / sm
            val = float(np.sum(np.log(sm) + q))
        return (val, (1.0 - q) @ jac) if np.isfinite(val) else (np.inf, np.zeros(len(theta)))

    r0 = optimize.minimize(nll_floor, np.r_[np.log(floor0), 0.0], jac=True, method="L-BFGS-B",
                           bounds=[(None, None), (-8.0, 8.0)])
    if not np.isfinite(r0.fun):
        return None, float("nan")
    return fits[-1], float(2.0 * (r0.fun - nll_with[0]))
