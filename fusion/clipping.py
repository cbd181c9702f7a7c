"""Samples near the accelerometer's full scale: clipped, so their acceleration is unknown.

A MEMS part saturates at its range (ADXL355: +-2/4/8 g, register RANGE;
ADXL345: +-2/4/8/16 g, DATA_FORMAT): beyond it the output stays at the rail
(or wraps, which the driver's decoding cannot undo), so a sample within a
small margin of full scale says only that the acceleration was at least that
large. The filter then treats the intervals next to it as it treats a gap
(``fusion.nodes``): unknown acceleration, with a variance of the order of the
full scale itself (the true value lies beyond the rail by an unknown amount).
"""
from __future__ import annotations

import numpy as np

from .model import G0_MPS2


def range_mps2(range_g: float | None) -> float | None:
    """A part's full scale in m/s^2 from its range in g (None: unknown)."""
    return None if range_g is None else float(range_g) * G0_MPS2


def range_g(full_scale_mps2: float | None) -> float | None:
    """The inverse of :func:`range_mps2`: a full scale in m/s^2 as the range in g (None: unknown),
    rounded to 1e-9 g so that a range given in g comes back as given."""
    return None if full_scale_mps2 is None else round(float(full_scale_mps2) / G0_MPS2, 9)


def clipped_mask(accel_mps2: np.ndarray, full_scale_mps2: float | None, margin: float) -> np.ndarray:
    """True where a raw sample (gravity included, as the part outputs it) lies within
    ``margin`` (a fraction of full scale) of +-full scale; all False if the range is unknown."""
    a = np.asarray(accel_mps2, float)
    if full_scale_mps2 is None:
        return np.zeros(a.shape, bool)
    if not full_scale_mps2 > 0 or not 0 <= margin < 1:
        raise ValueError(f"full scale must be > 0 and margin in [0, 1): got {full_scale_mps2!r}, {margin!r}")
    return np.abs(a) >= (1.0 - margin) * full_scale_mps2


def clip_variance_mps4(full_scale_mps2: float | None) -> float:
    """Variance of the unknown acceleration over an interval that touches a clipped sample."""
    return 0.0 if full_scale_mps2 is None else float(full_scale_mps2) ** 2


def touching(clipped: np.ndarray, before: bool = False) -> np.ndarray:
    """Intervals (each ending at a sample) that touch a clipped sample: the acceleration
    is linear between samples, so a clipped sample spoils the interval before and after it.
    ``before`` says whether the sample preceding the first one was clipped."""
    c = np.asarray(clipped, bool)
    prev = np.concatenate([[before], c[:-1]]) if len(c) else c
    return c | prev
