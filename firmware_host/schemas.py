"""The recorded topics: their schemas (written into every MCAP file) and the
functions that turn the pipeline's values into message payloads.

Two encodings, each chosen by what the measurement of the appliance's own
recording shows (``benchmarks/recorder_storage.py``, ``docs/storage.md``):

* the sample streams (``/imu/accel``, ``/fusion/state``, ``/sim/truth``,
  ``/imu/drdy``, ``/imu/raw``; 125 Hz-1 kHz) and the receiver's bytes
  (``/gnss/raw``) are protobuf, their schemas and the reasons for each
  field's type in ``firmware_host.sample_schemas``;
* the rest is JSON with the schema in the file (schema encoding
  ``jsonschema``, message encoding ``json``), described here in ``TOPICS``:
  one value per field per message (``/health``, ``/fusion/modes``, ...),
  each field directly a time series in Foxglove, and a field can be added
  without a schema change. ``/gnss/fix`` was JSON until storage14,
  ``/timesync/state`` and ``/pps`` until storage15 (their JSON schemas stay
  here for those files): since then protobuf sample streams.

Either way Foxglove and any MCAP reader decode a message from the file
alone, and field names carry their unit and timebase. The sample streams
are equal-length arrays per message (``/imu/accel``: consecutive FIFO reads,
up to 0.1 s; ``/fusion/state`` and ``/sim/truth``: one message per run of
samples the live smoother publishes, ~10 a second): this keeps the MCAP
per-message overhead (record header + 16-byte index entry, and the writer's
per-message CPU) off every sample. The builders below return the same dict
for both encodings; ``firmware_host.mcap_read`` gives that dict back from
either, and ``firmware_host.mcap_read.rows`` turns it into per-sample rows.

The raw channels (``/imu/raw``, ``/gnss/raw``, ``/pps``, ``/imu/drdy``) are
lossless: the register counts as integers, the receiver bytes as read, the
edges with their kernel sequence numbers, so ``midspan replay`` can re-run
time sync and fusion from them.

Derived floats are rounded to a stated resolution far below the sensor noise:
a 17-digit repr of noise compresses badly and tells nothing. The sample
streams' steps (powers of two, then float32) are stated and argued once, in
``sample_schemas.STREAMS``; the JSON topics' decimals in ``_RES`` here.
"""
from __future__ import annotations

import base64
import json
import math
import operator
from typing import Any, Mapping, Sequence

import numpy as np
import orjson

from drivers.accel import regmap
from fusion.model import G0_MPS2

from . import payload_kernels, sample_schemas

FIX_TYPES = ("none", "single", "dgps", "rtk_float", "rtk_fixed")

# Decimal places of the JSON topics' lengths (/gnss/fix heights and sigmas):
# GNSS height noise is mm, 1 um is 1000x finer.
_RES = {"m": 6}


def _num(desc: str, unit: str | None = None, *, integer: bool = False,
         nullable: bool = False) -> dict:
    typ: Any = "integer" if integer else "number"
    if nullable:
        typ = [typ, "null"]
    d = {"type": typ, "description": desc + (f" [{unit}]" if unit else "")}
    return d


def _arr(item: dict, desc: str) -> dict:
    return {"type": "array", "items": item, "description": desc}


_T_GPS = _num("GPS time since 1980-01-06 00:00:00, no leap seconds", "ns", integer=True)

# topic -> (schema name, title, properties, required). Properties are the
# JSON-schema fragments; "additionalProperties" is allowed so a stage may add
# diagnostic fields without a schema change.
TOPICS: dict[str, tuple[str, str, dict, tuple[str, ...]]] = {
    "/gnss/fix": (
        "midspan.gnss.Fix", "Navigation solution of the receiver",
        {
            "t_gps_ns": _T_GPS,
            "t_mono_ns": _num("host CLOCK_MONOTONIC of the read that completed the fix", "ns", integer=True),
            "fix_type": {"type": "string", "enum": list(FIX_TYPES), "description": "solution type"},
            "fix_quality": _num("fix type as the NMEA GGA quality code (plottable)", integer=True),
            "height_m": _num("ellipsoidal height of the antenna phase centre", "m"),
            "sigma_v_m": _num("receiver's vertical 1-sigma", "m", nullable=True),
            "height_msl_m": _num("height above mean sea level", "m", nullable=True),
            "lat_deg": _num("latitude", "deg", nullable=True),
            "lon_deg": _num("longitude", "deg", nullable=True),
            "sigma_h_m": _num("receiver's horizontal 1-sigma", "m", nullable=True),
            "num_sats": _num("satellites used", integer=True, nullable=True),
            "correction_age_s": _num("age of RTK/DGPS corrections", "s", nullable=True),
            "source": {"type": "string", "description": "messages the fix was built from"},
        },
        ("t_gps_ns", "fix_type", "height_m", "sigma_v_m"),
    ),
    "/pps": (
        "midspan.pps.Edge", "One PPS edge as libgpiod reported it (lossless)",
        {
            "t_mono_ns": _num("kernel timestamp of the edge", "ns", integer=True),
            "t_gps_ns": _num("GPS time of the pulse, once time sync knows it", "ns", integer=True, nullable=True),
            "line_offset": _num("GPIO line offset", integer=True),
            "global_seqno": _num("sequence number across the request", integer=True),
            "line_seqno": _num("sequence number on this line; a jump means lost events", integer=True),
            "rising": {"type": "boolean", "description": "rising edge"},
        },
        ("t_mono_ns", "line_seqno"),
    ),
    "/timesync/state": (
        "midspan.timesync.State", "Host-clock to GPS-time model",
        {
            "t_gps_ns": _T_GPS,
            "locked": {"type": "boolean", "description": "PPS lock"},
            "offset_ns": _num("GPS minus host monotonic", "ns", integer=True, nullable=True),
            "drift_ppm": _num("host clock rate error", "ppm", nullable=True),
            "sigma_ns": _num("1-sigma uncertainty of a mapped time", "ns", nullable=True),
            "odr_measured_hz": _num("measured accelerometer sample rate", "Hz", nullable=True),
            "leap_s": _num("GPS - UTC", "s", integer=True, nullable=True),
        },
        ("t_gps_ns",),
    ),
    "/fusion/modes": (
        "midspan.fusion.Modes", "Vibration modes found in the last spectrum window",
        {
            "t_gps_ns": _T_GPS,
            "window_s": _num("length of the analysed window", "s"),
            "freq_hz": _arr(_num("frequency"), "mode frequencies [Hz]"),
            "amplitude_m": _arr(_num("amplitude"), "mode displacement amplitudes [m]"),
            "damping": _arr(_num("damping ratio", nullable=True), "damping ratios [1]"),
            # 1-sigma uncertainties and the fusion.mode_track track of each mode (terse: every file holds the schemas)
            "freq_std_hz": _arr(_num("sd", nullable=True), "1-sigma [Hz]"),
            "damping_std": _arr(_num("sd", nullable=True), "1-sigma [1]"),
            "track_id": _arr(_num("id", integer=True, nullable=True), "mode track"),
            "mode1_hz": _num("first mode frequency (plottable)", "Hz", nullable=True),
        },
        ("t_gps_ns", "freq_hz"),
    ),
    "/fusion/noise": (
        "midspan.fusion.Noise", "Noise model re-identified from the newest fused input and applied to the live fuser",
        {
            "t_gps_ns": _T_GPS,
            "window_s": _num("length of fused input the model was identified from", "s"),
            "parameters": {"type": "object", "description": "per parameter (vrw_mps_sqrt_s, sigma_bias_mps2, "
                           "tau_bias_s, sigma_scale, tau_scale_s, gnss_factor_q<GGA quality>): {value, sd_log "
                           "(sd of log value), identified (false: the prior's), start, prior}",
                           "additionalProperties": {"type": "object"}},
            "vrw_mps_sqrt_s": _num("accelerometer white noise applied (velocity random walk)", "m/s/sqrt(s)"),
            "sigma_bias_mps2": _num("bias Gauss-Markov sigma applied", "m/s^2"),
            "tau_bias_s": _num("bias Gauss-Markov correlation time applied", "s"),
            "gnss_sigma_factor": {"type": "object", "description": "factor on the GNSS sigma per GGA quality",
                                  "additionalProperties": {"type": "number"}},
            "epochs": _num("GNSS epochs in the likelihood", integer=True),
            "evaluations": _num("forward passes spent", integer=True),
            "converged": {"type": "boolean", "description": "the optimiser reported convergence"},
        },
        ("t_gps_ns", "window_s", "parameters", "vrw_mps_sqrt_s", "gnss_sigma_factor"),
    ),
    "/health": (
        "midspan.Health", "Health of the appliance and each device",
        {
            "t_gps_ns": _T_GPS,
            "state": {"type": "string", "enum": ["ok", "degraded", "failed"], "description": "worst device state"},
            "devices": {"type": "object", "description": "per device: {state, reason, ...}",
                        "additionalProperties": {"type": "object"}},
            "dropped_samples": _num("samples lost since start", integer=True, nullable=True),
            "recorder_dropped": _num("messages the recorder could not write", integer=True, nullable=True),
            "clipped_samples": {"type": "integer"},  # samples at full scale since start
            "datum": {"type": "object"},  # docs/datum.md (each file carries every schema: kept short)
            "height_source": {"enum": ["none", "gnss", "fused"]},
        },
        ("t_gps_ns", "state"),
    ),
}


def json_schema(topic: str) -> dict:
    """The JSON schema (draft 2020-12) of a topic's messages."""
    _name, title, props, required = TOPICS[topic]
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": props,
        "required": list(required),
        "additionalProperties": True,
    }


def schema_name(topic: str) -> str:
    return TOPICS[topic][0]


def required_fields(topic: str) -> frozenset[str]:
    return frozenset(TOPICS[topic][3])


def _r(x: float | None, digits: int) -> float | None:
    if x is None:
        return None
    x = float(x)
    return round(x, digits) if math.isfinite(x) else None


def round_decimal(x: Any, digits: int) -> np.ndarray:
    """``_r`` of each value at once (float64; None and non-finite values NaN): bit for bit
    Python's ``round(v, digits)``, the double nearest the decimal rounding of v's exact value.

    ``rint(v * 10**digits) / 10**digits`` is that double (the division of two exact integers
    is correctly rounded) wherever the product's own rounding error cannot have moved it
    across a half; the few values that close to a half (and any past 2**52) are rounded by
    Python. ``np.round`` alone differs from ``round`` in the last bit now and then."""
    x = np.array(x, dtype=np.float64)  # None -> NaN
    if not 0 <= digits <= 22:
        raise ValueError(f"round_decimal: digits must be 0..22 (10**digits exact), got {digits}")
    scale = 10.0 ** digits
    with np.errstate(over="ignore", invalid="ignore"):
        p = x * scale
        out = np.rint(p) / scale
        doubt = ~((np.abs(p - np.floor(p) - 0.5) > 4 * np.spacing(np.abs(p))) & (np.abs(p) < 2.0 ** 52))
    for i in np.flatnonzero(doubt):
        v = float(x.flat[i])
        out.flat[i] = round(v, digits) if math.isfinite(v) else math.nan
    return out


# ---------------------------------------------------------------- payloads

def imu_raw(batch: Any, in_seq: int | None = None) -> dict:
    """``/imu/raw`` from a ``drivers.types.AccelBatch`` (lossless).

    ``in_seq``: the order in which the processor took its raw inputs, so
    that replay repeats it (likewise for ``/gnss/raw``, ``/pps``, ``/imu/drdy``).
    """
    counts = np.asarray(batch.counts)
    out = {
        "t_mono_start_ns": int(batch.t_mono_start_ns),
        "t_mono_ns": int(batch.t_mono_ns),
        "t_mono_count_ns": None if getattr(batch, "t_mono_count_ns", None) is None else int(batch.t_mono_count_ns),
        "overrun": bool(batch.overrun),
        "part": str(batch.part),
        "odr_hz": float(batch.odr_hz),
        "n": int(len(counts)),
        # one array per axis (each a series in Foxglove, and zstd sees like next to like)
        "counts_x": counts[:, 0].tolist(), "counts_y": counts[:, 1].tolist(),
        "counts_z": counts[:, 2].tolist(),
        "dropped_sets": int(getattr(batch, "dropped_sets", 0)),
        "temperature_c": _r(getattr(batch, "temperature_c", None), 3),
    }
    if in_seq is not None:
        out["in_seq"] = int(in_seq)
    return out


def imu_raw_counts(payload: Mapping) -> np.ndarray:
    """The (n, 3) int32 counts back from an ``/imu/raw`` payload (per-axis arrays,
    or the (n, 3) ``counts`` of recordings made before the protobuf encoding)."""
    if "counts" in payload:
        return np.asarray(payload["counts"], dtype=np.int32).reshape(-1, 3)
    # one conversion of the three lists, then C order (a third of np.stack's cost on a read's dozen)
    return np.array((payload["counts_x"], payload["counts_y"], payload["counts_z"]), dtype=np.int32).T.copy()


def gnss_raw(t_mono_ns: int, data: bytes, source: str = "gnss", in_seq: int | None = None) -> dict:
    """``/gnss/raw`` (or any raw byte stream): the bytes as read."""
    out = {"t_mono_ns": int(t_mono_ns), "source": source, "n_bytes": len(data), "data": bytes(data)}
    if in_seq is not None:
        out["in_seq"] = int(in_seq)
    return out


def imu_drdy(t_mono_ns: Any, in_seq: int) -> dict:
    """``/imu/drdy``: the DRDY edges of one poll (at least one), host monotonic ns
    (lossless): the first edge and the step to each next one."""
    t = np.asarray(t_mono_ns, dtype=np.int64).reshape(-1).tolist()
    if not t:
        raise ValueError("imu_drdy: no edges (a poll without edges is not recorded)")
    # plain ints: a poll holds a handful of edges, ~60 polls a second at 1 kHz,
    # where np.diff's own overhead would cost more than the subtraction
    return {"t_mono_first_ns": t[0], "dt_ns": [0, *map(operator.sub, t[1:], t[:-1])], "in_seq": int(in_seq)}


def drdy_times(payload: Mapping) -> np.ndarray:
    """The DRDY edges (host monotonic ns, int64) back from an ``/imu/drdy`` payload:
    first edge plus steps, or the ``t_mono_ns`` of recordings made before."""
    if "t_mono_ns" in payload:
        return np.asarray(payload["t_mono_ns"], dtype=np.int64)
    return int(payload["t_mono_first_ns"]) + np.cumsum(np.asarray(payload["dt_ns"], dtype=np.int64))


def raw_bytes_data(payload: Mapping) -> bytes:
    """The bytes back from a ``/gnss/raw`` payload (checks the length): ``data``, or
    the base64 ``data_b64`` of recordings made before the protobuf encoding."""
    data = payload.get("data")
    if data is None:
        data = base64.b64decode(payload["data_b64"], validate=True)
    if "n_bytes" in payload and len(data) != payload["n_bytes"]:
        raise ValueError(f"raw bytes: n_bytes says {payload['n_bytes']}, data has {len(data)}")
    return data


_GGA = {"none": 0, "single": 1, "dgps": 2, "rtk_float": 5, "rtk_fixed": 4}


def gnss_fix(fix: Any) -> dict:
    """``/gnss/fix`` from a ``drivers.types.GnssFix``."""
    ft = getattr(fix.fix_type, "value", fix.fix_type)
    if ft not in _GGA:
        raise ValueError(f"gnss_fix: fix_type {ft!r} is not one of {', '.join(FIX_TYPES)}")
    return {
        "t_gps_ns": int(fix.t_gps_ns), "t_mono_ns": int(fix.t_mono_ns),
        "fix_type": ft, "fix_quality": _GGA[ft],
        "height_m": _r(fix.height_m, _RES["m"]), "sigma_v_m": _r(fix.sigma_v_m, _RES["m"]),
        "height_msl_m": _r(fix.height_msl_m, _RES["m"]),
        "lat_deg": _r(fix.lat_deg, 10), "lon_deg": _r(fix.lon_deg, 10),
        "sigma_h_m": _r(fix.sigma_h_m, _RES["m"]), "num_sats": fix.num_sats,
        "correction_age_s": _r(fix.correction_age_s, 3), "source": fix.source,
    }


def gnss_fix_columns(fixes: Sequence[Any]) -> dict[str, Any]:
    """``/gnss/fix`` of consecutive ``drivers.types.GnssFix`` at once, as columns (one value per
    fix; NaN where ``gnss_fix`` gives None to a float) for ``Recorder.write_samples``: the values
    ``gnss_fix`` gives each fix, rounded alike (``round_decimal``), in numpy arrays."""
    ft = [getattr(f.fix_type, "value", f.fix_type) for f in fixes]
    for x in set(ft) - _GGA.keys():
        raise ValueError(f"gnss_fix: fix_type {x!r} is not one of {', '.join(FIX_TYPES)}")

    def col(name: str) -> np.ndarray:
        return np.array([getattr(f, name) for f in fixes], dtype=np.float64)  # None -> NaN

    m = _RES["m"]
    return {
        "t_gps_ns": np.array([int(f.t_gps_ns) for f in fixes], dtype=np.int64),
        "t_mono_ns": np.array([int(f.t_mono_ns) for f in fixes], dtype=np.int64),
        "fix_type": ft, "fix_quality": np.array([_GGA[x] for x in ft], dtype=np.int64),
        "height_m": round_decimal(col("height_m"), m), "sigma_v_m": round_decimal(col("sigma_v_m"), m),
        "height_msl_m": round_decimal(col("height_msl_m"), m),
        "lat_deg": round_decimal(col("lat_deg"), 10), "lon_deg": round_decimal(col("lon_deg"), 10),
        "sigma_h_m": round_decimal(col("sigma_h_m"), m), "num_sats": col("num_sats"),
        "correction_age_s": round_decimal(col("correction_age_s"), 3), "source": [f.source for f in fixes],
    }


def pps(edge: Any, t_gps_ns: int | None = None, *, accepted: bool | None = None,
        in_seq: int | None = None) -> dict:
    """``/pps`` from a ``drivers.types.Edge`` (and its GPS time if known; whether the clock took it)."""
    out = {"t_mono_ns": int(edge.t_mono_ns), "t_gps_ns": None if t_gps_ns is None else int(t_gps_ns),
           "line_offset": int(edge.line_offset), "global_seqno": int(edge.global_seqno),
           "line_seqno": int(edge.line_seqno), "rising": bool(edge.rising)}
    if accepted is not None:
        out["accepted"] = bool(accepted)
    if in_seq is not None:
        out["in_seq"] = int(in_seq)
    return out


def timesync_state(t_gps_ns: int, status: Any, sample_status: Any, *, offset_ns: int | None,
                   sigma_ns: float | None, drift_ppm: float | None, leap_s: int) -> dict:
    """``/timesync/state`` from the PPS clock's and the sample clock's status."""
    state = status.state.value
    return {"t_gps_ns": int(t_gps_ns), "locked": state == "locked", "state": state,
            "offset_ns": offset_ns, "drift_ppm": drift_ppm, "sigma_ns": sigma_ns,
            "odr_measured_hz": sample_status.rate_mono_hz, "leap_s": leap_s,
            "sample_sigma_ns": sample_status.sigma_ns, "gap_samples": sample_status.gap_samples,
            "phase_source": sample_status.phase_source.value}


def fusion_modes(t_gps_ns: int, window_s: float, modes: Sequence[Any],
                 track_ids: Sequence[int | None] | None = None) -> dict:
    """``/fusion/modes`` from the modes found (``fusion.spectrum.Mode``) in a window of ``window_s``,
    with the track each went to (``fusion.mode_track``) if they are tracked."""
    def num(x: float) -> float | None:
        return float(x) if math.isfinite(x) else None

    out = {"t_gps_ns": int(t_gps_ns), "window_s": window_s,
           "freq_hz": [m.freq_hz for m in modes],
           "amplitude_m": [m.amplitude for m in modes],
           "snr_db": [m.snr_db for m in modes],
           "damping": [num(m.damping_ratio) for m in modes],
           "freq_std_hz": [num(m.freq_std_hz) for m in modes],
           "damping_std": [num(m.damping_std) for m in modes],
           "mode1_hz": modes[0].freq_hz if modes else None}
    if track_ids is not None:
        if len(track_ids) != len(modes):
            raise ValueError(f"/fusion/modes: {len(track_ids)} track ids for {len(modes)} modes")
        out["track_id"] = [None if i is None else int(i) for i in track_ids]
    return out


def fusion_noise(t_gps_ns: int, window_s: float, ident: Any) -> dict:
    """``/fusion/noise`` from a ``fusion.identify.NoiseIdentification``."""
    rep = ident.report()
    s = ident.sensor
    return {"t_gps_ns": int(t_gps_ns), "window_s": float(window_s), "parameters": rep["parameters"],
            "vrw_mps_sqrt_s": s.vrw_mps_sqrt_s, "sigma_bias_mps2": s.sigma_bias_mps2, "tau_bias_s": s.tau_bias_s,
            "gnss_sigma_factor": {str(q): f for q, f in ident.noise.sigma_factor_by_quality},
            "epochs": rep["epochs"], "evaluations": rep["evaluations"], "converged": rep["converged"]}


def health(t_gps_ns: int, state: str, devices: Mapping[str, Mapping], *, dropped_samples: int,
           recorder_dropped: int | None, alarms: Mapping, datum: Mapping | None = None,
           height_source: str | None = None, clipped_samples: int = 0) -> dict:
    """``/health``: the worst state, each device's entry, the losses, the samples at
    full scale, the alarms, the datum."""
    out = {"t_gps_ns": int(t_gps_ns), "state": state, "devices": dict(devices),
           "dropped_samples": int(dropped_samples),
           "recorder_dropped": None if recorder_dropped is None else int(recorder_dropped),
           "clipped_samples": int(clipped_samples),
           "alarms": alarms}
    if datum is not None:
        out["datum"] = dict(datum)
    if height_source is not None:
        out["height_source"] = height_source
    return out


class RunPayload(dict):
    """A sample stream's payload as ``_samples`` builds it: every per-sample field already a
    list of plain numbers (or None), every other field a scalar, so ``sample_schemas.as_run``
    would give it back unchanged; the recorder then takes it as it is (two runs ~10 times a
    second, each ~15 fields checked and copied for nothing)."""


# Per (topic, fields): the rounding multipliers of the fields and which have no step (_samples)
_STEPS: dict[tuple, tuple[np.ndarray, np.ndarray, bool]] = {}


def _steps_of(topic: str, names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray, bool]:
    got = _STEPS.get((topic, names))
    if got is None:
        per_unit = sample_schemas.steps_per_unit(topic)
        keep = np.array([per_unit.get(k) is None for k in names])
        got = _STEPS[(topic, names)] = (np.array([per_unit.get(k) or 1.0 for k in names])[:, None], keep,
                                        bool(keep.any()))
    return got


# A run of at most this many values (samples x fields) is rounded on Python floats: numpy's
# fixed cost per call is most of a short run's (12-13 samples of 4 fields at 125 Hz, ~10 runs
# a second); a longer one (1 kHz) in one go with numpy. Both give the same values (tests).
# Measured alone: 4 fields of 12 samples 41 us on floats against 62 with numpy; even at ~24
# samples; of 32, 75 against 48.
_PY_ROUND_MAX = 64


def _column(k: str, v: Any, n: int) -> np.ndarray:
    """One field of a run as n float64 values (a scalar stands for all of them)."""
    a = np.asarray(v, dtype=np.float64)
    if a.ndim == 0:
        return np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(f"{k}: {a.shape[0] if a.ndim == 1 else a.shape} values for {n} sample times")
    return a


def _rounded(values: list[float], step: float | None) -> list[float | None]:
    """What the array path makes of one field: ``np.rint(x * step) / step`` (half to even,
    a zero keeping the sign of what was rounded), ``x`` itself without a step; None for NaN
    and infinities (also a product past float range)."""
    isfinite = math.isfinite
    if step is None:
        return [x if isfinite(x) else None for x in values]
    out = []
    for x in values:
        y = x * step
        if not isfinite(y):
            out.append(None)
            continue
        r = round(y)  # an exact int: r / step is np.rint(y) / step, bar the sign of zero
        out.append(r / step if r else math.copysign(0.0, y))
    return out


def _once_value(x: float, step: float | None) -> float | None:
    """A slow state's one value a message: rounded to its step (per unit; None: as given),
    None where not finite."""
    return None if not math.isfinite(x) else (x if step is None else round(x * step) / step)


def _with_none(values: np.ndarray, finite: np.ndarray) -> list:
    """A column's values as a list, None where not ``finite`` (JSON's null: no value), in C."""
    row = values.astype(object)
    row[~finite] = None
    return row.tolist()


def _samples(topic: str, t_gps_ns: Any, fields: Sequence[tuple[str, Any]], extra: Mapping[str, Any]) -> dict:
    """Equal-length arrays for one run of samples: ``t_gps_ns`` and each field.

    Each float field is rounded to the step its line in
    ``sample_schemas.STREAMS`` states (the one home of those resolutions; a
    field without a step, or not in the table, is kept as given). A scalar
    value stands for the same value at every sample (so a scalar
    ``t_gps_ns`` makes a run of one). NaN and infinities become None.
    """
    t = np.atleast_1d(np.asarray(t_gps_ns, dtype=np.int64)).reshape(-1)
    n = len(t)
    items = list(fields)
    kept = {}
    for k, v in extra.items():
        if v is None or isinstance(v, (str, bool)):
            kept[k] = v
            continue
        items.append((k, v))
    # (a field kept as given may be a per-sample one, which as_run would make a list)
    out: dict = RunPayload() if not kept else {}
    out["t_gps_ns"] = t.tolist()
    out.update(kept)
    if not items:
        return out
    once = sample_schemas.per_message_fields(topic)
    if once:  # a slow state: one value per message, the run's last (what Modbus serves)
        per_unit = sample_schemas.steps_per_unit(topic)
        for k, v in [kv for kv in items if kv[0] in once]:
            a = np.asarray(v, dtype=np.float64).reshape(-1)
            if a.size not in (1, n):
                raise ValueError(f"{k}: {a.size} values for {n} sample times")
            out[k] = _once_value(float(a[-1]), per_unit.get(k))
        items = [kv for kv in items if kv[0] not in once]
        if not items:
            return out
    if n * len(items) <= _PY_ROUND_MAX:
        per_unit = sample_schemas.steps_per_unit(topic)
        for k, v in items:
            out[k] = _rounded(_column(k, v, n).tolist(), per_unit.get(k))
        return out
    cols = []
    for k, v in items:
        a = np.asarray(v, dtype=np.float64)
        if a.ndim == 0:
            a = np.full(n, float(a))
        elif a.shape != (n,):
            raise ValueError(f"{k}: {a.shape[0] if a.ndim == 1 else a.shape} values for {n} sample times")
        cols.append(a)
    # the fields checked, rounded and listed in one go (the streams carry ~100 samples
    # of up to eight fields per message, ~10 messages a second each at 1 kHz)
    mult, keep, any_kept = _steps_of(topic, tuple(k for k, _v in items))
    r = np.stack(cols)
    q = np.round(r * mult) / mult  # a power of two: exact, and exact where mult is 1
    if any_kept:
        q[keep] = r[keep]
    lists = q.tolist()
    finite = np.isfinite(q)
    for i in np.flatnonzero(~finite.all(axis=1)):  # a field with a gap
        lists[i] = _with_none(q[i], finite[i])
    for (k, _v), row in zip(items, lists):
        out[k] = row
    return out


# The unit /imu/accel's integers are in: the finest LSB of our parts (the ADXL355's at +-2 g,
# 1/256000 g), of which every part's LSB at every range is a whole number (drivers.accel.regmap,
# the scales' one home), so that one unit serves every file and a Plot's scale never changes.
_LSB_PER_G = (*regmap.ADXL355_LSB_PER_G.values(), regmap.ADXL345_FULL_RES_LSB_PER_G)
ACCEL_LSB_PER_G = max(_LSB_PER_G)
assert all(ACCEL_LSB_PER_G % n == 0 for n in _LSB_PER_G), "an LSB that is not a whole number of the unit"
ACCEL_LSB_MPS2 = G0_MPS2 / ACCEL_LSB_PER_G


def imu_accel(t_gps_ns: Sequence[int], accel_mps2: Any, clipped: Any = None) -> dict:
    """``/imu/accel`` from per-sample GPS times and (n, 3) specific force; ``clipped``
    (per sample, optional) marks samples at full scale, written as their indices.

    Specific force that is a whole number of ``ACCEL_LSB_MPS2`` (the counts times the part's
    scale, as the driver gives it) is written exactly, as ``accel_*_lsb`` with ``lsb_mps2``
    (storage14); any other as ``accel_*_mps2`` at its stated step. ``mcap_read`` gives ``accel_*_mps2`` either way.
    """
    a = np.asarray(accel_mps2, dtype=np.float64).reshape(-1, 3)
    counts = None
    if len(a):  # whole numbers of the unit, as the driver makes them (payload_kernels)
        by_axis, whole = payload_kernels.whole_lsbs(a, ACCEL_LSB_MPS2)
        counts = by_axis.tolist() if whole else None
    if counts is None:
        out = _samples("/imu/accel", t_gps_ns, (("accel_x_mps2", a[:, 0]), ("accel_y_mps2", a[:, 1]),
                                                ("accel_z_mps2", a[:, 2])), {})
    else:
        t = np.atleast_1d(np.asarray(t_gps_ns, dtype=np.int64)).reshape(-1)
        if len(t) != len(a):
            raise ValueError(f"/imu/accel: {len(a)} samples for {len(t)} sample times")
        out = RunPayload(t_gps_ns=t.tolist(), accel_x_lsb=counts[0], accel_y_lsb=counts[1],
                         accel_z_lsb=counts[2], lsb_mps2=ACCEL_LSB_MPS2)
    if clipped is not None and np.any(clipped):
        out["clipped_idx"] = np.flatnonzero(clipped).tolist()
    return out


def imu_accel_mps2(payload: Mapping) -> np.ndarray:
    """The (n, 3) specific force [m/s^2] back from an ``/imu/accel`` payload of either form."""
    if payload.get("lsb_mps2") is not None and "accel_x_lsb" in payload:
        return np.stack([np.asarray(payload[k], dtype=np.float64) for k in
                         ("accel_x_lsb", "accel_y_lsb", "accel_z_lsb")], axis=1) * payload["lsb_mps2"]
    return np.stack([np.asarray(payload[k], dtype=np.float64) for k in
                     ("accel_x_mps2", "accel_y_mps2", "accel_z_mps2")], axis=1).reshape(-1, 3)


def fusion_state(t_gps_ns: Any, height_m: Any, sigma_m: Any, dynamic_m: Any,
                 vel_mps: Any, bias_mps2: Any, scale: Any, **extra: Any) -> dict:
    """``/fusion/state`` for one run of fused samples (equal-length arrays).

    Extra fields are arrays (or scalars) of floats too, rounded to the step of
    their line in ``sample_schemas.STREAMS`` (where an added field is one
    line: the recorder refuses a field the table lacks); ``None`` and strings
    are kept as given.
    """
    fast = _fusion_state_run(t_gps_ns, height_m, sigma_m, dynamic_m, vel_mps, bias_mps2, scale, extra)
    if fast is not None:
        return fast
    datum_m = _datum_of(extra)
    if datum_m is not None:  # the long-period deflection is long_period_m - datum_m: the datum once
        extra = {k: v for k, v in extra.items() if k != "long_period_deflection_m"}
    from_height = _complementary(height_m, dynamic_m, extra.get("long_period_m"))
    if from_height:  # long_period_m is height_m - dynamic_m: not written (mcap_read gives it back),
        # but its value at the run's last sample is, to plot the slow part
        extra = {("long_period_last_m" if k == "long_period_m" else k): v for k, v in extra.items()}
    out = _samples("/fusion/state", t_gps_ns,
                   (("height_m", height_m), ("sigma_m", sigma_m), ("dynamic_m", dynamic_m),
                    ("vel_mps", vel_mps), ("bias_mps2", bias_mps2), ("scale", scale)), extra)
    if datum_m is not None:
        out["datum_m"] = datum_m
    if from_height:
        out["long_period_from_height"] = True
    return out


_STATE_ONCE = ("sigma_m", "bias_mps2", "scale")  # fusion_state's fields of one value a message, in its order
_STATE_COLUMNS = ("height_m", "dynamic_m", "vel_mps", "long_period_m", "long_period_deflection_m")
_F8, _I8 = np.dtype(np.float64), np.dtype(np.int64)
_STATE_MULT = np.array([sample_schemas.steps_per_unit("/fusion/state").get(k) or 0.0 for k in _STATE_COLUMNS])


def _fusion_state_run(t_gps_ns: Any, height_m: Any, sigma_m: Any, dynamic_m: Any, vel_mps: Any, bias_mps2: Any,
                      scale: Any, extra: Mapping[str, Any]) -> dict | None:
    """``fusion_state`` of the processor's run (float64 arrays of one length, and exactly
    ``long_period_m`` then ``long_period_deflection_m``), the same payload the generic path
    builds (the same keys in the same order, the same values), its array work in one compiled
    loop (``payload_kernels.run_columns``); None for any other call."""
    if tuple(extra) != ("long_period_m", "long_period_deflection_m") or type(t_gps_ns) is not np.ndarray:
        return None
    lp, lpd = extra["long_period_m"], extra["long_period_deflection_m"]
    n, shape = len(t_gps_ns), t_gps_ns.shape
    if not n or t_gps_ns.dtype != _I8 or len(shape) != 1:
        return None
    for c in (height_m, dynamic_m, vel_mps, lp, lpd, sigma_m, bias_mps2, scale):  # (a loop: all() costs 3x)
        if type(c) is not np.ndarray or c.dtype != _F8 or c.shape != shape:
            return None
    rows, bad, datum, datum_ok, comp = payload_kernels.run_columns(height_m, dynamic_m, vel_mps, lp, lpd,
                                                                   _STATE_MULT)
    out = RunPayload()
    out["t_gps_ns"] = t_gps_ns.tolist()
    per_unit = sample_schemas.steps_per_unit("/fusion/state")
    # the slow states: the run's last value, as _samples takes them (a zero rounded is +0.0 there)
    for k, v in zip(_STATE_ONCE + (("long_period_last_m",) if comp else ()), (sigma_m, bias_mps2, scale, lp)):
        out[k] = _once_value(float(v[-1]), per_unit.get(k))
    lists = rows.tolist()
    for i, k in enumerate(_STATE_COLUMNS):
        if (i == 3 and comp) or (i == 4 and datum_ok):
            continue  # derived from height_m - dynamic_m, or from the datum: not written
        out[k] = _with_none(rows[i], np.isfinite(rows[i])) if bad[i] else lists[i]
    if datum_ok:
        out["datum_m"] = float(datum)
    if comp:
        out["long_period_from_height"] = True
    return out


def _complementary(height_m: Any, dynamic_m: Any, long_period_m: Any) -> bool:
    """Whether ``long_period_m`` is ``height_m - dynamic_m`` at every sample (the splitter is
    complementary, fusion.multipath), to float64's own rounding; then it is not recorded."""
    if long_period_m is None:
        return False
    if _short_columns(height_m, dynamic_m, long_period_m):  # the same test on Python floats
        isfinite = math.isfinite
        return all(isfinite(c) and abs(a - b - c) <= 1e-9
                   for a, b, c in zip(height_m.tolist(), dynamic_m.tolist(), long_period_m.tolist()))
    try:
        h, d, lp = (np.asarray(x, dtype=np.float64) for x in (height_m, dynamic_m, long_period_m))
    except (TypeError, ValueError):  # None among the values: not derived
        return False
    if lp.ndim != 1 or h.shape != lp.shape or d.shape != lp.shape or not np.isfinite(lp).all():
        return False
    return bool(np.abs(h - d - lp).max() <= 1e-9)


def _short_columns(*cols: Any) -> bool:
    """Whether ``cols`` are float64 arrays of one shape (n,), 0 < n <= _PY_ROUND_MAX / 4 (the
    processor's runs at 125 Hz): then a test over them runs on Python floats, numpy costing
    more (measured: 8 us against 15 at 12 samples, even at ~20, 18 against 15 at 32)."""
    c0 = cols[0]
    if type(c0) is not np.ndarray or c0.ndim != 1 or not 0 < 4 * len(c0) <= _PY_ROUND_MAX:
        return False
    return all(type(c) is np.ndarray and c.dtype == np.float64 and c.shape == c0.shape for c in cols)


def _datum_of(extra: Mapping[str, Any]) -> float | None:
    """The datum a run's ``long_period_deflection_m`` is measured from, when it is
    ``long_period_m`` less one datum at every sample (as the processor makes it; storage14):
    then the message carries ``datum_m`` once instead of the deflection's array. None when
    there is no datum (NaN deflections), or the arrays are not so related (then both are kept)."""
    lpd, lp = extra.get("long_period_deflection_m"), extra.get("long_period_m")
    if lpd is None or lp is None or "datum_m" in extra:
        return None
    if _short_columns(lp, lpd):  # the same test on Python floats
        d = [a - b for a, b in zip(lp.tolist(), lpd.tolist())]
        datum = d[0]
        isfinite = math.isfinite
        return datum if all(isfinite(x) and abs(x - datum) <= 1e-9 for x in d) else None
    d = np.asarray(lp, dtype=np.float64) - np.asarray(lpd, dtype=np.float64)
    if d.ndim != 1 or not len(d) or not np.isfinite(d).all():
        return None
    datum = float(d[0])
    # the subtraction's own rounding (~1e-14 m at 100 m): far below the 2**-17 m step
    return datum if float(np.abs(d - datum).max()) <= 1e-9 else None


def sim_truth(t_gps_ns: Any, height_m: Any, **extra: Any) -> dict:
    """``/sim/truth`` for one run of samples (equal-length arrays, as ``fusion_state``)."""
    return _samples("/sim/truth", t_gps_ns, (("height_m", height_m),), extra)


_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False)
_ORJSON_OPTIONS = orjson.OPT_SERIALIZE_NUMPY


def encode(payload: Mapping) -> bytes:
    """Compact JSON; NaN and infinities (not JSON) become null, numpy values plain.

    orjson writes the same values as the standard encoder with compact
    separators (shortest round-trip floats, NaN as null; only the text of
    small numbers can differ, ``0.00009`` for ``9e-05``) at a tenth of its
    cost, which matters at thousands of numbers per data-second; what it
    refuses (bytes, enums, non-string keys, integers past 64 bits) takes the
    standard path.
    """
    try:
        return orjson.dumps(payload, option=_ORJSON_OPTIONS)
    except TypeError:  # orjson.JSONEncodeError is a TypeError
        return _ENCODER.encode(_plain(payload)).encode()


def _finite(x: Any) -> Any:
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


def _plain(x: Any) -> Any:
    """numpy scalars/arrays and enums to JSON types (slow path)."""
    if isinstance(x, np.ndarray):
        return _finite(x.tolist())
    if isinstance(x, np.generic):
        return _finite(x.item())
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if hasattr(x, "value") and isinstance(getattr(x, "value"), (str, int, float)):
        return x.value
    if isinstance(x, bytes):
        return base64.b64encode(x).decode("ascii")
    if isinstance(x, float):
        return _finite(x)
    return x
