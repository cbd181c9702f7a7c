"""The per-run payload builders' array work, compiled: ``/fusion/state`` and ``/imu/accel``.

The processor builds one ``/fusion/state`` and one ``/imu/accel`` payload per
published run, ~10 a second, each of ~12 samples at 125 Hz. On arrays that
short numpy's fixed cost per call is most of the work (stacking four columns
alone takes ~4 us on the project's machine), and the Python-float loops that
replaced it cost ~1/3 us a value: ``schemas.fusion_state`` took ~40 us a run,
~55 in the replay, where the interpreter's caches are shared (issue 19). These
loops do the same IEEE operations as ``schemas``' generic path, value by value:

* rounding to a field's step: ``rint(x * step) / step`` (half to even, a zero
  keeping the sign of what was rounded: ``_rounded`` and the numpy path agree);
* the datum test (``schemas._datum_of``): ``lp - lpd``, each within 1e-9 of the
  first, all finite;
* the complementary test (``schemas._complementary``): ``(h - d) - lp`` within
  1e-9, ``lp`` finite;
* the whole-LSB test of ``schemas.imu_accel``: ``a / lsb`` within 1e-6 of its
  ``rint`` (the product's own float64 rounding is ~1e-16 of it), below 2**31.

so the payloads are the same values (``tests/firmware_host/test_schemas.py``
holds them against the generic path). No I/O. As ``fusion.ekf``, set
NUMBA_DISABLE_JIT=1 to step through them in Python.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def run_columns(h, dyn, vel, lp, lpd, mult):
    """The five per-sample columns of a fused run (height, dynamic, velocity, long-period and
    its deflection; equal length) rounded to their steps ``mult`` (2**k; 0: kept as given).

    Returns (rounded (5, n), the count of non-finite rounded values per column, the datum
    ``lp[0] - lpd[0]`` and whether every ``lp - lpd`` is finite and within 1e-9 of it, whether
    every ``lp`` is finite and ``h - dyn`` within 1e-9 of it)."""
    n = h.shape[0]
    out = np.empty((5, n))
    bad = np.zeros(5, np.int64)
    for i in range(5):
        col = h if i == 0 else dyn if i == 1 else vel if i == 2 else lp if i == 3 else lpd
        m = mult[i]
        for j in range(n):
            x = col[j]
            y = np.rint(x * m) / m if m != 0.0 else x
            if not math.isfinite(y):
                bad[i] += 1
            out[i, j] = y
    datum = lp[0] - lpd[0]
    datum_ok = True
    comp = True
    for j in range(n):
        d = lp[j] - lpd[j]
        if not (math.isfinite(d) and abs(d - datum) <= 1e-9):
            datum_ok = False
        if not (math.isfinite(lp[j]) and abs(h[j] - dyn[j] - lp[j]) <= 1e-9):
            comp = False
    return out, bad, datum, datum_ok, comp


@njit(cache=True)
def whole_lsbs(a, lsb):
    """The counts of ``lsb`` in each value of ``a`` (n, 3), as (3, n) int64, and whether they
    are whole: every value finite, within 1e-6 of a whole count, below 2**31 counts."""
    n = a.shape[0]
    out = np.empty((3, n), np.int64)
    ok = n > 0
    for j in range(n):
        for i in range(3):
            x = a[j, i]
            if not math.isfinite(x):
                ok = False
                out[i, j] = 0
                continue
            q = x / lsb
            r = np.rint(q)
            if not (abs(q - r) <= 1e-6 and abs(r) < 2.0 ** 31):
                ok = False
                out[i, j] = 0
                continue
            out[i, j] = np.int64(r)
    return out, ok


def warm_up() -> None:
    """Compile (or load from numba's cache) the loops now, not on the first published run."""
    z = np.zeros(2)
    run_columns(z, z, z, z, z, np.ones(5))
    whole_lsbs(np.zeros((2, 3)), 1.0)
