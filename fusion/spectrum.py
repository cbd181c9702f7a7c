"""Vibration modes from a moving-window spectrum.

The spectrum is Welch's average of Blackman-Harris windowed FFTs (window
side lobes at -92 dB, so a strong mode casts no false peaks). A mode is a
local maximum that stands above the *local* noise floor - a running median
of the spectrum around it, corrected for the median's bias - by more than
the false-alarm threshold of an averaged periodogram (chi-square with 2K
degrees of freedom for K windows) and at least ``min_snr_db``. Detection is
therefore independent of the largest peak, so a small high-frequency mode
is found next to a large low one.

A short burst (rectangular edges inside a window) has sinc side lobes
around its frequency: a candidate that lies under the sinc envelope of a
stronger *bursty* neighbour (one whose power sits in few of the windows),
drawn from that neighbour's measured half-power width, is taken as leakage,
not a mode. A peak wider than a lightly damped resonance is not a mode either. Frequencies are refined by Gaussian
(log-parabolic) interpolation of the peak.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage, signal, stats

from .errors import FusionError


@dataclass(frozen=True)
class Mode:
    freq_hz: float
    amplitude: float  # amplitude of the equivalent sinusoid, in the series' unit
    snr_db: float  # peak over the local floor
    # from an identifier that gives them (``fusion.oma``); NaN from the spectrum's peak picker
    damping_ratio: float = float("nan")  # fraction of critical
    freq_std_hz: float = float("nan")  # standard uncertainty of freq_hz
    damping_std: float = float("nan")  # standard uncertainty of damping_ratio
    # the least damping the record it came from resolves (``fusion.resolution``): a damping_ratio
    # below it says only "below this" (a line: a steady sine, or too light for the record)
    damping_floor: float = float("nan")


@dataclass(frozen=True)
class Spectrum:
    freq_hz: np.ndarray
    psd: np.ndarray  # one-sided power spectral density, unit^2/Hz (mean over windows)
    n_windows: int
    window_s: float
    burstiness: np.ndarray  # per bin: largest window's power over the mean (1 steady .. K one window)


def welch_spectrum(x: np.ndarray, fs_hz: float, window_s: float | None = None) -> Spectrum:
    x = np.asarray(x, dtype=float)
    duration = len(x) / fs_hz
    if window_s is None:
        window_s = min(60.0, duration / 2.5)
    nper = int(round(window_s * fs_hz))
    if nper < 16 or len(x) < 16:
        raise FusionError(f"series too short for a spectrum ({len(x)} samples at {fs_hz:g} Hz)")
    nper = min(nper, len(x))
    f, _, sxx = signal.spectrogram(x, fs=fs_hz, window="blackmanharris", nperseg=nper,
                                   noverlap=nper // 2, detrend="linear", scaling="density", mode="psd")
    p = sxx.mean(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        burst = np.where(p > 0, sxx.max(axis=1) / p, 1.0)
    return Spectrum(f, p, sxx.shape[1], nper / fs_hz, burst)


def _interp_peak(f: np.ndarray, p: np.ndarray, i: int) -> float:
    if 0 < i < len(p) - 1 and min(p[i - 1], p[i], p[i + 1]) > 0:
        a, b, c = np.log(p[i - 1]), np.log(p[i]), np.log(p[i + 1])
        den = a - 2 * b + c
        d = 0.5 * (a - c) / den if den < 0 else 0.0
        return float(f[i] + np.clip(d, -0.5, 0.5) * (f[1] - f[0]))
    return float(f[i])


def _half_width_hz(f: np.ndarray, p: np.ndarray, i: int) -> float:
    """Half-power half-width of the peak at bin i, measured on the bins (>= one bin)."""
    half = 0.5 * p[i]
    lo = i
    while lo > 0 and p[lo] > half:
        lo -= 1
    hi = i
    while hi < len(p) - 1 and p[hi] > half:
        hi += 1
    return max(0.5 * (f[hi] - f[lo]), f[1] - f[0])


# A steady sinusoid through the Blackman-Harris window is 1.9 bins wide at half
# power; measured on the bins that is at most two bins each side.
LOBE_HALF_WIDTH_BINS = 2.0


def noise_floor(sp: Spectrum, floor_width_hz: float = 1.0, quantile: float = 0.5) -> np.ndarray:
    """The local noise floor under each bin: a running ``quantile`` (the median by
    default) of the PSD over ``floor_width_hz``, scaled back up by that quantile's
    bias for an averaged periodogram (chi-square with 2K degrees of freedom for K
    windows). A lower quantile looks past the skirts of neighbouring resonances."""
    df = sp.freq_hz[1] - sp.freq_hz[0]
    width = max(9, int(round(floor_width_hz / df)) | 1)
    dof = 2 * sp.n_windows
    # a quantile of chi2_dof/dof is not its mean (1): scale the running quantile back up
    bias = stats.chi2.ppf(quantile, dof) / dof
    if quantile == 0.5:
        run = ndimage.median_filter(sp.psd, size=width, mode="nearest")
    else:
        run = ndimage.percentile_filter(sp.psd, 100.0 * quantile, size=width, mode="nearest")
    return run / bias


def residual_floor(sp: Spectrum, explained_psd: np.ndarray, floor_width_hz: float = 1.0,
                   quantile: float = 0.5, max_explained: float = 0.5) -> np.ndarray:
    """The local noise floor with modelled resonances taken out of the spectrum.

    ``explained_psd``: what a model of the resonances (SDOF spectra) puts in each bin. The
    floor is ``noise_floor``'s running quantile, taken of ``psd - explained_psd`` over the
    bins where the model puts less than ``max_explained`` of ``noise_floor``: the skirts of
    strong modes then no longer fill the floor under a weak one (a low quantile looks past
    a skirt only where it does not fill most of the window), and the bins a mode
    dominates, where the residual is its estimate's scatter, are not counted. Where a
    window holds too few such bins, the floor is interpolated (in log) between its
    neighbours'; with none anywhere it is ``noise_floor``'s."""
    p = sp.psd
    explained = np.asarray(explained_psd, dtype=float)
    if explained.shape != p.shape:
        raise FusionError(f"explained_psd has shape {explained.shape}, the spectrum {p.shape}")
    df = sp.freq_hz[1] - sp.freq_hz[0]
    width = max(9, int(round(floor_width_hz / df)) | 1)
    # which bins count is judged against the plain floor, not the bin's own power: a bin kept
    # for having scattered high would bias the quantile up
    raw = noise_floor(sp, floor_width_hz, quantile)
    ok = explained < max_explained * raw
    if not ok.any():
        return raw
    half = width // 2
    # the quantile of the counted bins in each window: the others are +inf, sorted to the end
    resid = np.where(ok, p - explained, np.inf)
    pad = np.concatenate([np.full(half, np.inf), resid, np.full(half, np.inf)])
    win = np.sort(np.lib.stride_tricks.sliding_window_view(pad, width), axis=1)
    n = np.convolve(np.concatenate([np.zeros(half), ok, np.zeros(half)]), np.ones(width), "valid").astype(int)
    enough = n >= max(5, width // 4)
    if not enough.any():
        return raw
    good = np.flatnonzero(enough)
    pos = quantile * (n[good] - 1)  # linear interpolation between the counted order statistics
    lo = np.floor(pos).astype(int)
    hi = np.minimum(lo + 1, n[good] - 1)
    run = win[good, lo] + (pos - lo) * (win[good, hi] - win[good, lo])
    # a residual quantile at or below zero (the model a little above the record) is no floor
    run = np.maximum(run, 1e-3 * raw[good])
    run = np.exp(np.interp(np.arange(len(p)), good, np.log(run)))
    dof = 2 * sp.n_windows
    return run / (stats.chi2.ppf(quantile, dof) / dof)


def detection_threshold(sp: Spectrum, n_bins: int, min_snr_db: float = 10.0, p_false: float = 0.01) -> float:
    """PSD over floor a peak must exceed: the false-alarm level ``p_false`` over
    ``n_bins`` searched bins of a K-window averaged periodogram, and at least ``min_snr_db``."""
    dof = 2 * sp.n_windows
    return max(10 ** (min_snr_db / 10), stats.chi2.ppf(1 - p_false / max(n_bins, 1), dof) / dof)


def peak_amplitude(sp: Spectrum, floor: np.ndarray, i: int) -> float:
    """Amplitude of the equivalent sinusoid of the peak at bin ``i``: its power above the floor."""
    f, p = sp.freq_hz, sp.psd
    df = f[1] - f[0]
    w = max(2, int(round(_half_width_hz(f, p, i) / df)) * 2)
    sl = slice(max(0, i - w), min(len(p), i + w + 1))
    power = float(np.sum(np.maximum(p[sl] - floor[sl], 0.0)) * df)
    return float(np.sqrt(2.0 * power))


def find_modes(x: np.ndarray, fs_hz: float, *, fmin_hz: float = 0.2, fmax_hz: float | None = None,
               window_s: float | None = None, min_snr_db: float = 10.0, p_false: float = 0.01,
               floor_width_hz: float = 1.0, max_modes: int = 12, max_damping: float = 0.1,
               spectrum: Spectrum | None = None) -> list[Mode]:
    """Modes of a uniformly sampled series, sorted by frequency."""
    sp = spectrum or welch_spectrum(x, fs_hz, window_s)
    f, p = sp.freq_hz, sp.psd
    df = f[1] - f[0]
    fmax_hz = 0.45 * fs_hz if fmax_hz is None else min(fmax_hz, 0.5 * fs_hz)
    floor = noise_floor(sp, floor_width_hz)
    band = (f >= fmin_hz) & (f <= fmax_hz)
    thr = detection_threshold(sp, int(band.sum()), min_snr_db, p_false)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(floor > 0, p / floor, 0.0)
    cand = [i for i in range(1, len(p) - 1)
            if band[i] and p[i] >= p[i - 1] and p[i] > p[i + 1] and ratio[i] > thr]
    cand.sort(key=lambda i: -p[i])
    lobe = LOBE_HALF_WIDTH_BINS * df
    kept: list[int] = []
    for i in cand:
        # a mode is a lightly damped resonance: half-power half-width ~ damping x frequency
        if _half_width_hz(f, p, i) > max(2.0 * lobe, max_damping * f[i]):
            continue
        leak = False
        for j in kept:
            w = _half_width_hz(f, p, j)
            u = abs(f[i] - f[j]) / w
            # a burst (its power in a few windows only) has rectangular-edge side
            # lobes under the envelope 0.516/u^2 (first lobe -13 dB at u = 3.2), +3 dB;
            # a steady mode has only the window's (-92 dB): just its main lobe
            bursty = sp.burstiness[j] > 1.5 and sp.n_windows > 1
            if u < 2.0 or (bursty and p[i] < p[j] * 2.0 * 0.516 / (u * u)):
                leak = True
                break
        if not leak:
            kept.append(i)
        if len(kept) >= max_modes:
            break
    modes = [Mode(_interp_peak(f, p, i), peak_amplitude(sp, floor, i), float(10 * np.log10(ratio[i])))
             for i in kept]
    return sorted(modes, key=lambda m: m.freq_hz)


def resample_uniform(t_s: np.ndarray, x: np.ndarray, rate_hz: float | None = None) -> tuple[np.ndarray, float]:
    """Linear interpolation of an irregular series onto its median rate."""
    t_s = np.asarray(t_s, float)
    if rate_hz is None:
        rate_hz = 1.0 / float(np.median(np.diff(t_s)))
    n = int(np.floor((t_s[-1] - t_s[0]) * rate_hz)) + 1
    tu = t_s[0] + np.arange(n) / rate_hz
    return np.interp(tu, t_s, x), rate_hz
