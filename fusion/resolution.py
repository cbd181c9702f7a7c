"""What a record of a given length resolves of a mode.

A mode's half-power half-width is ``zeta f`` (Hz). A periodogram of a record of ``T`` s has bins
``1 / T`` apart, so a mode whose half-width is narrower than one bin is a line in it: a steady
sine and a mode damped at ``zeta`` below ``1 / (f T)`` look alike, and the record says only that
the damping is below that. The identifier (``fusion.oma``) holds a fit to the same test.
"""
from __future__ import annotations

import numpy as np


def damping_floor(freq_hz, duration_s):
    """The least damping ratio a record of ``duration_s`` s resolves at ``freq_hz`` (Hz):
    ``1 / (f T)``, the width of one periodogram bin as a half-power half-width; NaN where the
    frequency or the length is not positive (not known). Takes arrays."""
    ft = np.asarray(freq_hz, dtype=float) * np.asarray(duration_s, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ft > 0, 1.0 / ft, np.nan)
