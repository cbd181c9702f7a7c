"""The filter's states, sensor model and measurement-noise model, named once.

States (error state, x = true - nominal), with their index:

    DP  0  position of the accelerometer, m
    DV  1  vertical velocity, m/s
    DB  2  accelerometer bias, m/s^2
    DF  3  accelerometer scale-factor error, dimensionless
    DL  4  vertical offset GNSS antenna phase centre - accelerometer, m
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

DP, DV, DB, DF, DL = 0, 1, 2, 3, 4
N_STATES = 5
STATE_NAMES = ("dp", "dv", "db", "df", "dL")

G0_MPS2 = 9.80665  # standard gravity; the default nominal when gravity is in the signal

# GGA fix quality codes.
Q_INVALID, Q_SINGLE, Q_DGPS, Q_PPS, Q_RTK_FIXED, Q_RTK_FLOAT = 0, 1, 2, 3, 4, 5


@dataclass(frozen=True)
class SensorModel:
    """Accelerometer error model of eq. 1-3 and the lever-offset random walk.

    vrw_mps_sqrt_s: white acceleration noise as velocity random walk, m/s/sqrt(s)
      (the paper's 0.5 m/s/sqrt(h) is 0.5/60).
    sigma_bias_mps2, tau_bias_s: steady-state sigma and correlation time of the
      bias Gauss-Markov process; likewise the scale factor.
    lever_rw_m_sqrt_s: random walk of the antenna-accelerometer offset.
    """

    vrw_mps_sqrt_s: float = 0.5 / 60.0
    sigma_bias_mps2: float = 12e-3 * G0_MPS2
    tau_bias_s: float = 200.0
    sigma_scale: float = 4000e-6
    tau_scale_s: float = 1000.0
    lever_rw_m_sqrt_s: float = 1e-5

    def with_(self, **kw) -> "SensorModel":
        return replace(self, **kw)


# Sensor profiles the CLI can name (the paper's Table 1 is the default).
SENSOR_MODELS = {
    "crossbow-imu400cc": SensorModel(),
    "adxl355": SensorModel(vrw_mps_sqrt_s=22.5e-6 * G0_MPS2, sigma_bias_mps2=0.5e-3 * G0_MPS2,
                           tau_bias_s=600.0, sigma_scale=500e-6, tau_scale_s=3600.0),
    "adxl345": SensorModel(vrw_mps_sqrt_s=0.6e-3 * G0_MPS2, sigma_bias_mps2=2e-3 * G0_MPS2,
                           tau_bias_s=600.0, sigma_scale=2e-3, tau_scale_s=3600.0),
}


@dataclass(frozen=True)
class NoiseModel:
    """Vertical measurement noise of a GNSS epoch from what the receiver reports.

    The table gives the 1-sigma assumed for each GGA quality when no sigma is
    reported; a reported sigma is used but never below the quality's floor, so a
    float or single fix claiming centimetres is still not treated as fixed.
    Qualities not in the table (0 invalid, 6 dead reckoning, ...) are rejected.
    A float solution's error is correlated over minutes (its ambiguities are
    wrong, not noisy), which a white-noise model cannot express: its floor is
    therefore the decimetre level whatever the receiver claims.
    """

    sigma_by_quality_m: tuple[tuple[int, float], ...] = (
        (Q_RTK_FIXED, 0.010), (Q_RTK_FLOAT, 0.25), (Q_DGPS, 0.8), (Q_PPS, 0.8), (Q_SINGLE, 3.0))
    floor_by_quality_m: tuple[tuple[int, float], ...] = (
        (Q_RTK_FIXED, 0.003), (Q_RTK_FLOAT, 0.25), (Q_DGPS, 0.4), (Q_PPS, 0.4), (Q_SINGLE, 1.5))
    default_quality: int = Q_RTK_FIXED

    def variance_m2(self, quality: np.ndarray | None, sigma_m: np.ndarray | None, n: int) -> np.ndarray:
        """Per-epoch measurement variance, m^2; +inf marks an epoch to reject."""
        q = np.full(n, self.default_quality) if quality is None else np.asarray(quality, dtype=int)
        table = dict(self.sigma_by_quality_m)
        floor = dict(self.floor_by_quality_m)
        sig = np.array([table.get(int(v), np.inf) for v in q], dtype=float)
        if sigma_m is not None:
            s = np.asarray(sigma_m, dtype=float)
            fl = np.array([floor.get(int(v), np.inf) for v in q], dtype=float)
            given = np.isfinite(s) & (s > 0)
            sig = np.where(given, np.maximum(s, fl), sig)
        return sig * sig
