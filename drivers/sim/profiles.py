"""Sensor error profiles and the random processes that realise them.

The accelerometer model is the paper's (eq. 1-3)::

    a_raw = (1 + f) (a + g) + b + v_a,   v_a ~ N(0, vrw^2 * odr)
    b = b_on + b_gm,  b_gm' = -b_gm / tau_b + w_b     (first-order Gauss-Markov)
    f = f_on + f_gm,  f_gm' = -f_gm / tau_f + w_f

with ``a`` the kinematic vertical acceleration and ``g`` gravity when the
axis is vertical. ``bias0``/``scale0`` are the processes' values at t = 0 and
``sigma_*`` their steady-state standard deviations. The white noise is given
as velocity random walk (m/s/sqrt(s)); sampled at ``odr`` it is a per-sample
standard deviation of ``vrw * sqrt(odr)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

G0_MPS2 = 9.80665  # standard gravity
MG_MPS2 = G0_MPS2 * 1e-3


def vrw_from_m_s_sqrt_h(vrw_m_s_sqrt_h: float) -> float:
    """Velocity random walk in m/s/sqrt(h) to m/s/sqrt(s)."""
    return vrw_m_s_sqrt_h / 60.0


@dataclass(frozen=True)
class AccelProfile:
    name: str
    vrw_mps_sqrt_s: float  # white acceleration noise as velocity random walk
    bias0_mps2: float
    sigma_bias_mps2: float
    tau_bias_s: float
    scale0: float  # scale-factor error, dimensionless (4000 ppm = 4e-3)
    sigma_scale: float
    tau_scale_s: float
    range_g: float = 10.0
    bias_on_mps2: float = 0.0  # constant turn-on bias
    scale_on: float = 0.0  # constant turn-on scale-factor error

    def noise_sigma_mps2(self, odr_hz: float) -> float:
        """Per-sample white-noise standard deviation at this output rate."""
        return self.vrw_mps_sqrt_s * np.sqrt(odr_hz)


# The paper's Table 1 (Crossbow IMU400CC): bias 12 mg, scale factor 4000 ppm,
# VRW 0.5 m/s/sqrt(h), tau_b 200 s, tau_f 1000 s, range +-10 g.
CROSSBOW_IMU400CC = AccelProfile(
    name="crossbow-imu400cc",
    vrw_mps_sqrt_s=vrw_from_m_s_sqrt_h(0.5),
    bias0_mps2=12.0 * MG_MPS2, sigma_bias_mps2=12.0 * MG_MPS2, tau_bias_s=200.0,
    scale0=4000e-6, sigma_scale=4000e-6, tau_scale_s=1000.0,
    range_g=10.0,
)

# ADXL355 datasheet (Rev. D): noise density 22.5 ug/sqrt(Hz) at +-2 g, zero-g
# offset +-25 mg, sensitivity tolerance about +-1 %; drifts are slow.
ADXL355 = AccelProfile(
    name="adxl355",
    vrw_mps_sqrt_s=22.5e-6 * G0_MPS2,
    bias0_mps2=10.0 * MG_MPS2, sigma_bias_mps2=0.5 * MG_MPS2, tau_bias_s=600.0,
    scale0=2000e-6, sigma_scale=500e-6, tau_scale_s=3600.0,
    range_g=2.0,
)

# ADXL345 datasheet (Rev. G): about 1.1 LSB rms noise at 100 Hz with 3.9 mg/LSB
# (about 0.6 mg/sqrt(Hz)), zero-g offset +-150 mg on z, sensitivity +-10 %.
ADXL345 = AccelProfile(
    name="adxl345",
    vrw_mps_sqrt_s=0.6e-3 * G0_MPS2,
    bias0_mps2=40.0 * MG_MPS2, sigma_bias_mps2=2.0 * MG_MPS2, tau_bias_s=600.0,
    scale0=0.02, sigma_scale=2e-3, tau_scale_s=3600.0,
    range_g=16.0,
)

# The same Table 1 read the other way: 12 mg and 4000 ppm as constant turn-on
# errors, with slow Gauss-Markov wander (1 mg, 400 ppm) on the same time constants.
CROSSBOW_TURN_ON = AccelProfile(
    name="crossbow-imu400cc-turn-on",
    vrw_mps_sqrt_s=vrw_from_m_s_sqrt_h(0.5),
    bias0_mps2=0.0, sigma_bias_mps2=1.0 * MG_MPS2, tau_bias_s=200.0,
    scale0=0.0, sigma_scale=400e-6, tau_scale_s=1000.0,
    range_g=10.0, bias_on_mps2=12.0 * MG_MPS2, scale_on=4000e-6,
)

PROFILES = {p.name: p for p in (CROSSBOW_IMU400CC, CROSSBOW_TURN_ON, ADXL355, ADXL345)}


def gauss_markov(t_s: np.ndarray, x0: float, sigma: float, tau_s: float,
                 rng: np.random.Generator) -> np.ndarray:
    """First-order Gauss-Markov samples at (possibly irregular) times, exact discretisation.

    x_{k+1} = x_k e^{-dt/tau} + sigma sqrt(1 - e^{-2 dt/tau}) w_k.
    """
    t_s = np.asarray(t_s, dtype=float)
    out = np.empty_like(t_s)
    if len(t_s) == 0:
        return out
    dt = np.diff(t_s)
    phi = np.exp(-dt / tau_s)
    drive = sigma * np.sqrt(1.0 - phi * phi) * rng.standard_normal(len(dt))
    out[0] = x0
    # A scalar recursion; scipy.signal.lfilter cannot take time-varying phi.
    x = x0
    for k in range(len(dt)):
        x = x * phi[k] + drive[k]
        out[k + 1] = x
    return out


def accel_raw(t_s: np.ndarray, accel_mps2: np.ndarray, profile: AccelProfile, odr_hz: float,
              rng: np.random.Generator, gravity_mps2: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw vertical specific force for the true kinematic acceleration.

    Returns (a_raw_mps2, bias_mps2, scale) at each time.
    """
    b = profile.bias_on_mps2 + gauss_markov(t_s, profile.bias0_mps2, profile.sigma_bias_mps2,
                                            profile.tau_bias_s, rng)
    f = profile.scale_on + gauss_markov(t_s, profile.scale0, profile.sigma_scale, profile.tau_scale_s, rng)
    noise = profile.noise_sigma_mps2(odr_hz) * rng.standard_normal(len(t_s))
    raw = (1.0 + f) * (np.asarray(accel_mps2) + gravity_mps2) + b + noise
    return raw, b, f
