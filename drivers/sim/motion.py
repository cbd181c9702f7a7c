"""True vertical motion of the deck at the sensor: height and its derivatives.

A motion is a vectorised function of time in seconds (the simulated world's
GPS timebase, relative to its start). ``height_m`` is the deflection about
the mean position; ``accel_mps2`` its second derivative (kinematic, gravity
not included).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np


class Motion(Protocol):
    def height_m(self, t_s: np.ndarray) -> np.ndarray: ...
    def vel_mps(self, t_s: np.ndarray) -> np.ndarray: ...
    def accel_mps2(self, t_s: np.ndarray) -> np.ndarray: ...


class _FromTerms:
    """Height, velocity and acceleration from one ``_terms(t_s, order)`` (order 0, 1, 2)."""

    def height_m(self, t_s):
        return self._terms(t_s, 0)

    def vel_mps(self, t_s):
        return self._terms(t_s, 1)

    def accel_mps2(self, t_s):
        return self._terms(t_s, 2)


@dataclass(frozen=True)
class Sine:
    """``amp_m * sin(2 pi freq_hz t + phase_rad)``."""

    freq_hz: float
    amp_m: float
    phase_rad: float = 0.0


@dataclass(frozen=True)
class SineSum(_FromTerms):
    """A sum of steady sinusoids (the paper's section-5 deflection)."""

    sines: Sequence[Sine]

    def _terms(self, t_s, order):
        t = np.asarray(t_s, dtype=float)
        out = np.zeros_like(t)
        for s in self.sines:
            w = 2.0 * np.pi * s.freq_hz
            ph = w * t + s.phase_rad
            if order == 0:
                out += s.amp_m * np.sin(ph)
            elif order == 1:
                out += s.amp_m * w * np.cos(ph)
            else:
                out -= s.amp_m * w * w * np.sin(ph)
        return out


    @property
    def modes_hz(self) -> list[float]:
        return sorted(s.freq_hz for s in self.sines)


_DECAYED = 60.0  # damping exponent past which an excited free vibration counts as over


@dataclass(frozen=True)
class DampedMode:
    """A structural mode: ambient sinusoid plus free decays excited by events.

    ``events`` are (start_s, amp_m) pairs: at ``start_s`` the mode is kicked
    into a damped free vibration of amplitude ``amp_m`` (people jumping).
    The excitation builds up over ``ramp_s`` (position and velocity are
    continuous at the start, the acceleration steps: a real excitation,
    sampled). Evaluated as a :class:`ModeSum` of itself.
    """

    freq_hz: float
    ambient_amp_m: float
    damping_ratio: float = 0.01
    phase_rad: float = 0.0
    events: tuple[tuple[float, float], ...] = ()

    ramp_s: float = 0.5  # the excitation builds up over this time constant (no velocity step)

    def height_m(self, t_s):
        return ModeSum((self,)).height_m(t_s)

    def vel_mps(self, t_s):
        return ModeSum((self,)).vel_mps(t_s)

    def accel_mps2(self, t_s):
        return ModeSum((self,)).accel_mps2(t_s)


@dataclass(frozen=True)
class ModeSum:
    """Sum of damped modes (a Wilford-like deck).

    Evaluated for all modes at once (one numpy operation per step over a
    modes x samples array, not one per mode): the twins and the truth ask
    for short chunks many times a second, and the cost is per call.
    """

    modes: Sequence[DampedMode]

    def __post_init__(self):
        m = tuple(self.modes)
        col = lambda v: np.array(v, dtype=float).reshape(-1, 1)  # noqa: E731
        w = col([2.0 * np.pi * x.freq_hz for x in m])
        z = col([x.damping_ratio for x in m])
        ev = [(i, float(s), float(a)) for i, x in enumerate(m) for s, a in x.events]
        idx = np.array([e[0] for e in ev], dtype=np.int64)
        object.__setattr__(self, "_p", {
            "w": w, "phase": col([x.phase_rad for x in m]), "amb": col([x.ambient_amp_m for x in m]),
            "ev": ev, "ev_wd": (w * np.sqrt(1.0 - z ** 2))[idx], "ev_sig": (z * w)[idx],
            "ev_ramp": col([m[i].ramp_s for i, _, _ in ev]),
        })

    def _eval(self, t_s, order: int) -> np.ndarray:
        t = np.asarray(t_s, dtype=float)
        p = self._p
        w = p["w"]
        ph = w * t.reshape(1, -1) + p["phase"]
        d = np.sin(ph) if order != 1 else np.cos(ph)
        out = ((p["amb"] * w ** order) * (d if order != 2 else -d)).sum(axis=0)
        if p["ev"] and t.size:
            t_lo, t_hi = float(t.min()), float(t.max())
            sig_all = p["ev_sig"][:, 0]
            # an event after the chunk, or one whose free decay has died out (below
            # e^-60 of its amplitude, under 1e-20 m/s^2) over the whole chunk, adds
            # nothing: left out, or its cost would stay for the rest of a run
            act = [k for k, (_, start, _) in enumerate(p["ev"])
                   if start <= t_hi and not (t_lo >= start and sig_all[k] * (t_lo - start) > _DECAYED)]
            if act:
                out = out + self._free_decays(t, order, act).sum(axis=0)
        return out.reshape(t.shape)[()]  # (a scalar for a scalar time)

    def _free_decays(self, t: np.ndarray, order: int, act: list[int]) -> np.ndarray:
        """The excited free vibrations of events ``act``, (events, samples): the decay
        u = e^{-sig tau} sin(wd tau) shaped by g = 1 - e^{-tau/ramp}, and its derivatives."""
        p = self._p
        start = np.array([p["ev"][k][1] for k in act]).reshape(-1, 1)
        amp = np.array([p["ev"][k][2] for k in act]).reshape(-1, 1)
        sig, wd, ramp = p["ev_sig"][act], p["ev_wd"][act], p["ev_ramp"][act]
        tau = t.reshape(1, -1) - start
        on = tau >= 0.0
        tau = np.where(on, tau, 0.0)
        env = np.exp(-sig * tau)
        sn = np.sin(wd * tau)
        u = env * sn
        e = np.exp(-tau / ramp)
        g = 1.0 - e
        if order == 0:
            term = g * u
        else:
            cs = np.cos(wd * tau)
            g1 = e / ramp
            u1 = env * (wd * cs - sig * sn)
            if order == 1:
                term = g1 * u + g * u1
            else:
                g2 = -e / ramp ** 2
                u2 = env * ((sig * sig - wd * wd) * sn - 2.0 * sig * wd * cs)
                term = g2 * u + 2.0 * g1 * u1 + g * u2
        return np.where(on, amp * term, 0.0)

    def height_m(self, t_s):
        return self._eval(t_s, 0)

    def vel_mps(self, t_s):
        return self._eval(t_s, 1)

    def accel_mps2(self, t_s):
        return self._eval(t_s, 2)

    @property
    def modes_hz(self) -> list[float]:
        return sorted(m.freq_hz for m in self.modes)


# The band the reconstruction of a table may claim: content near the table's
# own Nyquist is not resolved by it (a natural spline's second derivative there
# is mostly the table's rounding), so a table band-limits itself at this
# fraction of its rate when the part's corner lies above it.
TABLE_BAND_PER_RATE = 0.2

# The part's low-pass modelled as a Butterworth of this order run forwards and
# backwards (scipy's sosfiltfilt: zero phase, the square of the design's
# magnitude, so 8th-order roll-off: a decimation filter is steep, and the
# table's rounding noise rises as f^4). Designed this factor above the corner
# it is -3 dB at the corner: (1 + x^(2N))^-2 = 1/2.
_LOWPASS_ORDER = 4
_DESIGN_PER_CORNER = (2.0 ** 0.5 - 1.0) ** (-1.0 / (2 * _LOWPASS_ORDER))


def accel_through_lowpass_mps2(motion: Motion, t_s: np.ndarray, corner_hz: float | None) -> np.ndarray:
    """The motion's acceleration as a part whose digital low-pass has its corner at
    ``corner_hz`` outputs it: a band-limited motion (a table) filters itself; an
    analytic motion's modes lie far inside any ODR's pass band and pass as they are."""
    f = getattr(motion, "accel_lowpassed_mps2", None)
    if f is None or corner_hz is None:
        return motion.accel_mps2(t_s)
    return f(t_s, corner_hz)


#: The fewest rows a motion table is interpolated from.
TABLE_MIN_ROWS = 4


class TabulatedMotion:
    """Motion given as samples (``--motion MOTION.csv``), interpolated smoothly.

    A natural cubic spline through (time_s, height_m) gives the true height and
    velocity; outside the table the motion holds its end values at rest.

    The acceleration a part outputs is not the spline's second derivative: that
    amplifies the table's rounding by (2 pi f)^2 up to the table's Nyquist (a
    400 Hz table rounded to the micrometre gives ~0.3 m/s^2 of noise, aliased
    into the structural band at the part's ODR). A part band-limits what it
    outputs with its own digital filter at its ODR, so
    :meth:`accel_lowpassed_mps2` differentiates a band-limited reconstruction
    of the table instead: the table on a uniform grid at its median rate,
    low-passed with zero phase to -3 dB at the part's corner (a Butterworth
    forwards and backwards: 8th-order roll-off), splined, and
    the second derivative taken. The datasheets give the corner, not the
    filter's shape or phase; the group delay is not modelled (samples are the
    force at the sample instant, as in the twins).
    """

    def __init__(self, time_s: np.ndarray, height_m: np.ndarray):
        from scipy.interpolate import CubicSpline

        time_s = np.asarray(time_s, dtype=float)
        height_m = np.asarray(height_m, dtype=float)
        if time_s.ndim != 1 or len(time_s) < TABLE_MIN_ROWS or len(time_s) != len(height_m):
            raise ValueError(f"a tabulated motion needs at least {TABLE_MIN_ROWS} (time_s, height_m) rows")
        if np.any(np.diff(time_s) <= 0):
            raise ValueError("tabulated motion times must increase strictly")
        self.t0_s, self.t1_s = float(time_s[0]), float(time_s[-1])
        self.rate_hz = 1.0 / float(np.median(np.diff(time_s)))
        self.table_height_m = height_m.copy()  # the rows as given (read-only)
        self.table_height_m.flags.writeable = False
        self._spline = CubicSpline(time_s, height_m, bc_type="natural")
        self._d1 = self._spline.derivative(1)
        self._d2 = self._spline.derivative(2)
        self._lowpassed: dict[float, object] = {}  # corner, Hz -> second derivative of the reconstruction

    def _clip(self, t_s):
        return np.clip(np.asarray(t_s, dtype=float), self.t0_s, self.t1_s)

    def _inside(self, t_s):
        t = np.asarray(t_s, dtype=float)
        return (t >= self.t0_s) & (t <= self.t1_s)

    def uniform(self) -> tuple[np.ndarray, float]:
        """The table's height on a uniform grid at its median rate (the spline there), and that rate."""
        n = int(np.floor((self.t1_s - self.t0_s) * self.rate_hz)) + 1
        return self._spline(self.t0_s + np.arange(n) / self.rate_hz), self.rate_hz

    def band_hz(self, corner_hz: float) -> float:
        """The band the reconstruction keeps for a part with its corner at ``corner_hz``."""
        return min(float(corner_hz), TABLE_BAND_PER_RATE * self.rate_hz)

    def _lowpassed_d2(self, corner_hz: float):
        d2 = self._lowpassed.get(corner_hz)
        if d2 is None:
            from scipy.interpolate import CubicSpline
            from scipy.signal import butter, sosfiltfilt

            h, fs = self.uniform()
            design_hz = self.band_hz(corner_hz) * _DESIGN_PER_CORNER
            if len(h) > 15 and design_hz < 0.45 * fs:
                # the mean removed and put back: the filter's edge padding then starts near zero
                mean = float(np.mean(h))
                h = sosfiltfilt(butter(_LOWPASS_ORDER, design_hz, fs=fs, output="sos"), h - mean) + mean
            t = self.t0_s + np.arange(len(h)) / fs
            d2 = self._lowpassed[corner_hz] = CubicSpline(t, h, bc_type="natural").derivative(2)
        return d2

    def height_m(self, t_s):
        return self._spline(self._clip(t_s))

    def vel_mps(self, t_s):
        return np.where(self._inside(t_s), self._d1(self._clip(t_s)), 0.0)

    def accel_mps2(self, t_s):
        """The interpolating spline's second derivative (exact for the table, rounding included)."""
        return np.where(self._inside(t_s), self._d2(self._clip(t_s)), 0.0)

    def accel_lowpassed_mps2(self, t_s, corner_hz: float):
        """The acceleration a part with its digital low-pass corner at ``corner_hz`` outputs."""
        return np.where(self._inside(t_s), self._lowpassed_d2(float(corner_hz))(self._clip(t_s)), 0.0)


@dataclass(frozen=True)
class Burst(_FromTerms):
    """Shaking that builds up and dies away: sinusoids under one smooth envelope.

    ``h = e(t - onset) * sum A_k sin(w_k (t - onset) + phase_k)`` with
    ``e(s) = (s/tau)^3 exp(3 (1 - s/tau))`` for s >= 0 (peak 1 at s = tau, and
    zero before the onset together with its first two derivatives: the
    acceleration starts without a step, as real ground motion does at the
    bandwidth of a strong-motion record).
    """

    onset_s: float
    rise_s: float
    sines: Sequence[Sine]

    def _env(self, s):
        u = np.maximum(s, 0.0) / self.rise_s
        E = np.exp(3.0 * (1.0 - u))
        e0 = u ** 3 * E
        e1 = 3.0 * u * u * (1.0 - u) * E / self.rise_s
        e2 = 3.0 * E * (3.0 * u ** 3 - 6.0 * u * u + 2.0 * u) / self.rise_s ** 2
        return e0, e1, e2

    def _terms(self, t_s, order):
        s = np.asarray(t_s, dtype=float) - self.onset_s
        e0, e1, e2 = self._env(s)
        out = np.zeros_like(s)
        for k in self.sines:
            w = 2.0 * np.pi * k.freq_hz
            S = k.amp_m * np.sin(w * s + k.phase_rad)
            C = k.amp_m * w * np.cos(w * s + k.phase_rad)
            if order == 0:
                out += e0 * S
            elif order == 1:
                out += e1 * S + e0 * C
            else:
                out += e2 * S + 2.0 * e1 * C - e0 * w * w * S
        return np.where(s > 0.0, out, 0.0)

