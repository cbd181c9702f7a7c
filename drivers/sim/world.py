"""The one seeded world every simulated twin is driven by.

It holds the truth (the structure's vertical motion, gravity, tilt), the
simulated time, the host's CLOCK_MONOTONIC as a drifting function of GPS time,
named random streams (so adding a twin does not change the others' numbers)
and the fault switches a test turns on.

Time: the world's own time is GPS time, ``t_gps_ns``; ``t_s`` in motions is
seconds since ``t0_gps_ns``. The host clock is
``t_mono_ns = mono0_ns + (t_gps_ns - t0_gps_ns) * (1 + host_ppm * 1e-6)``.
The world is not thread-safe: one simulation loop owns it.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from fusion.model import G0_MPS2
from timesync.gpstime import DEFAULT_LEAP_S, NS_PER_S, WEEK_NS

from .motion import Motion, SineSum, accel_through_lowpass_mps2

# GPS week 2400 starts 2026-01-04; the default start is a whole second in it.
DEFAULT_T0_GPS_NS = 2400 * WEEK_NS + 388000 * NS_PER_S


# Every fault switch a twin reads, with what it does while on (the twins' docstrings
# give the parameters); a name not here would be switched on and read by nobody.
FAULT_NAMES: dict[str, str] = {
    "i2c_errors": "I2C transactions fail (drivers.sim.i2c_bus)",
    "accel_unplug": "the accelerometer does not acknowledge its address, then powers up in reset",
    "accel_stuck": "conversions stop reaching the accelerometer's output",
    "gnss_outage": "the receiver has no fix",
    "gnss_float": "RTK float solutions",
    "gnss_single": "stand-alone solutions, no corrections",
    "gnss_silent": "the receiver sends nothing",
    "gnss_corrupt": "bytes from the receiver flipped",
    "gnss_truncate": "frames from the receiver cut short",
    "gnss_wrong_baud": "the receiver's bytes as a UART at the wrong baud delivers them",
    "gnss_unplug": "the receiver's serial port vanishes (USB unplugged)",
    "gnss_cfg_nak": "the receiver refuses every configuration change (ACK-NAK), as when locked",
    "gnss_cfg_silent": "the receiver ignores UBX input: no answer to any poll or configuration",
    "caster_refuse_login": "the NTRIP caster answers 401 to every login",
    "pps_loss": "no PPS pulses",
    "pps_drop": "single PPS pulses dropped",
    "pps_glitch": "spurious PPS edges",
    "pps_overflow": "the kernel's edge buffer overflows",
    "base_silent": "the base station sends no RTCM3",
    "base_garbage": "the base station sends random bytes instead of RTCM3",
    "caster_down": "the NTRIP caster closes every stream and refuses connections",
}


#: The parameters the twins read from a fault (their docstrings say which fault reads which),
#: by kind: ``probability`` 0..1, ``count`` a whole number >= 0, ``errno`` a positive errno,
#: ``address`` a 7-bit I2C address. Others are carried along unread.
FAULT_PARAMS: dict[str, str] = {
    "p": "probability", "partial_p": "probability", "p_byte": "probability", "p_frame": "probability",
    "n_bytes": "count", "errno": "errno", "address": "address",
}


@dataclass(frozen=True)
class Fault:
    """A fault switched on over [start_s, end_s) of world time (seconds from start)."""

    name: str
    start_s: float
    end_s: float = float("inf")
    params: dict = field(default_factory=dict)


class _FaultsNamed(NamedTuple):
    """The faults of one name, and the fault list they were picked from (its identity and length)."""

    list_id: int
    list_len: int
    faults: tuple


class World:
    def __init__(self, seed: int = 0, motion: Motion | None = None, *,
                 t0_gps_ns: int = DEFAULT_T0_GPS_NS, host_ppm: float = 0.0,
                 mono0_ns: int = 1_000_000_000_000, gravity_mps2: float = G0_MPS2,
                 tilt_rad: tuple[float, float] = (0.0, 0.0), leap_s: int = DEFAULT_LEAP_S,
                 faults: list[Fault] | tuple[Fault, ...] = ()):
        self.seed = int(seed)
        self.motion = motion if motion is not None else SineSum(())
        self.t0_gps_ns = int(t0_gps_ns)
        self.host_ppm = float(host_ppm)
        self.mono0_ns = int(mono0_ns)
        self.gravity_mps2 = float(gravity_mps2)
        self.tilt_rad = tuple(float(x) for x in tilt_rad)
        self.leap_s = int(leap_s)
        self.faults = list(faults)
        self._by_name: dict[str, _FaultsNamed] = {}
        self.t_gps_ns = self.t0_gps_ns  # the simulated "now"
        self._rngs: dict[str, np.random.Generator] = {}

    # -- time -------------------------------------------------------------
    def t_s(self, t_gps_ns: int | np.ndarray) -> float | np.ndarray:
        """Seconds since the world's start for a GPS time."""
        return (np.asarray(t_gps_ns, dtype=np.int64) - self.t0_gps_ns) * 1e-9

    def host_mono_ns(self, t_gps_ns: int | np.ndarray) -> int | np.ndarray:
        """The host CLOCK_MONOTONIC reading at a GPS time (the host oscillator drifts)."""
        if type(t_gps_ns) is int:  # the common scalar case, without numpy's overhead
            dt = t_gps_ns - self.t0_gps_ns
            return self.mono0_ns + dt + round(dt * (self.host_ppm * 1e-6))
        dt = np.asarray(t_gps_ns, dtype=np.int64) - self.t0_gps_ns
        out = self.mono0_ns + dt + np.rint(dt * (self.host_ppm * 1e-6)).astype(np.int64)
        return int(out) if np.ndim(out) == 0 else out

    def gps_of_mono_ns(self, t_mono_ns: int) -> int:
        """Inverse of :meth:`host_mono_ns` (truth, for scoring time sync)."""
        d = (int(t_mono_ns) - self.mono0_ns) / (1.0 + self.host_ppm * 1e-6)
        return self.t0_gps_ns + int(round(d))

    def advance_to(self, t_gps_ns: int) -> None:
        if t_gps_ns < self.t_gps_ns:
            raise ValueError("the world's time does not go backwards")
        self.t_gps_ns = int(t_gps_ns)

    # -- randomness ---------------------------------------------------------
    def rng(self, name: str) -> np.random.Generator:
        """An independent, reproducible random stream for one named twin."""
        if name not in self._rngs:
            key = zlib.crc32(name.encode())
            self._rngs[name] = np.random.default_rng([self.seed, key])
        return self._rngs[name]

    # -- truth ----------------------------------------------------------------
    def specific_force_mps2(self, t_s: np.ndarray, lowpass_hz: float | None = None) -> np.ndarray:
        """True specific force in the sensor frame, (n, 3), m/s^2.

        The sensor's z axis points up when level; tilt (roll, pitch) rotates
        the vertical vector (gravity plus vertical acceleration) into x and y.
        ``lowpass_hz``: the corner of the part's digital low-pass, for a motion
        that is band-limited (a table; see ``accel_through_lowpass_mps2``).
        """
        t_s = np.asarray(t_s, dtype=float)
        up = self.gravity_mps2 + accel_through_lowpass_mps2(self.motion, t_s, lowpass_hz)
        roll, pitch = self.tilt_rad
        out = np.empty((len(t_s), 3))
        out[:, 0] = -np.sin(pitch) * up
        out[:, 1] = np.sin(roll) * np.cos(pitch) * up
        out[:, 2] = np.cos(roll) * np.cos(pitch) * up
        return out

    # -- faults ---------------------------------------------------------------
    def fault(self, name: str, t_s: float | None = None) -> Fault | None:
        """The fault of this name active at ``t_s`` (default: now), or None."""
        t = float(self.t_s(self.t_gps_ns)) if t_s is None else t_s
        for f in self.faults:
            if f.name == name and f.start_s <= t < f.end_s:
                return f
        return None

    def faults_named(self, name: str) -> tuple[Fault, ...]:
        """Every fault of this name, in list order.

        The twins ask at every bus transaction; the answer is kept until the
        list changes (``add_fault``, or a new list assigned to ``faults``)."""
        c = self._by_name.get(name)
        if c is None or c.list_id != id(self.faults) or c.list_len != len(self.faults):
            c = self._by_name[name] = _FaultsNamed(id(self.faults), len(self.faults),
                                                   tuple(f for f in self.faults if f.name == name))
        return c.faults

    def add_fault(self, fault: Fault) -> None:
        self.faults.append(fault)
