"""Value types the drivers hand to time sync, fusion and the recorder.

All are frozen. Times are integer nanoseconds and the name says the timebase:
``t_mono_ns`` is host CLOCK_MONOTONIC (what serial/I2C reads and gpiod edges
are stamped with), ``t_gps_ns`` is GPS time since 1980-01-06 00:00:00 with no
leap seconds.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np


class FixType(str, enum.Enum):
    """Solution type of a GNSS fix, as recorded on ``/gnss/fix``."""

    NONE = "none"
    SINGLE = "single"
    DGPS = "dgps"
    RTK_FLOAT = "rtk_float"
    RTK_FIXED = "rtk_fixed"

    @property
    def gga_quality(self) -> int:
        """The NMEA GGA fix-quality code of this type (what ``fusion`` takes)."""
        return _GGA_OF[self]

    @classmethod
    def from_gga_quality(cls, quality: int) -> "FixType":
        """GGA quality 0-8 to a fix type (6 dead reckoning, 7 manual, 8 sim: none)."""
        return {4: cls.RTK_FIXED, 5: cls.RTK_FLOAT, 2: cls.DGPS, 1: cls.SINGLE,
                3: cls.SINGLE}.get(int(quality), cls.NONE)


_GGA_OF = {FixType.NONE: 0, FixType.SINGLE: 1, FixType.DGPS: 2,
           FixType.RTK_FLOAT: 5, FixType.RTK_FIXED: 4}


@dataclass(frozen=True, slots=True)
class RawBytes:
    """Bytes exactly as read from a port, for lossless recording."""

    t_mono_ns: int  # host monotonic time at which the read returned
    data: bytes
    source: str = "gnss"


@dataclass(frozen=True, slots=True)
class GnssFix:
    """One navigation solution of the receiver."""

    t_gps_ns: int  # epoch of the solution, GPS time
    t_mono_ns: int  # host monotonic time of the read that completed the fix
    fix_type: FixType
    height_m: float  # ellipsoidal height of the antenna phase centre, m
    sigma_v_m: float | None = None  # receiver's vertical 1-sigma, m (vAcc, GST)
    height_msl_m: float | None = None  # height above mean sea level, m
    lat_deg: float | None = None
    lon_deg: float | None = None
    sigma_h_m: float | None = None  # receiver's horizontal 1-sigma, m
    num_sats: int | None = None  # satellites used in the solution
    correction_age_s: float | None = None  # age of RTK/DGPS corrections, s
    source: str = ""  # messages the fix was built from, e.g. "NAV-PVT+NAV-HPPOSLLH"


@dataclass(frozen=True, slots=True)
class TimePulse:
    """What the receiver says about a PPS pulse (UBX TIM-TP: the *next* pulse)."""

    t_mono_ns: int  # host monotonic time the message was read
    t_gps_pulse_ns: int  # GPS time of the pulse the message describes
    quant_error_ps: int | None = None  # receiver's quantisation error (qErr), ps
    source: str = "TIM-TP"


@dataclass(frozen=True, slots=True)
class LeapSeconds:
    """GPS-UTC offset as reported by the receiver (NAV-TIMEGPS, NAV-TIMELS)."""

    t_mono_ns: int
    leap_s: int  # GPS - UTC, s (18 since 2017)
    valid: bool


@dataclass(frozen=True, slots=True)
class Edge:
    """One GPIO edge (a PPS pulse or an accelerometer DRDY), as libgpiod v2 gives it."""

    t_mono_ns: int  # kernel timestamp of the edge in the request's event clock (monotonic by default)
    line_offset: int
    global_seqno: int  # sequence number across all lines of the request
    line_seqno: int  # sequence number on this line; a jump means events were lost
    rising: bool = True


@dataclass(frozen=True, slots=True)
class AccelBatch:
    """One FIFO drain of the accelerometer: the samples, their raw counts, the read times.

    The FIFO holds no times: a batch says when it was read, and time sync gives
    each sample its GPS time from the sensor's sample clock.
    """

    t_mono_start_ns: int  # host monotonic just before the drain's first read (the one latching the FIFO count)
    t_mono_ns: int  # host monotonic when the transaction returned
    counts: np.ndarray  # (n, 3) int32, raw register counts, sensor axes x, y, z
    accel_mps2: np.ndarray  # (n, 3) float64, specific force, m/s^2, sensor axes
    overrun: bool  # FIFO overflowed before this read: samples were lost before it
    part: str  # "adxl355" or "adxl345"
    odr_hz: float  # configured (nominal) output data rate, Hz
    temperature_c: float | None = None
    dropped_sets: int = 0  # partial / resynchronised sets discarded in this read
    extra: dict = field(default_factory=dict)
    # host monotonic when the read that latched the FIFO count returned (the count is
    # its last byte, so the latch lies just before this); None when not measured
    t_mono_count_ns: int | None = None

    def __post_init__(self) -> None:
        for name in ("counts", "accel_mps2"):
            arr = getattr(self, name)
            if arr.ndim != 2 or arr.shape[1] != 3:
                raise ValueError(f"AccelBatch.{name} must have shape (n, 3), got {arr.shape}")
            arr.flags.writeable = False
        if len(self.counts) != len(self.accel_mps2):
            raise ValueError("AccelBatch counts and accel_mps2 differ in length")

    def __len__(self) -> int:
        return len(self.counts)
