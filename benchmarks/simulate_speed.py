"""How fast ``midspan simulate`` runs, end to end, and where the CPU goes.

Goal (issue 5): at 100 Hz accelerometer and 10 Hz GNSS, at least 200x faster
than real time on one core; at 1 kHz, at least 20x. "End to end" is the
whole stepped appliance: the twins write register counts and receiver bytes,
the real drivers read them (smbus2-like bus, pyserial on a pty), the decoder
parses them with pyubx2/pynmeagps, time sync labels them, the online fuser
with its live smoother fuses them, and the recorder writes MCAP.

Each case runs twice through ``firmware_host.cli.main(["simulate", ...])``:

1. plain, for the realtime factor (simulated s / wall s of the loop, as the
   summary reports it), the CPU per data-second (process time of the loop,
   so other load on the shared machine does not count), and peak memory
   (``ru_maxrss`` of the process, imports included, plus tracemalloc-free
   growth from before the loop to the end);
2. under cProfile, restricted to the stepped loop and the close at its end,
   to split that CPU by stage. Each function's own time goes to the stage
   its file belongs to; time in a library or builtin (numpy, json, mcap,
   pyubx2, struct, os.write...) goes to the stages of its callers, in
   proportion to the time each caller spent in it. The profile's clock is the
   loop thread's CPU time (``time.thread_time``), so that time spent waiting
   for a core on a shared host is not charged to the call it interrupted. The profiler inflates
   small calls, so the split is given as shares and applied to the plain
   run's CPU.

Stages:
  twins     drivers/sim/*, firmware_host/sim_rig.py, sim_score.py - the simulated
            devices and the world, plus the truth the summary scores against.
            Not the appliance's cost: on a box the hardware does this.
  drivers   drivers/accel, drivers/i2c.py, drivers/gnss/serial_port.py,
            drivers/pps.py and the supervision wrappers (firmware_host/devices.py)
  decoding  drivers/gnss/framer.py, decode.py, ubx_layout.py (pyubx2/pynmeagps under them)
  timesync  timesync/*
  fusion    fusion/*
  recorder  firmware_host/recorder*.py, mcap_writer.py, sample_columns.py, schemas.py,
            sample_schemas.py, raw_batches.py, run_batches.py (small-mcap, zstd,
            json, protobuf under them)
  glue      firmware_host/processor.py, appliance.py, alarms, live state
            (the processor's own bookkeeping between the stages)

"Appliance only" is the whole run minus the twins.

Before the measured runs a short warm-up run of each case fills numba's
on-disk cache (the fusion kernels compile on first use, seconds of CPU that
a long-running appliance pays once at start, not per data-second).
The peak RSS is the process's high-water mark, so a later case reports the
larger of its own peak and the earlier cases'.

    .venv/bin/python benchmarks/simulate_speed.py [--paper-s 300] [--wilford-s 200] [--profile-s 60]
"""
from __future__ import annotations

import argparse
import contextlib
import cProfile
import io
import json
import os
import pstats
import resource
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from firmware_host import cli  # noqa: E402
from firmware_host.appliance import Appliance  # noqa: E402

sys.path.insert(0, str(ROOT / "benchmarks"))
from soak import reference_ms  # noqa: E402  (the soak's machine-load probe)

STAGES = ("twins", "drivers", "decoding", "timesync", "fusion", "recorder", "glue")
_RULES = (
    ("drivers/sim/", "twins"), ("firmware_host/sim_rig.py", "twins"), ("firmware_host/sim_score.py", "twins"),
    ("drivers/gnss/decode.py", "decoding"), ("drivers/gnss/framer.py", "decoding"),
    ("drivers/gnss/ubx_layout.py", "decoding"),
    ("drivers/", "drivers"), ("firmware_host/devices.py", "drivers"),
    ("timesync/", "timesync"), ("fusion/", "fusion"),
    ("firmware_host/recorder", "recorder"), ("firmware_host/schemas.py", "recorder"),
    ("firmware_host/mcap_writer.py", "recorder"), ("firmware_host/sample_columns.py", "recorder"),
    ("firmware_host/sample_schemas.py", "recorder"), ("firmware_host/raw_batches.py", "recorder"),
    ("firmware_host/run_batches.py", "recorder"), ("firmware_host/payload_kernels.py", "recorder"),
    ("firmware_host/", "glue"),
)

CASES = {
    # the paper's section-5 rig at 100 Hz, with the goal's 10 Hz GNSS
    "paper-100Hz": ["--scenario", "paper", "--gnss-hz", "10"],
    "wilford-1kHz": ["--scenario", "wilford", "--odr-hz", "1000"],
}


def stage_of_file(filename: str, rules=_RULES) -> str | None:
    try:
        rel = Path(filename).resolve().relative_to(ROOT).as_posix()
    except (ValueError, OSError):
        return None
    if rel.startswith(".venv/"):
        return None
    for prefix, stage in rules:
        if rel.startswith(prefix):
            return stage
    return None


def split_by_stage(stats: pstats.Stats, rules=_RULES) -> dict[str, float]:
    """Own time per stage (``rules``: (path prefix, stage), first match); library time charged to the calling stages."""
    raw = stats.stats  # func -> (cc, nc, tt, ct, callers{func: (cc, nc, tt, ct)})
    memo: dict = {}

    def shares(func, depth=0) -> dict[str, float]:
        if func in memo:
            return memo[func]
        st = stage_of_file(func[0], rules)
        if st is not None:
            memo[func] = {st: 1.0}
            return memo[func]
        memo[func] = {"other": 1.0}  # provisional, breaks call cycles
        callers = raw[func][4] if func in raw else {}
        total = sum(v[3] for v in callers.values())  # cumulative time through each edge
        if depth > 40 or total <= 0:
            return memo[func]
        out: dict[str, float] = defaultdict(float)
        for caller, edge in callers.items():
            for s, w in shares(caller, depth + 1).items():
                out[s] += w * edge[3] / total
        memo[func] = dict(out)
        return memo[func]

    acc: dict[str, float] = defaultdict(float)
    for func, (_, _, tt, _, _) in raw.items():
        for s, w in shares(func).items():
            acc[s] += tt * w
    return dict(acc)


def run_case(args_list: list[str], duration_s: float, profile: bool) -> dict:
    with tempfile.TemporaryDirectory(prefix="midspan-bench-") as tmp:
        summary = Path(tmp) / "summary.json"
        argv = ["simulate", *args_list, "--duration", str(duration_s), "--no-modbus", "--quiet",
                "--out", str(Path(tmp) / "rec"), "--summary-json", str(summary)]
        # CPU time of the loop's thread, not wall time: on a loaded host a wall-clock
        # profile charges the time the thread waits for a core to whatever call it was
        # in when preempted, mostly system calls (time.process_time in the processor:
        # "glue" read 13-18 ms per data-second at load 10). The worker thread of the
        # noise identification is not in it (its CPU is in the plain run's figure).
        prof = cProfile.Profile(time.thread_time) if profile else None
        rss_loop0 = [0]
        orig_run, orig_close = Appliance.run_stepped, Appliance.close

        def run_stepped(self, *a, **kw):
            rss_loop0[0] = _rss_now_kib()
            if prof is not None:
                prof.enable()
            try:
                return orig_run(self, *a, **kw)
            finally:
                if prof is not None:
                    prof.disable()

        def close(self):
            if prof is not None:
                prof.enable()
            try:
                return orig_close(self)
            finally:
                if prof is not None:
                    prof.disable()

        Appliance.run_stepped, Appliance.close = run_stepped, close
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                rc = cli.main(argv)
        finally:
            Appliance.run_stepped, Appliance.close = orig_run, orig_close
        if rc != 0:
            raise SystemExit(f"simulate {' '.join(argv)} exited {rc}")
        s = json.loads(summary.read_text())
        out = {"summary": s, "rss_loop0_kib": rss_loop0[0]}
        if prof is not None:
            st = pstats.Stats(prof)
            out["stages_s"] = split_by_stage(st)
            out["profiled_s"] = sum(out["stages_s"].values())
        return out


def _rss_now_kib() -> int:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paper-s", type=float, default=300.0, help="simulated seconds, paper at 100 Hz")
    ap.add_argument("--wilford-s", type=float, default=200.0, help="simulated seconds, wilford at 1 kHz")
    ap.add_argument("--profile-s", type=float, default=60.0, help="simulated seconds of the profiled runs")
    ap.add_argument("--repeat", type=int, default=1,
                    help="plain runs per case; the figures are the run with the least CPU (a shared machine "
                         "only ever adds time)")
    ap.add_argument("--warmup-s", type=float, default=5.0, help="simulated seconds of the warm-up run per case")
    ap.add_argument("--only", choices=sorted(CASES), help="run one case")
    ap.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    args = ap.parse_args()
    durations = {"paper-100Hz": args.paper_s, "wilford-1kHz": args.wilford_s}
    results = {}
    for name, extra in CASES.items():
        if args.only and name != args.only:
            continue
        if args.warmup_s > 0:
            run_case(extra, args.warmup_s, profile=False)
        runs = []
        for _ in range(max(1, args.repeat)):
            ref = min(reference_ms() for _ in range(3))
            runs.append({**run_case(extra, durations[name], profile=False), "ref_ms": ref})
        plain = min(runs, key=lambda r: r["summary"]["cpu_s"])
        peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        prof = run_case(extra, min(args.profile_s, durations[name]), profile=True)
        s = plain["summary"]
        dur, cpu = s["duration_s"], s["cpu_s"]
        shares = {k: v / prof["profiled_s"] for k, v in prof["stages_s"].items()}
        twins = shares.get("twins", 0.0)
        per_ds_ms = {k: 1e3 * cpu * shares.get(k, 0.0) / dur for k in (*STAGES, "other")}
        app_cpu = cpu * (1.0 - twins)
        r = {
            "simulated_s": dur, "wall_s": s["wall_s"], "cpu_s": cpu,
            "cpu_s_all_runs": [r["summary"]["cpu_s"] for r in runs],
            "realtime_factor_wall": s["realtime_factor"],
            "realtime_factor_cpu": dur / cpu,
            "appliance_only_realtime_factor_cpu": dur / app_cpu if app_cpu > 0 else None,
            "cpu_ms_per_data_s": 1e3 * cpu / dur,
            "appliance_cpu_ms_per_data_s": 1e3 * app_cpu / dur,
            "stage_cpu_ms_per_data_s": per_ds_ms,
            "stage_share": shares,
            "peak_rss_mib": peak_kib / 1024, "rss_before_loop_mib": plain["rss_loop0_kib"] / 1024,
            "samples_read": s["samples_read"], "gnss_fixes": s["gnss_fixes"],
            "recorder_messages": sum(s["recorder"]["messages"].values()),
            "fused_rms_m": s["fused_rms_m"], "dropped_samples": s["dropped_samples"],
            "reference_ms": plain["ref_ms"], "reference_ms_all_runs": [r["ref_ms"] for r in runs],
        }
        results[name] = r
        print(f"{name}: {dur:g} simulated s")
        print(f"  whole run      {r['realtime_factor_wall']:7.1f}x real time (wall), "
              f"{r['realtime_factor_cpu']:7.1f}x (CPU), {r['cpu_ms_per_data_s']:6.2f} ms CPU per data-second")
        print(f"  appliance only {r['appliance_only_realtime_factor_cpu']:7.1f}x real time (CPU), "
              f"{r['appliance_cpu_ms_per_data_s']:6.2f} ms CPU per data-second (twins excluded)")
        print("  CPU per data-second by stage (ms):  "
              + "  ".join(f"{k} {per_ds_ms[k]:.2f}" for k in (*STAGES, "other") if per_ds_ms[k] >= 0.005))
        print(f"  peak RSS {r['peak_rss_mib']:.0f} MiB (before the loop {r['rss_before_loop_mib']:.0f} MiB); "
              f"{r['samples_read']} samples, {r['gnss_fixes']} fixes, {r['recorder_messages']} messages recorded")
        refs = r["reference_ms_all_runs"]
        print(f"  machine check: the reference workload took {r['reference_ms']:.1f} ms before the kept run "
              f"({min(refs):.1f}-{max(refs):.1f} over the runs; ~30 on this machine when quiet)")
        sys.stdout.flush()
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
