"""One call from two streams to the fused series, its split and its modes:
what ``midspan fuse`` and the benchmark run.

Modes come from the operational modal analysis of each channel
(``fusion.oma``: SSI-cov picked against the spectrum's noise floor), with
damping and uncertainties; a channel too short for it has no modes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .batch import fuse_offline
from .config import FusionConfig
from .errors import FusionError
from .identify import NoiseIdentification, identify
from .model import SensorModel
from .multipath import split_long_period
from .online import fuse_online
from .series import FusedSeries, Innovations
from .oma import identify_modes
from .spectrum import Mode, resample_uniform


@dataclass
class PipelineResult:
    series: FusedSeries  # the requested stream (offline smoothed, or the live stream)
    causal: FusedSeries
    long_period_m: np.ndarray
    dynamic_m: np.ndarray
    modes: dict[str, list[Mode]]  # "gnss", "accel", "fused"
    innovations: Innovations
    counters: dict
    gravity_mps2: float
    identification: NoiseIdentification | None = None  # the noise model identified from the record

    def report(self) -> dict:
        s = self.series
        inn = self.innovations.summary()
        return {
            "frequencies_hz": {k: sorted(round(m.freq_hz, 4) for m in v) for k, v in self.modes.items()},
            "modes": {k: [mode_dict(m) for m in v] for k, v in self.modes.items()},
            "bias_mps2": float(np.median(s.bias_mps2)),
            "scale_ppm": float(np.median(s.scale) * 1e6),
            "gravity_mps2": self.gravity_mps2,
            "gated_epochs": int(self.counters.get("gated_epochs", 0)),
            "rejected_epochs": int(self.counters.get("rejected_epochs", 0)),
            "resyncs": int(self.counters.get("resyncs", 0)),
            "late_epochs": int(self.counters.get("late_epochs", 0)),
            "adapted_epochs": int(self.counters.get("adapted_epochs", 0)),
            "consistent_accepts": int(self.counters.get("consistent_accepts", 0)),
            "clipped_samples": int(self.counters.get("clipped_samples", 0)),
            "innovations": inn,
            "predicted_rms_m": float(np.sqrt(np.mean(s.sigma_m ** 2))) if len(s) else None,
            "samples": int(len(s)),
            "noise_identified": None if self.identification is None else self.identification.report(),
        }


def _num(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def mode_dict(m: Mode) -> dict:
    """One mode for the JSON report (NaN, where a value is not identified, becomes null)."""
    return {"freq_hz": m.freq_hz, "freq_std_hz": _num(m.freq_std_hz), "damping_ratio": _num(m.damping_ratio),
            "damping_std": _num(m.damping_std), "damping_floor": _num(m.damping_floor),
            "amplitude": m.amplitude, "snr_db": m.snr_db}


def channel_modes(x, fs_hz, cfg) -> list[Mode]:
    """The modes of one uniformly sampled channel; none if it is too short to identify."""
    try:
        return identify_modes(x, fs_hz, cfg.oma_settings())
    except FusionError:
        return []


def accel_modes(t_s, accel_mps2, gravity_mps2, cfg) -> list[Mode]:
    a, fs = resample_uniform(t_s, np.asarray(accel_mps2) - gravity_mps2)
    return channel_modes(a, fs, cfg)


def gnss_modes(t_s, height_m, var_m2, cfg) -> list[Mode]:
    ok = np.isfinite(var_m2)
    if ok.sum() < 16:
        return []
    h, fs = resample_uniform(np.asarray(t_s)[ok], np.asarray(height_m)[ok])
    return channel_modes(h, fs, cfg)


def run(t_accel_s, accel_mps2, t_gnss_s, height_m, quality=None, sigma_m=None,
        mode: str = "offline", cfg: FusionConfig | None = None, *, identify_noise: bool = False,
        prior: SensorModel | None = None) -> PipelineResult:
    """``identify_noise``: first identify the noise model from the record itself
    (``fusion.identify``, ``prior`` the sensor profile's model or None) and fuse with it."""
    cfg = cfg or FusionConfig()
    ident = None
    if identify_noise:
        try:
            ident = identify(t_accel_s, accel_mps2, t_gnss_s, height_m, quality, sigma_m, cfg, prior=prior)
        except FusionError:
            raise
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            # scipy's refusals (non-finite residuals, a singular fit) on a record no model fits
            raise FusionError(f"the noise model cannot be identified from this record ({exc}); "
                              "fuse it with a named profile and no identification") from exc
        cfg = ident.config(cfg)
    if mode == "offline":
        r = fuse_offline(t_accel_s, accel_mps2, t_gnss_s, height_m, quality, sigma_m, cfg)
        series, causal, inn, counters, g = r.series, r.causal, r.innovations, r.counters, r.gravity_mps2
    elif mode == "online":
        series, causal, inn, counters, g = fuse_online(t_accel_s, accel_mps2, t_gnss_s, height_m,
                                                       quality, sigma_m, cfg)
    else:
        raise ValueError(f"mode must be 'offline' or 'online', not {mode!r}")
    fs = 1.0 / float(np.median(np.diff(series.time_s)))
    long, dyn = split_long_period(series.height_m, fs, cfg.multipath_cutoff_hz)
    var = cfg.noise.variance_m2(quality, sigma_m, len(t_gnss_s))
    modes = {
        "gnss": gnss_modes(t_gnss_s, height_m, var, cfg),
        "accel": accel_modes(t_accel_s, accel_mps2, g, cfg),
        # on the fused height itself: the split would shape its error spectrum into a hump above the cutoff
        "fused": channel_modes(series.height_m, fs, cfg),
    }
    return PipelineResult(series, causal, long, dyn, modes, inn, counters, g, ident)
