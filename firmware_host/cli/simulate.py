"""``midspan simulate``: the whole appliance on the simulated twins.

The same processing, recorder and Modbus export as ``midspan run``; only the
device backends differ. Without ``--realtime`` the world's clock runs as fast
as the CPU allows.
"""
from __future__ import annotations

import argparse
import json
import shlex
import signal
import sys
import threading
import time
from pathlib import Path

from .. import __version__
from . import command
from ..backends import SimBackend, file_prefix
from ..compose import box_tick_s, build_box
from ..config import default, load
from ..datum import datum_health
from ..errors import ConfigError
from ..modbus_server import LOCAL_BIND, LOCAL_PORT
from ..processor import Processor
from ..recorder import check_can_record
from ..sim_rig import SCENARIO_NAMES, SimRig, scenario_settings
from ..sim_score import SimScore
from . import args as kinds


def add_parser(sub) -> None:
    p = sub.add_parser("simulate", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", choices=SCENARIO_NAMES, default="wilford")
    p.add_argument("--config", metavar="FILE", type=kinds.toml_file,
                   help="start from this configuration instead of the defaults (its keys win over the scenario's)")
    p.add_argument("--duration", type=kinds.positive_float, metavar="S", help="simulated seconds (default: the scenario's)")
    p.add_argument("--seed", type=kinds.config_key("sim.seed"), default=1)
    p.add_argument("--out", metavar="DIR", type=kinds.output_dir, default="midspan-recordings", help="recording folder")
    p.add_argument("--realtime", action="store_true", help="pace the world by the wall clock")
    p.add_argument("--summary-json", metavar="FILE", type=kinds.output_file, help="write the summary against the truth")
    p.add_argument("--motion", metavar="MOTION.csv", type=kinds.csv_file, help="drive the world with this true motion (time_s,height_m)")
    p.add_argument("--gnss-replay", metavar="CAPTURE", type=kinds.input_file, help="feed a real receiver capture through the pty")
    p.add_argument("--odr-hz", type=kinds.config_key("accel.odr_hz"), help="accelerometer output rate (default: the scenario's)")
    p.add_argument("--gnss-hz", type=kinds.config_key("gnss.nav_rate_hz"), help="GNSS navigation rate (default: the scenario's)")
    p.add_argument("--fault", action="append", default=[], type=kinds.fault_spec, metavar="NAME:START:END[:k=v,...]",
                   help="switch a fault on over [START, END) s of world time, with the twin's "
                        "parameters, e.g. i2c_errors:10:20:p=0.3,errno=EIO (repeatable)")
    p.add_argument("--max-file-s", type=kinds.positive_float, default=3600.0,
                   help="start a new recording file after S s of data (any length, for tests)")
    p.add_argument("--min-free-mb", type=kinds.non_negative_float, default=512.0,
                   help="free-disk floor of the recorder (oldest recordings deleted to keep it)")
    p.add_argument("--no-scenario-faults", action="store_true",
                   help="leave out the scenario's own faults (only the --fault switches apply)")
    p.add_argument("--modbus-port", type=kinds.tcp_port, default=LOCAL_PORT,
                   help=f"Modbus TCP port on {LOCAL_BIND} (default {LOCAL_PORT}; 0: any free)")
    p.add_argument("--no-modbus", action="store_true", help="do not serve Modbus")
    p.add_argument("--web", type=kinds.host_port, metavar="HOST:PORT", default=None,
                   help="serve the status page here (default: the configuration's web.host:web.port, "
                        "127.0.0.1:8080; port 0: any free)")
    p.add_argument("--no-web", action="store_true", help="do not serve the status page")
    p.add_argument("--mqtt", type=kinds.mqtt_url, metavar="URL", default=None,
                   help="publish telemetry to this broker (mqtts://HOST[:PORT]; mqtt:// needs mqtt.allow_plain in "
                        "--config); the outbox goes in the recording folder unless --config sets mqtt.outbox_file")
    p.add_argument("--tick-ms", type=kinds.float_in(1.0, 60_000.0, "ms"), default=None,
                   help="acquisition period, 1-60000 ms (default from the rate)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=main)


def simulate_config(args):
    """The configuration ``simulate`` runs: the defaults (or ``--config``), the scenario's
    settings where the file does not set them, then the command line's."""
    base = load(args.config) if getattr(args, "config", None) else default()
    changes = {k: v for k, v in scenario_settings(args.scenario).items() if k not in base.explicit}
    if "modbus.tcp.bind" not in base.explicit:
        changes["modbus.tcp.bind"] = LOCAL_BIND  # a simulated box serves this machine only
    if "modbus.thresholds_file" not in base.explicit:
        changes["modbus.thresholds_file"] = ""
    if "datum.file" not in base.explicit:
        changes["datum.file"] = ""  # a simulated deck's datum is not this machine's state
    changes.update({
        "box.backend": "sim", "sim.seed": int(args.seed), "recorder.out_dir": str(args.out),
        "recorder.fsync": bool(args.realtime),
        "recorder.min_free_bytes": int(getattr(args, "min_free_mb", 512.0) * 2**20),
        "modbus.tcp.port": int(args.modbus_port), "modbus.tcp.enabled": not args.no_modbus,
        "sim.faults": list(args.fault) + (list(base["sim.faults"]) if "sim.faults" in base.explicit else []),
        "sim.scenario_faults": not getattr(args, "no_scenario_faults", False),
        "sim.motion_csv": args.motion or "", "sim.gnss_replay": args.gnss_replay or ""})
    if getattr(args, "web", None) is not None:
        changes["web.host"], changes["web.port"] = args.web
    if getattr(args, "no_web", False):
        changes["web.enabled"] = False
    if getattr(args, "mqtt", None):
        changes["mqtt.enabled"], changes["mqtt.url"] = True, args.mqtt
        if "mqtt.outbox_file" not in base.explicit:  # a simulated box's outbox is not this machine's state
            changes["mqtt.outbox_file"] = str(Path(args.out) / "mqtt-outbox.sqlite")
    if args.odr_hz:
        changes["accel.odr_hz"] = float(args.odr_hz)
    if args.gnss_hz:
        changes["gnss.nav_rate_hz"] = float(args.gnss_hz)
    return base.with_(**{k.replace(".", "__"): v for k, v in changes.items()})


def build(args, cfg=None):
    """(configuration, simulated backend, duration in simulated seconds) of a ``simulate`` run
    (``cfg``: the configuration :func:`simulate_config` made of ``args``, if made already)."""
    cfg = simulate_config(args) if cfg is None else cfg
    backend = SimBackend(cfg, duration_s=args.duration, realtime=bool(args.realtime))
    duration = args.duration if args.duration is not None else backend.duration_s
    return cfg, backend, duration


def main(args) -> int:
    import logging

    logging.basicConfig(level=logging.ERROR if args.quiet else logging.WARNING,
                        format="midspan simulate: %(name)s: %(message)s")
    clash = kinds.overwrite_clash([("--summary-json", args.summary_json)],
                                  [("--config", args.config), ("--motion", args.motion),
                                   ("--gnss-replay", args.gnss_replay)])
    if clash:  # (written at the end of the run, over what it read)
        raise ConfigError(clash)
    planned = simulate_config(args)
    # a run that cannot record says so before it starts (RecorderError: one line, exit 2)
    check_can_record(planned["recorder.out_dir"], planned["recorder.min_free_bytes"],
                     prefix=file_prefix(planned))
    cfg, backend, duration = build(args, planned)
    sc, rig = backend.sc, backend.rig
    tick_s = (args.tick_ms / 1e3) if args.tick_ms else box_tick_s(cfg, args.realtime)
    try:
        check_duration(duration, tick_s, rig.world.t0_gps_ns, stepped=backend.stepped)
    except ConfigError:
        backend.close()
        raise
    box = build_box(cfg, backend)
    # short files are a test's wish; a box's recorder.max_file_s is at least 10 s
    box.rec.max_file_ns = int(float(args.max_file_s) * 1e9)
    proc = box.proc
    if box.export is not None:
        box.export.start()
    box.start_mqtt()
    box.start_web()  # (a port already taken is logged: the run goes on without the page)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if not args.quiet:
        ex = box.export
        print(f"midspan simulate: scenario {sc.name} ({sc.description}), {duration:g} s, seed {args.seed}, "
              f"{sc.part} at {sc.odr_hz:g} Hz, GNSS {sc.gnss_rate_hz:g} Hz"
              + ("" if ex is None else f"; Modbus TCP on {ex.tcp_address[0]}:{ex.tcp_address[1]}")
              + ("" if box.web is None or box.web.url is None else f"; status page on {box.web.url}"),
              flush=True)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    try:
        box.run(stop, duration, tick_s=tick_s, progress=None if args.quiet else _progress(duration))
    finally:
        box.close()
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    summary = summarize(proc, rig, duration, wall, cpu, box.rec)
    summary["bringup"] = bringup_summary(box, rig.world.t0_gps_ns)
    if not args.quiet:
        if sys.stderr.isatty():
            print(file=sys.stderr)
        print_summary(summary, box.rec)
    if args.summary_json:
        from ..atomic_write import write_bytes_atomic

        # whole or not at all: a failed write (a full disk) leaves the previous summary, not half of one
        write_bytes_atomic(args.summary_json, (json.dumps(summary, indent=2) + "\n").encode())
    # a signal is a clean stop, as for `midspan run` under systemd; a recorder still failed
    # at the end is not (the same rule as `midspan run`)
    h = box.rec.health()
    if h.state == "failed":
        print(f"midspan simulate: recording had failed and had not recovered at the end: {h.reason} "
              f"({h.dropped} message(s) dropped)", file=sys.stderr)
        return 1
    return 0


#: The last GPS time the world can reach: its clock is int64 nanoseconds (April 2262).
_GPS_NS_MAX = 2**63 - 1


def check_duration(duration_s: float, tick_s: float, t0_gps_ns: int, stepped: bool) -> None:
    """``ConfigError`` when a run of ``duration_s`` would simulate nothing (a stepped run shorter
    than one acquisition period makes no tick) or would run the world's clock past int64 ns."""
    if stepped and duration_s < tick_s:
        raise ConfigError(f"--duration {duration_s:g} s is shorter than one acquisition period "
                          f"({tick_s * 1e3:g} ms, --tick-ms): nothing would be simulated")
    longest_s = (_GPS_NS_MAX - t0_gps_ns) / 1e9
    if duration_s > longest_s:
        raise ConfigError(f"--duration {duration_s:g} s is longer than the world's clock can run from its "
                          f"start (GPS time in int64 ns: at most {longest_s:.4g} s)")


def _progress(duration):
    last = [0.0]

    def show(t):
        if sys.stderr.isatty() and time.monotonic() - last[0] > 0.5:
            last[0] = time.monotonic()
            sys.stderr.write(f"\r  simulated {t:7.1f} / {duration:g} s")
            sys.stderr.flush()
    return show


def summarize(proc: Processor, rig: SimRig, duration: float, wall_s: float, cpu_s: float, rec) -> dict:
    score = SimScore.of(proc).summary()
    modes = sorted(m.freq_hz for m in proc.modes)
    truth = rig.truth_modes_hz  # None: no one knows the true modes
    matched = None if truth is None else \
        {f"{t:.3f}": (min(modes, key=lambda m: abs(m - t)) if modes else None) for t in truth}
    files = [str(p) for p in rec.files]
    replayed = None
    if rig.capture is not None:  # real heights: what was replayed, no error figures
        first = min(proc.first_fix_t_gps_ns.values(), default=None)
        last = proc.last_fix.t_gps_ns if proc.last_fix is not None else None
        replayed = {"epochs": int(proc.fixes), "fix_types": dict(proc.fix_types),
                    "span_s": None if first is None or last is None else (last - first) / 1e9}
    return {
        "software_version": __version__,
        "scenario": rig.sc.name, "seed": rig.world.seed, "duration_s": duration,
        # what the figures are against: the simulated world, a motion file, or nothing
        "truth": "none: a replayed capture's heights are real" if rig.capture is not None else
                 "the motion file" if rig.motion_file is not None else "the simulated world",
        "gnss_replayed": replayed,
        "fused_rms_m": score["fused_rms_m"],
        "dynamic_rms_m": score["dynamic_rms_m"],
        "modes_hz": modes, "truth_modes_hz": None if truth is None else list(truth), "modes_matched_hz": matched,
        "sample_time_error_us": score["sample_time_error_us"],
        "dropped_samples": int(proc.dropped_samples),
        "samples_read": int(proc.samples_in), "samples_fused": int(proc.samples_fused),
        "samples_unsynced": int(proc.samples_unsynced),
        "samples_overlapped": int(proc.samples_overlapped), "fusion_errors": int(proc.fusion_errors),
        "gnss_fixes": int(proc.fixes), "fusion": proc.fuser.counters,
        "nis_mean": proc.consistency(),
        "pps_state": proc.pps_state().value,
        "datum": datum_health(proc.datum.current()),
        "alarms": proc.alarms.state.to_health(),
        "bias_mps2": (proc.last_row or {}).get("bias_mps2"),
        "scale": (proc.last_row or {}).get("scale"),
        "wall_s": wall_s, "cpu_s": cpu_s,
        "realtime_factor": duration / wall_s if wall_s > 0 else None,
        # on one core, whatever else the machine is doing: data seconds per CPU second
        "realtime_factor_cpu": duration / cpu_s if cpu_s > 0 else None,
        "recordings": files,
        "recorder": {"messages": dict(rec.stats.messages), "payload_bytes": dict(rec.stats.payload_bytes),
                     "dropped": dict(rec.stats.dropped), "file_bytes": rec.stats.file_bytes},
    }


def bringup_summary(box, t0_gps_ns: int) -> dict:
    """The receiver's bring-up steps, the correction chain, and when RTK float and fixed came."""
    gnss, corr = box.app.gnss, box.app.corrections
    first = box.proc.first_fix_t_gps_ns
    c = None if corr is None else corr.counters()
    return {"receiver_steps": [f"{st.name}: {st.detail}" for st in gnss.steps],
            "receiver_state": gnss.health.state,
            "corrections": None if c is None else {
                "source": c["source"], **{k: c[k] for k in ("connects", "frames_forwarded", "last_error")}},
            "first_fix_s": {k: round((t - t0_gps_ns) / 1e9, 1) for k, t in sorted(first.items(), key=lambda i: i[1])}}


def print_summary(s: dict, rec) -> None:
    mm = lambda x: "n/a" if x is None else f"{x * 1e3:.2f} mm"  # noqa: E731
    b = s.get("bringup")
    if b:
        for line in b["receiver_steps"]:
            print(f"  receiver bring-up: {line}")
        c = b["corrections"]
        if c is not None:
            print(f"  corrections: {c['source']}: {c['connects']} connection(s), {c['frames_forwarded']} RTCM3 "
                  f"frames forwarded" + (f"; last error: {c['last_error']}" if c["last_error"] else ""))
        if b["first_fix_s"]:
            print("  solutions: " + ", ".join(f"{k} from {t:g} s" for k, t in b["first_fix_s"].items()))
    r = s.get("gnss_replayed")
    if r is not None:
        span = "n/a" if r["span_s"] is None else f"{r['span_s']:.1f} s"
        types = ", ".join(f"{k} {v}" for k, v in sorted(r["fix_types"].items())) or "none"
        print(f"  GNSS replayed from the capture: {r['epochs']} epochs over {span} ({types}); its heights "
              f"are real, so there is no height truth and no error figure")
    if s["fused_rms_m"] is not None or s["dynamic_rms_m"] is not None:
        print(f"  fused height error RMS {mm(s['fused_rms_m'])}, dynamic deflection error RMS "
              f"{mm(s['dynamic_rms_m'])} (against {s['truth']})")
    te = s["sample_time_error_us"]
    if te["rms"] is not None:
        print(f"  sample-time error RMS {te['rms']:.1f} us, max {te['max']:.1f} us over {te['samples']} samples")
    truth = s["truth_modes_hz"]
    source = " (peaks of the motion file's spectrum)" if s["truth"] == "the motion file" else ""
    print(f"  modes found (Hz): {', '.join(f'{f:.3f}' for f in s['modes_hz']) or 'none'}; "
          + ("true modes unknown" if truth is None else f"truth{source}: {', '.join(f'{f:.3f}' for f in truth)}"))
    d, al = s["datum"], s["alarms"]
    active = [k for k in ("dynamic", "long_period", "freq_shift") if al[k]["active"]]
    print("  datum: " + (f"{d['height_m']:.4f} m, {d['source']} ({d['note']})" if d["state"] == "set"
                         else "none: the long-period alarm was not evaluated")
          + f"; alarms at the end: {', '.join(active) or 'none'}")
    print(f"  samples read {s['samples_read']}, fused {s['samples_fused']}, dropped {s['dropped_samples']}; "
          f"GNSS fixes {s['gnss_fixes']}; PPS {s['pps_state']}")
    print(f"  {s['duration_s']:g} s simulated in {s['wall_s']:.1f} s ({s['realtime_factor']:.0f}x real time; "
          f"{s['realtime_factor_cpu']:.0f}x per CPU second)")
    files = s["recordings"]
    if files:
        print(f"  recordings: {', '.join(files)}")
        print(f"  inspect with: {command()} inspect {shlex.quote(files[0])}" + (" ..." if len(files) > 1 else ""))
