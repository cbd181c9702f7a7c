"""Random ambient response of a deck: lightly damped modes driven by broadband load.

A bridge at rest is not a sum of steady sines: traffic, wind and people load it
with broadband forces, and each mode answers as a single-degree-of-freedom
oscillator, a narrow-band random process around its natural frequency whose
bandwidth is set by its damping (half-power width ``2 zeta f``). That is the
record an operational modal analysis works on, and what a mode finder tuned
on sines must survive.

The process is one realisation of a stationary Gaussian process with each mode's
displacement PSD ``S0 |H(f)|^2``, ``H = 1 / (w_n^2 - w^2 + 2 i zeta w_n w)``: the
spectral representation (Shinozuka & Deodatis 1991, "Simulation of stochastic
processes by spectral representation", Appl. Mech. Rev. 44(4)) on the evenly spaced
frequencies of a period several times the record's, each frequency's cosine and sine
amplitudes independent normal draws (Rayleigh amplitudes, uniform phases: Gaussian
for any number of lines), summed by an inverse FFT.
Evenly spaced lines, finer than the record resolves, make a continuous spectrum:
the periodogram of a record scatters about ``S(f)`` as a real response's does
(chi-square with two degrees of freedom), with no isolated lines in a mode's skirt
(a sum of a few hundred cosines spaced ever wider away from the peak, as this
twin drew before, put lines ~16 dB over the skirt's density, which no SDOF
response has). Height, velocity, acceleration and jerk are computed exactly on a
grid of 16 points per period of the highest frequency and interpolated between by
cubic Hermite polynomials through each value and its exact derivative (relative
error below 1e-4 at the highest frequency, less at the modes below it).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np


@dataclass(frozen=True)
class AmbientMode:
    """One mode's random response: natural frequency, damping ratio, RMS displacement."""

    freq_hz: float
    damping_ratio: float
    rms_m: float


# Wilford-like modes (paper Table 2's frequencies) with damping ratios of a
# light steel footbridge (0.8-1.5 %) and ambient amplitudes of a millimetre or less.
WILFORD_AMBIENT: tuple[AmbientMode, ...] = (
    AmbientMode(1.720, 0.010, 1.0e-3),
    AmbientMode(1.870, 0.012, 0.4e-3),
    AmbientMode(2.104, 0.008, 0.6e-3),
    AmbientMode(2.905, 0.015, 0.25e-3),
    AmbientMode(10.050, 0.010, 0.02e-3),
)

# Half-widths of the band each mode's components span, in half-power widths
# (zeta f): +-40 of them hold all but ~1.6 % of an SDOF's displacement variance.
_BAND_HALF_WIDTHS = 40.0


def _sdof_psd(f_hz: np.ndarray, fn_hz: float, zeta: float) -> np.ndarray:
    """|H(f)|^2 of a unit-mass SDOF oscillator (displacement per unit force), up to a constant."""
    r = f_hz / fn_hz
    return 1.0 / ((1.0 - r * r) ** 2 + (2.0 * zeta * r) ** 2)


def _band_weights(f_hz: np.ndarray, m: AmbientMode) -> np.ndarray:
    """Each frequency's share of the mode's variance, before scaling: ``|H|^2`` over
    +-``_BAND_HALF_WIDTHS`` half-power widths (not below 2 % of fn), its outer fifth
    tapered (raised cosine, in ``u = asinh((f - fn) / (zeta fn))``, so that the band's
    edges are no step in the spectrum), 0 outside."""
    half = m.damping_ratio * m.freq_hz
    u_hi = np.arcsinh(_BAND_HALF_WIDTHS)
    u_lo = -min(u_hi, np.arcsinh(0.98 * m.freq_hz / half))
    u = np.arcsinh((f_hz - m.freq_hz) / half)
    edge = np.minimum(u - u_lo, u_hi - u) / (u_hi - u_lo)  # 0 at an edge, < 0 outside
    taper = np.where(edge < 0.1, 0.5 - 0.5 * np.cos(np.pi * np.clip(edge, 0.0, 0.1) / 0.1), 1.0)
    return np.where(edge > 0, _sdof_psd(f_hz, m.freq_hz, m.damping_ratio) * taper, 0.0)


def _check(m: AmbientMode) -> None:
    if not (m.freq_hz > 0 and 0 < m.damping_ratio < 0.5 and m.rms_m >= 0):
        raise ValueError(f"ambient mode needs freq_hz > 0, 0 < damping < 0.5, rms >= 0: {m}")


# The process's period against the record's: lines 1/(4 T) apart, four to a periodogram
# bin of the record, so the record sees a continuous spectrum and never the repeat; and
# at least this many lines across a mode's half-power width.
_PERIODS_PER_RECORD = 4.0
_LINES_PER_HALF_WIDTH = 20.0
_GRID_PER_PERIOD = 16  # grid points per period of the band's highest frequency
MAX_GRID_POINTS = 1 << 24  # ~0.5 GB of grid: a longer or finer deck is refused


def _hermite(values: np.ndarray, slopes: np.ndarray, step_s: float, t_s) -> np.ndarray:
    """The periodic grid ``values`` (slopes: their exact derivative) at times ``t_s``."""
    t = np.asarray(t_s, dtype=float)
    n = len(values)
    x = np.mod(t.reshape(-1) / step_s, n)
    i = np.minimum(x.astype(np.int64), n - 1)
    u = x - i
    j = i + 1
    j[j == n] = 0
    u2 = u * u
    u3 = u2 * u
    out = ((2 * u3 - 3 * u2 + 1) * values[i] + (u3 - 2 * u2 + u) * step_s * slopes[i]
           + (3 * u2 - 2 * u3) * values[j] + (u3 - u2) * step_s * slopes[j])
    return out.reshape(t.shape)[()]


@dataclass(frozen=True, eq=False)
class AmbientDeck:
    """A deck's random ambient response (a :class:`~drivers.sim.motion.Motion`) and the
    modes it was drawn from (its truth). Times in seconds from the trial's start; the
    process repeats after ``period_s`` (several times the record it was drawn for)."""

    modes: tuple[AmbientMode, ...]
    period_s: float
    step_s: float
    grid: np.ndarray  # (4, n): height [m], velocity [m/s], acceleration [m/s^2], jerk [m/s^3] at k step_s

    @classmethod
    def draw(cls, modes: Sequence[AmbientMode] = WILFORD_AMBIENT, seed: int = 0, *,
             duration_s: float = 600.0) -> "AmbientDeck":
        """One realisation for a record of ``duration_s`` seconds (the period is longer:
        see ``_PERIODS_PER_RECORD``), from ``seed``."""
        modes = tuple(modes)
        for m in modes:
            _check(m)
        if not modes:
            raise ValueError("an ambient deck needs at least one mode")
        if not duration_s > 0:
            raise ValueError(f"duration_s must be > 0, not {duration_s}")
        half = min(m.damping_ratio * m.freq_hz for m in modes)
        period = max(_PERIODS_PER_RECORD * float(duration_s), _LINES_PER_HALF_WIDTH / half)
        top = max(m.freq_hz * (1.0 + m.damping_ratio * _BAND_HALF_WIDTHS) for m in modes)
        n = int(np.ceil(period * top * _GRID_PER_PERIOD / 2.0)) * 2  # even: no line at Nyquist
        if n > MAX_GRID_POINTS:
            raise ValueError(f"an ambient deck of {period:.0f} s up to {top:.1f} Hz needs {n} grid points "
                             f"(limit {MAX_GRID_POINTS}): draw it for a shorter record")
        rng = np.random.default_rng(seed)
        f = np.arange(n // 2 + 1) / period
        coef = np.zeros(n // 2 + 1, dtype=complex)
        for m in modes:
            w = _band_weights(f, m)
            var = w * (m.rms_m ** 2 / w.sum()) if w.sum() > 0 else w  # each line's expected variance
            # x(t) = sum a_j cos(w_j t) + b_j sin(w_j t), a_j, b_j ~ N(0, var_j): irfft's c_j = n/2 (a_j - i b_j)
            coef += np.sqrt(var) * (rng.standard_normal(len(f)) - 1j * rng.standard_normal(len(f)))
        coef *= n / 2.0
        iw = 2j * np.pi * f
        grid = np.stack([np.fft.irfft(coef * iw ** k, n) for k in range(4)])
        return cls(modes, period, period / n, grid)

    def height_m(self, t_s):
        return _hermite(self.grid[0], self.grid[1], self.step_s, t_s)

    def vel_mps(self, t_s):
        return _hermite(self.grid[1], self.grid[2], self.step_s, t_s)

    def accel_mps2(self, t_s):
        return _hermite(self.grid[2], self.grid[3], self.step_s, t_s)

    @property
    def modes_hz(self) -> list[float]:
        return sorted(m.freq_hz for m in self.modes)

    @property
    def damping_by_freq(self) -> dict[float, float]:
        return {m.freq_hz: m.damping_ratio for m in self.modes}


def draw_modes(rng: np.random.Generator, n: int = 5, *, freq_range_hz=(0.8, 12.0),
               damping_range=(0.005, 0.02), rms_range_m=(0.05e-3, 1.5e-3),
               min_separation_hz: float = 0.12,
               max_accel_rms_mps2: float | None = None) -> tuple[AmbientMode, ...]:
    """``n`` modes with parameters drawn uniformly (frequency, damping) and log-uniformly
    (amplitude) in the given ranges, at least ``min_separation_hz`` apart.

    ``max_accel_rms_mps2``: a bound on each mode's RMS acceleration ``(2 pi f)^2 rms``: its
    amplitude is drawn log-uniformly up to ``min(rms_range_m[1], bound / (2 pi f)^2)`` (and from
    no more than that). The draw takes the same random numbers with or without it, so a seed's
    frequencies and damping ratios are the same and only the strong high modes are smaller.
    Without it, 1.5 mm at 12 Hz is 8.5 m/s^2 (0.87 g) RMS: no bridge at rest moves so.
    """
    freqs: list[float] = []
    while len(freqs) < n:
        f = float(rng.uniform(*freq_range_hz))
        if all(abs(f - g) >= min_separation_hz for g in freqs):
            freqs.append(f)
    out = []
    for f in sorted(freqs):
        zeta = float(rng.uniform(*damping_range))
        hi = rms_range_m[1]
        if max_accel_rms_mps2 is not None:
            hi = min(hi, max_accel_rms_mps2 / (2.0 * np.pi * f) ** 2)
        lo = min(rms_range_m[0], hi)
        u = rng.uniform(0.0, 1.0)
        out.append(AmbientMode(f, zeta, float(np.exp(np.log(lo) + u * (np.log(hi) - np.log(lo))))))
    return tuple(out)
