"""``midspan inspect FILE... [--plot DIR] [--json]``: what a recording holds.

Duration, per-topic counts and rates, gaps, share of each fix type, PPS lock
share, time-sync statistics, bias and scale factor, and the paper's Table-2
comparison of the frequencies found in the GNSS-only, accelerometer-only and
fused series. Reads a file cut off mid-write up to the cut.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from collections import Counter

import numpy as np

from fusion.config import FusionConfig
from fusion.errors import FusionError
from fusion.pipeline import channel_modes, mode_dict
from fusion.spectrum import Mode, resample_uniform, welch_spectrum
from timesync.gpstime import NS_PER_S as NS

from ..errors import MidspanError
from ..mcap_read import FileReport, expand_paths, iter_messages, summarize
from . import args as kinds

TOPICS = ("/fusion/state", "/gnss/fix", "/imu/accel", "/timesync/state", "/health", "/sim/truth")


def add_parser(sub) -> None:
    p = sub.add_parser("inspect", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("files", nargs="+", metavar="FILE", type=kinds.mcap_input, help="MCAP files or folders")
    p.add_argument("--plot", metavar="DIR", type=kinds.output_dir, help="write PNG plots (time series, spectra) into DIR")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    # the range of the configuration key it stands for: below 1e-3 Hz the mode identifier's
    # high-pass cannot be built (numpy's LinAlgError at 1e-12 Hz)
    p.add_argument("--cutoff-hz", type=kinds.config_key("fusion.multipath_cutoff_hz"),
                   help="lowest mode frequency identified (default: the recording's own mode band)")
    p.set_defaults(func=main)


def collect(paths: list[str], reports: list[FileReport]) -> dict:
    fus = {k: [] for k in ("t", "height", "dynamic", "sigma", "bias", "scale")}
    fix_t, fix_h, fix_type = [], [], []
    acc_t, acc_xyz = [], []
    ts_locked, ts_sigma, ts_drift, ts_odr = [], [], [], []
    truth_t, truth_h = [], []
    health_states: Counter = Counter()
    dropped = 0
    for m in iter_messages(paths, topics=TOPICS, reports=reports):
        d = m.data
        if m.topic == "/fusion/state":
            n = len(d["t_gps_ns"])
            fus["t"].extend(d["t_gps_ns"])
            fus["height"].extend(d["height_m"])
            for key, field in (("dynamic", "dynamic_m"), ("sigma", "sigma_m"), ("bias", "bias_mps2"),
                               ("scale", "scale")):
                v = d.get(field)
                # a slow state is one value per message in newer files (storage2), an array in older
                fus[key].extend(v if isinstance(v, list) else [v] * n)
        elif m.topic == "/gnss/fix":
            fix_t.append(d["t_gps_ns"])
            fix_h.append(d["height_m"])
            fix_type.append(d["fix_type"])
        elif m.topic == "/imu/accel":
            acc_t.extend(d["t_gps_ns"])
            acc_xyz.extend(zip(d["accel_x_mps2"], d["accel_y_mps2"], d["accel_z_mps2"]))
        elif m.topic == "/timesync/state":
            ts_locked.append(bool(d.get("locked")))
            if d.get("sigma_ns") is not None:
                ts_sigma.append(d["sigma_ns"])
            if d.get("drift_ppm") is not None:
                ts_drift.append(d["drift_ppm"])
            if d.get("odr_measured_hz") is not None:
                ts_odr.append(d["odr_measured_hz"])
        elif m.topic == "/health":
            health_states[d.get("state", "?")] += 1
            dropped = max(dropped, int(d.get("dropped_samples") or 0))
        elif m.topic == "/sim/truth":
            truth_t.extend(d["t_gps_ns"])
            truth_h.extend(d["height_m"])
    f = lambda x: np.asarray([np.nan if v is None else v for v in x], dtype=float)  # noqa: E731
    return {
        "fus_t": np.asarray(fus["t"], dtype=np.int64), "fus_h": f(fus["height"]), "fus_dyn": f(fus["dynamic"]),
        "fus_sigma": f(fus["sigma"]), "fus_bias": f(fus["bias"]), "fus_scale": f(fus["scale"]),
        "fix_t": np.asarray(fix_t, dtype=np.int64), "fix_h": f(fix_h), "fix_type": fix_type,
        "acc_t": np.asarray(acc_t, dtype=np.int64), "acc": np.asarray(acc_xyz, dtype=float).reshape(-1, 3),
        "ts_locked": ts_locked, "ts_sigma": ts_sigma, "ts_drift": ts_drift, "ts_odr": ts_odr,
        "truth_t": np.asarray(truth_t, dtype=np.int64), "truth_h": f(truth_h),
        "health": dict(health_states), "dropped": dropped
    }


def gaps(t_ns: np.ndarray, factor: float = 1.5) -> dict:
    """Steps longer than ``factor`` x the nominal period (the median step between distinct
    times), the samples they miss, and the times that repeat (``duplicated``: two files of one
    span, or two boxes' files on one grid, given together)."""
    if len(t_ns) < 3:
        return {"count": 0, "missing_samples": 0, "longest_s": 0.0, "duplicated": 0}
    dt = np.diff(np.sort(t_ns))
    dup = int(np.count_nonzero(dt == 0))
    dt = dt[dt > 0]
    if len(dt) == 0:
        return {"count": 0, "missing_samples": 0, "longest_s": 0.0, "duplicated": dup}
    nominal = float(np.median(dt))
    big = dt > factor * nominal
    return {"count": int(big.sum()), "missing_samples": int(np.sum(np.rint(dt[big] / nominal) - 1)),
            "longest_s": float(dt.max() / NS) if big.any() else 0.0, "nominal_period_s": nominal / NS,
            "duplicated": dup}


def _modes(t_ns, x, cfg: FusionConfig) -> list[Mode]:
    """The modes of one recorded channel, by the identifier the box and ``fuse`` run."""
    ok = np.isfinite(x)
    if ok.sum() < 64:
        return []
    # in time order, each time once (files of one span given together repeat them: the
    # first file's sample is kept); resample_uniform needs increasing times
    t, first = np.unique(t_ns[ok], return_index=True)
    if len(t) < 64:
        return []
    try:
        xu, fs = resample_uniform((t - t[0]) * 1e-9, x[ok][first])
    except FusionError:
        return []
    return channel_modes(xu, fs, cfg)


def fusion_config(metadata: dict, cutoff_hz: float | None) -> FusionConfig:
    """The recording's own fusion settings (its mode band), the defaults for an older file;
    ``--cutoff-hz`` moves the band's lower edge."""
    cfg = FusionConfig()
    try:
        from .replay import settings_from_metadata

        cfg = settings_from_metadata(metadata).fusion
    except MidspanError:
        pass  # no recorded configuration: the defaults' band
    return cfg if cutoff_hz is None else dataclasses.replace(cfg, multipath_cutoff_hz=cutoff_hz)


def vertical(acc: np.ndarray) -> np.ndarray:
    if len(acc) == 0:
        return np.empty(0)
    up = acc[: min(len(acc), 1000)].mean(axis=0)
    return acc @ (up / np.linalg.norm(up))


def report(paths: list[str], cutoff_hz: float | None = None) -> tuple[dict, dict]:
    reports: list[FileReport] = []
    summ = summarize(paths)
    try:
        data = collect(paths, reports)
    except (KeyError, TypeError, ValueError) as exc:
        # a message whose payload lacks a field or has a wrong type (a damaged
        # chunk whose CRC still holds, or a foreign file): one line, no traceback
        raise MidspanError(f"{', '.join(paths)}: a message lacks a field or has a bad value "
                           f"({type(exc).__name__} {exc})") from None
    fixes = Counter(data["fix_type"])
    n_fix = max(1, sum(fixes.values()))
    fixed = np.array([ft == "rtk_fixed" for ft in data["fix_type"]], dtype=bool)
    out = {
        "files": [{"path": r.path, "complete": r.complete, "cut": r.error or None, "messages": r.messages}
                  for r in reports],
        "duration_s": summ.duration_s,
        "topics": {t: {"count": s.count, "rate_hz": round(s.rate_hz, 3), "missing": s.missing,
                       "missing_before": s.missing_before, **_sample_counts(t, data)}
                   for t, s in sorted(summ.topics.items())},
        "accel_gaps": gaps(data["acc_t"]),
        "fusion_gaps": gaps(data["fus_t"]),
        "dropped_samples": data["dropped"],
        "fix_type_share": {k: round(v / n_fix, 4) for k, v in sorted(fixes.items())},
        "pps_lock_share": round(float(np.mean(data["ts_locked"])), 4) if data["ts_locked"] else None,
        "timesync": {
            "sigma_ns_median": float(np.median(data["ts_sigma"])) if data["ts_sigma"] else None,
            "sigma_ns_max": float(np.max(data["ts_sigma"])) if data["ts_sigma"] else None,
            "drift_ppm_last": data["ts_drift"][-1] if data["ts_drift"] else None,
            "odr_measured_hz": float(np.median(data["ts_odr"])) if data["ts_odr"] else None},
        "bias_mps2": float(np.nanmedian(data["fus_bias"])) if len(data["fus_bias"]) else None,
        "scale_ppm": float((np.nanmedian(data["fus_scale"]) - 1.0) * 1e6) if len(data["fus_scale"]) else None,
        "health": data["health"],
        "metadata": summ.metadata,
    }
    fixed_t, fixed_h = data["fix_t"][fixed], data["fix_h"][fixed]
    acc_v = vertical(data["acc"])
    cfg = fusion_config(summ.metadata, cutoff_hz)
    # the fused height from the receiver's first RTK fixed solution, as the box's mode window:
    # the metres of a float or single start would swamp the millimetres of the deck
    since = data["fus_t"] >= fixed_t[0] if len(fixed_t) else np.zeros(len(data["fus_t"]), bool)
    modes = {"gnss": _modes(fixed_t, fixed_h, cfg), "accel": _modes(data["acc_t"], acc_v, cfg),
             "fused": _modes(data["fus_t"][since], data["fus_h"][since], cfg)}
    out["mode_band_hz"] = [cfg.multipath_cutoff_hz, cfg.modes_fmax_hz]
    out["frequencies_hz"] = {k: [round(m.freq_hz, 4) for m in v] for k, v in modes.items()}
    out["modes"] = {k: [mode_dict(m) for m in v] for k, v in modes.items()}
    if len(data["truth_t"]) and len(data["fus_t"]):
        truth = dict(zip(data["truth_t"].tolist(), data["truth_h"].tolist()))
        e = np.array([h - truth[t] for t, h in zip(data["fus_t"].tolist(), data["fus_h"]) if t in truth])
        out["simulation"] = {"fused_rms_m": float(np.sqrt(np.mean(e * e))) if len(e) else None}
    return out, {**data, "acc_v": acc_v}


_SAMPLE_TIMES = {"/imu/accel": "acc_t", "/fusion/state": "fus_t", "/sim/truth": "truth_t"}


def _sample_counts(topic: str, data: dict) -> dict:
    """Samples of a topic of equal-length arrays, and their rate over their GPS times."""
    key = _SAMPLE_TIMES.get(topic)
    if key is None:
        return {}
    t = data[key]
    span_s = (int(t.max()) - int(t.min())) / NS if len(t) > 1 else 0.0
    return {"samples": len(t), "sample_rate_hz": round((len(t) - 1) / span_s, 3) if span_s > 0 else None}


def _mode_text(m: dict) -> str:
    z, floor = m["damping_ratio"], m.get("damping_floor")
    if z is not None and floor is not None and z < floor:  # a line in the record: only the bound is known
        return f"{m['freq_hz']:.3f} (< {100 * floor:.2f} %)"
    return f"{m['freq_hz']:.3f}" + (f" ({100 * z:.1f} %)" if z is not None else "")


def print_report(r: dict) -> None:
    print(f"recording: {len(r['files'])} file(s), {r['duration_s']:.1f} s")
    for f in r["files"]:
        state = "complete" if f["complete"] else f"cut off, read up to the cut ({f['cut']})"
        print(f"  {f['path']}: {f['messages']} messages, {state}")
    print(f"{'topic':<18}{'messages':>10}{'rate Hz':>10}{'missing':>9}{'samples':>10}{'rate Hz':>10}")
    for t, s in r["topics"].items():
        extra = ""
        if "samples" in s:
            rate = s["sample_rate_hz"]
            extra = f"{s['samples']:>10}" + (f"{rate:>10.2f}" if rate is not None else f"{'-':>10}")
        print(f"{t:<18}{s['count']:>10}{s['rate_hz']:>10.2f}{s['missing']:>9}{extra}")
    before = {t: s["missing_before"] for t, s in r["topics"].items() if s.get("missing_before")}
    if before:
        print("  missing before the first message read (an earlier file of the run not given, or "
              "dropped before anything was written): "
              + ", ".join(f"{t} {n}" for t, n in before.items()))
    g = r["accel_gaps"]
    print(f"accelerometer gaps: {g['count']} ({g['missing_samples']} samples, longest {g['longest_s']:.3f} s); "
          f"dropped samples reported: {r['dropped_samples']}")
    if g["duplicated"]:
        print(f"  duplicated sample times: {g['duplicated']} (the same span given twice, or two boxes' files?)")
    print("fix types: " + ", ".join(f"{k} {100 * v:.1f} %" for k, v in r["fix_type_share"].items()))
    if r["pps_lock_share"] is not None:
        print(f"PPS locked {100 * r['pps_lock_share']:.1f} % of the time")
    ts = r["timesync"]
    if ts["sigma_ns_median"] is not None:
        print(f"time sync: sigma median {ts['sigma_ns_median'] / 1e3:.2f} us, max {ts['sigma_ns_max'] / 1e3:.2f} us; "
              f"host drift {ts['drift_ppm_last']} ppm; accelerometer rate {ts['odr_measured_hz']:.4f} Hz")
    if r["bias_mps2"] is not None:
        print(f"accelerometer bias {r['bias_mps2']:.4f} m/s^2, scale factor {r['scale_ppm']:.0f} ppm")
    lo, hi = r["mode_band_hz"]
    print(f"modes in {lo:g}-{hi:g} Hz, as the paper's Table 2 (frequency Hz, damping %):")
    for k in ("gnss", "accel", "fused"):
        print(f"  {k:<6} " + (", ".join(_mode_text(m) for m in r["modes"][k]) or "none"))
    if "simulation" in r and r["simulation"]["fused_rms_m"] is not None:
        print(f"simulation: fused height error RMS {r['simulation']['fused_rms_m'] * 1e3:.2f} mm")


def plot(data: dict, rep: dict, folder: str) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(folder, exist_ok=True)
    files = []
    t0 = min([a[0] for a in (data["fus_t"], data["fix_t"], data["acc_t"]) if len(a)], default=0)
    s = lambda t: (np.asarray(t) - t0) * 1e-9  # noqa: E731
    fig, ax = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    if len(data["fix_t"]):
        ax[0].plot(s(data["fix_t"]), data["fix_h"], ".", ms=2, label="GNSS")
    if len(data["fus_t"]):
        ax[0].plot(s(data["fus_t"]), data["fus_h"], lw=0.8, label="fused")
        ax[1].plot(s(data["fus_t"]), data["fus_dyn"] * 1e3, lw=0.6, label="dynamic")
    if len(data["truth_t"]):
        ax[0].plot(s(data["truth_t"]), data["truth_h"], lw=0.6, label="truth")
    ax[0].set_ylabel("height [m]")
    ax[0].legend(loc="upper right")
    ax[1].set_ylabel("dynamic deflection [mm]")
    if len(data["acc_t"]):
        ax[2].plot(s(data["acc_t"]), data["acc_v"], lw=0.4)
    ax[2].set_ylabel("vertical specific force [m/s^2]")
    ax[2].set_xlabel("time [s]")
    fig.tight_layout()
    p = os.path.join(folder, "timeseries.png")
    fig.savefig(p, dpi=100)
    plt.close(fig)
    files.append(p)
    fig, ax = plt.subplots(3, 1, figsize=(11, 8))
    for a, (name, t, x) in zip(ax, (("GNSS (fixed)", data["fix_t"], data["fix_h"]),
                                    ("accelerometer", data["acc_t"], data["acc_v"]),
                                    ("fused", data["fus_t"], data["fus_h"]))):
        ok = np.isfinite(x)
        if ok.sum() >= 64:
            try:
                xu, fs = resample_uniform((t[ok] - t[ok][0]) * 1e-9, x[ok])
                sp = welch_spectrum(xu, fs)
                a.semilogy(sp.freq_hz, sp.psd, lw=0.7)
            except FusionError:
                pass
        key = {"GNSS (fixed)": "gnss", "accelerometer": "accel", "fused": "fused"}[name]
        for f in rep["frequencies_hz"][key]:
            a.axvline(f, color="r", lw=0.6, alpha=0.6)
        a.set_title(f"{name}: modes {', '.join(f'{f:.3f}' for f in rep['frequencies_hz'][key]) or 'none'} Hz",
                    fontsize=9)
        a.set_ylabel("PSD")
    ax[-1].set_xlabel("frequency [Hz]")
    fig.tight_layout()
    p = os.path.join(folder, "spectra.png")
    fig.savefig(p, dpi=100)
    plt.close(fig)
    files.append(p)
    return files


def main(args) -> int:
    paths = expand_paths(args.files)
    missing = [p for p in paths if not os.path.exists(p)]
    if missing or not paths:
        raise MidspanError(f"{missing[0] if missing else args.files[0]}: no such recording")
    rep, data = report(paths, args.cutoff_hz)
    if not any(f["messages"] for f in rep["files"]) and not all(f["complete"] for f in rep["files"]):
        # MCAP magic, then nothing readable: a table of nothing would look like an empty recording
        bad = next(f for f in rep["files"] if not f["complete"])
        raise MidspanError(f"{bad['path']}: no message could be read from the recording ({bad['cut']})")
    if args.plot:
        rep["plots"] = plot(data, rep, args.plot)
    if args.json:
        json.dump(rep, sys.stdout, indent=2, default=str)
        print()
    else:
        print_report(rep)
        for p in rep.get("plots", []):
            print(f"plot: {p}")
    return 0
