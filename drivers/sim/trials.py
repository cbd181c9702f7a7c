"""Trials at the level of the vertical channels (the paper's, and a Wilford-like
deck's; the simulated *box*'s scenarios are ``firmware_host.sim_rig``'s): what the sensors would
report (raw vertical specific force, GNSS antenna height with quality) and the
truth behind it. The register-level and byte-level twins are driven by the
same motions and profiles; this module gives fusion and its benchmark the
paper's trials directly.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Sequence

import numpy as np

from fusion.model import G0_MPS2

from .motion import Burst, DampedMode, Motion, ModeSum, Sine, SineSum
from .profiles import ADXL355, CROSSBOW_IMU400CC, PROFILES, AccelProfile, accel_raw

if TYPE_CHECKING:
    from .ambient import AmbientMode

GGA_RTK_FIXED, GGA_RTK_FLOAT, GGA_DGPS, GGA_SINGLE = 4, 5, 2, 1


@dataclass
class ChannelData:
    """Both sensor streams of one trial in a shared timebase (seconds from start)."""

    t_accel_s: np.ndarray
    accel_mps2: np.ndarray  # raw vertical specific force
    t_gnss_s: np.ndarray
    height_m: np.ndarray  # GNSS antenna height
    quality: np.ndarray  # GGA fix quality per epoch
    motion: Motion
    truth_bias_mps2: np.ndarray  # at accel times
    truth_scale: np.ndarray  # at accel times
    modes_hz: list[float]
    base_height_m: float = 0.0  # datum offset added to the deflection
    lever_m: float = 0.0  # antenna height above the accelerometer
    multipath_m: np.ndarray | None = None  # long-period GNSS error at GNSS epochs
    outages: list[tuple[float, float]] = field(default_factory=list)
    sigma_m: np.ndarray | None = None  # receiver-reported vertical sigma per epoch

    def truth_height_m(self, t_s: np.ndarray) -> np.ndarray:
        """True antenna height at ``t_s``."""
        return self.base_height_m + self.lever_m + self.motion.height_m(t_s)


def _epochs(duration_s: float, rate_hz: float) -> np.ndarray:
    n = int(round(duration_s * rate_hz)) + 1
    return np.arange(n) / rate_hz


def paper_trial(seed: int = 0, duration_s: float = 60.0, accel_hz: float = 100.0,
                gnss_hz: float = 5.0, gnss_sigma_m: float = 0.01,
                outage: tuple[float, float] | None = (30.0, 33.0),
                profile: AccelProfile = CROSSBOW_IMU400CC) -> ChannelData:
    """Section 5 of Meng, Wang & Han (2014) with Table 1.

    x(t) = 0.01 sin(2 pi 2 t) + 0.008 sin(2 pi 5 t + pi/4) + 0.005 sin(2 pi 0.8 t + pi/3);
    GNSS: x + N(0, 0.01^2) at 5 Hz; accelerometer at 100 Hz with the Crossbow
    IMU400CC errors; GNSS blocked over the open interval (30 s, 33 s).
    """
    rng = np.random.default_rng(seed)
    motion = SineSum((Sine(2.0, 0.010), Sine(5.0, 0.008, np.pi / 4), Sine(0.8, 0.005, np.pi / 3)))
    t_a = _epochs(duration_s, accel_hz)
    raw, b, f = accel_raw(t_a, motion.accel_mps2(t_a), profile, accel_hz, rng)
    t_g = _epochs(duration_s, gnss_hz)
    h = motion.height_m(t_g) + gnss_sigma_m * rng.standard_normal(len(t_g))
    outages = []
    if outage is not None:
        keep = ~((t_g > outage[0]) & (t_g < outage[1]))
        t_g, h = t_g[keep], h[keep]
        outages.append(outage)
    return ChannelData(t_a, raw, t_g, h, np.full(len(t_g), GGA_RTK_FIXED), motion, b, f,
                       motion.modes_hz, outages=outages)


def wilford_motion(duration_s: float, jump_at_s: float | None = None) -> ModeSum:
    """A Wilford-like deck (section 6, Table 2): five vertical modes.

    Modes 2 and 3 (1.72, 2.10 Hz) are large enough for GNSS; 4 and 5 (1.87,
    2.90 Hz) only for the accelerometer; 10.05 Hz is tiny. People jumping at
    ``jump_at_s`` kick every mode into a damped free vibration.
    """
    jump_at_s = duration_s * 0.4 if jump_at_s is None else jump_at_s
    ev = lambda amp: ((jump_at_s, amp),)  # noqa: E731
    return ModeSum((
        DampedMode(1.720, 0.004, 0.010, 0.3, ev(0.012)),
        DampedMode(2.104, 0.003, 0.012, 1.1, ev(0.010)),
        DampedMode(1.870, 0.0008, 0.010, 2.0, ev(0.0015)),
        DampedMode(2.905, 0.0004, 0.015, 0.7, ev(0.0008)),
        DampedMode(10.050, 0.00003, 0.020, 0.2, ev(0.00004)),
    ))


def multipath(t_s: np.ndarray, rng: np.random.Generator, amp_m: float = 0.012) -> np.ndarray:
    """Long-period GNSS error (multipath and flicker), power in 0.001-0.2 Hz."""
    freqs = np.exp(rng.uniform(np.log(0.001), np.log(0.15), 12))
    amps = amp_m * rng.uniform(0.2, 1.0, 12) / np.sqrt(12 / 2)
    phases = rng.uniform(0, 2 * np.pi, 12)
    return sum(a * np.sin(2 * np.pi * fr * t_s + p) for fr, a, p in zip(freqs, amps, phases))


def wilford_trial(seed: int = 0, duration_s: float = 300.0, accel_hz: float = 80.0,
                  gnss_hz: float = 10.0, gnss_sigma_m: float = 0.005,
                  bias_mps2: float = 0.37, scale: float = 1100e-6,
                  outage: tuple[float, float] | None = None,
                  float_period: tuple[float, float] | None = None) -> ChannelData:
    """Section 6: gravity in the raw signal, bias 0.37 m/s^2, scale 1100 ppm,
    multipath, an optional outage and an optional period of float fixes."""
    rng = np.random.default_rng(seed)
    motion = wilford_motion(duration_s)
    # the paper's estimates are turn-on values; they wander slowly around them
    prof = AccelProfile(name="wilford", vrw_mps_sqrt_s=2.0e-4 * G0_MPS2, bias0_mps2=0.0,
                        sigma_bias_mps2=0.002, tau_bias_s=600.0, scale0=0.0,
                        sigma_scale=300e-6, tau_scale_s=3600.0,
                        bias_on_mps2=bias_mps2, scale_on=scale)
    t_a = _epochs(duration_s, accel_hz)
    raw, b, f = accel_raw(t_a, motion.accel_mps2(t_a), prof, accel_hz, rng, gravity_mps2=G0_MPS2)
    t_g = _epochs(duration_s, gnss_hz)
    mp = multipath(t_g, rng)
    base = 45.0
    q = np.full(len(t_g), GGA_RTK_FIXED)
    noise = gnss_sigma_m * rng.standard_normal(len(t_g))
    if float_period is not None:
        inside = (t_g >= float_period[0]) & (t_g < float_period[1])
        q[inside] = GGA_RTK_FLOAT
        noise[inside] = 0.15 * rng.standard_normal(inside.sum()) + 0.2
    h = base + motion.height_m(t_g) + mp + noise
    outages = []
    keep = np.ones(len(t_g), bool)
    if outage is not None:
        keep = ~((t_g > outage[0]) & (t_g < outage[1]))
        outages.append(outage)
    return ChannelData(t_a, raw, t_g[keep], h[keep], q[keep], motion, b, f,
                       motion.modes_hz, base_height_m=base, multipath_m=mp[keep], outages=outages)


def ambient_trial(seed: int = 0, duration_s: float = 600.0, accel_hz: float = 125.0,
                  gnss_hz: float = 10.0, *, modes: Sequence[AmbientMode] | None = None,
                  profile: AccelProfile | None = None, gnss_sigma_m: float = 0.005,
                  reported_sigma_m: float | None = None, multipath_amp_m: float = 0.012,
                  base_height_m: float = 45.0) -> ChannelData:
    """A deck in random ambient response (``drivers.sim.ambient``), with gravity in the
    raw signal, multipath and white GNSS noise of ``gnss_sigma_m``.

    ``modes`` default to the Wilford-like ambient modes; ``profile`` to the
    ADXL355's part errors. ``reported_sigma_m`` is the vertical sigma the receiver
    claims per epoch (``ChannelData.sigma_m``), which need not be the true one:
    a receiver's sigma is a model too. None: no sigma reported.
    """
    from .ambient import WILFORD_AMBIENT, AmbientDeck

    rng = np.random.default_rng(seed)
    deck = AmbientDeck.draw(WILFORD_AMBIENT if modes is None else tuple(modes), seed=seed + 10_000,
                            duration_s=duration_s)
    prof = profile if profile is not None else PROFILES["adxl355"]
    t_a = _epochs(duration_s, accel_hz)
    raw, b, f = accel_raw(t_a, deck.accel_mps2(t_a), prof, accel_hz, rng, gravity_mps2=G0_MPS2)
    t_g = _epochs(duration_s, gnss_hz)
    mp = multipath(t_g, rng, multipath_amp_m)
    h = base_height_m + deck.height_m(t_g) + mp + gnss_sigma_m * rng.standard_normal(len(t_g))
    sig = None if reported_sigma_m is None else np.full(len(t_g), float(reported_sigma_m))
    return ChannelData(t_a, raw, t_g, h, np.full(len(t_g), GGA_RTK_FIXED), deck, b, f,
                       deck.modes_hz, base_height_m=base_height_m, multipath_m=mp, sigma_m=sig)


def quake_motion(onset_s: float, amp_scale: float = 1.0) -> Burst:
    """Ground shaking of a near earthquake (vertical): long-period motion of
    decimetres and short-period acceleration up to about 0.7 g, building up over
    4 s from ``onset_s`` and dying away over some twenty seconds.
    """
    return Burst(onset_s, 4.0, tuple(Sine(f, a * amp_scale, p) for f, a, p in (
        (0.35, 0.20, 0.0), (0.80, 0.08, 0.4), (1.60, 0.025, 1.1), (3.00, 0.006, 2.0))))


def quake_trial(seed: int = 0, duration_s: float = 120.0, onset_s: float = 40.0,
                accel_hz: float = 100.0, gnss_hz: float = 1.0, gnss_sigma_m: float = 0.01,
                scale_error: float = 0.0, range_g: float | None = None, amp_scale: float = 1.0,
                profile: AccelProfile = ADXL355) -> ChannelData:
    """Strong motion: the part's own errors, plus ``scale_error`` (a relative
    sensitivity error the filter's model does not know of, e.g. a wrong range
    setting or a tilted mount) and saturation at ``range_g`` (the output stays at
    the rail). GNSS: truth + white noise of ``gnss_sigma_m``, reported as its sigma.
    """
    rng = np.random.default_rng(seed)
    motion = quake_motion(onset_s, amp_scale)
    t_a = _epochs(duration_s, accel_hz)
    a = motion.accel_mps2(t_a)
    raw, b, f = accel_raw(t_a, a, profile, accel_hz, rng, gravity_mps2=G0_MPS2)
    raw = raw + scale_error * a
    if range_g is not None:
        raw = np.clip(raw, -range_g * G0_MPS2, range_g * G0_MPS2)
    t_g = _epochs(duration_s, gnss_hz)
    h = motion.height_m(t_g) + gnss_sigma_m * rng.standard_normal(len(t_g))
    return ChannelData(t_a, raw, t_g, h, np.full(len(t_g), GGA_RTK_FIXED), motion, b, f, [],
                       sigma_m=np.full(len(t_g), gnss_sigma_m))
