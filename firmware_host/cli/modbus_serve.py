"""``midspan modbus-serve``: the Modbus export fed by a synthetic snapshot source.

For trying a SCADA integration (or mbpoll) without sensors, and for the
tests and the load benchmark. The source is a deck vibrating at a known
mode frequency on top of a slow drift; alarms are evaluated on it exactly
as the appliance does.
"""
from __future__ import annotations

import argparse
import math
import signal
import threading
import time

from drivers.types import FixType
from timesync.gpstime import DEFAULT_LEAP_S, unix_to_gps_ns

from ..alarms import AlarmEvaluator
from ..config import KEY_BY_NAME
from ..datum import Datum, source_code
from ..live_state import HeightSource, LiveSnapshot, LiveState, PpsState, WindowStats
from ..modbus_server import LOCAL_BIND, LOCAL_PORT, ModbusConfig, ModbusExport
from . import args as kinds


def _key(name: str):
    return KEY_BY_NAME[name]


def _default(name: str):
    return KEY_BY_NAME[name].default


class SyntheticSource:
    """Deterministic snapshots: dynamic deflection ``amp_m*sin(2 pi f t)``, slow long-period drift,
    of a deck resting at ``DATUM_M`` (a configured datum, so the deflections are served too).

    ``snapshot(k)`` is the k-th epoch at ``rate_hz`` after ``t0_gps_ns``; the
    stream statistics and alarms advance with each call, so call it with
    increasing ``k``. Not thread-safe (one producer). With no ``t0_gps_ns``
    the source starts now, dated with ``leap_s`` (GPS - UTC): there is no
    receiver here to say it, so the caller passes what it knows.
    """

    DATUM_M = 48.312

    def __init__(self, rate_hz: float = 100.0, mode_freq_hz: float = 2.04, amp_m: float = 0.012,
                 window_s: float = 10.0, t0_gps_ns: int | None = None,
                 evaluator: AlarmEvaluator | None = None, leap_s: int = DEFAULT_LEAP_S) -> None:
        self.rate_hz = rate_hz
        self.mode_freq_hz = mode_freq_hz
        self.amp_m = amp_m
        self.t0_gps_ns = unix_to_gps_ns(time.time_ns(), leap_s) if t0_gps_ns is None else t0_gps_ns
        self.window = WindowStats(window_s, rate_hz)
        self.evaluator = evaluator or AlarmEvaluator()
        self.start_mono = time.monotonic()
        self.datum = Datum(self.DATUM_M, 0, "config")

    def snapshot(self, k: int) -> LiveSnapshot:
        t_s = k / self.rate_hz
        dyn = self.amp_m * math.sin(2 * math.pi * self.mode_freq_hz * t_s)
        vel = self.amp_m * 2 * math.pi * self.mode_freq_hz * math.cos(2 * math.pi * self.mode_freq_hz * t_s)
        lp = 0.004 * math.sin(2 * math.pi * t_s / 600.0)  # the long-period deflection
        self.window.push((dyn,))
        rms, p2p, peak = self.window.stats()
        snap = LiveSnapshot(
            t_gps_ns=self.t0_gps_ns + round(k * 1e9 / self.rate_hz),
            height_m=self.DATUM_M + lp + dyn, height_source=HeightSource.FUSED, dynamic_m=dyn,
            long_period_m=self.DATUM_M + lp, deflection_m=lp + dyn, long_period_deflection_m=lp,
            datum_height_m=self.DATUM_M, datum_source=source_code(self.datum), vel_mps=vel,
            rms_m=rms, p2p_m=p2p, peak_m=peak, window_s=self.window.window_s,
            mode_freqs_hz=(self.mode_freq_hz, 2.9 * self.mode_freq_hz),
            mode_amps_m=(self.amp_m, self.amp_m / 8),
            bias_mps2=0.0021, scale=1.0003, sigma_m=0.004,
            fix_type=FixType.RTK_FIXED, num_sats=17, pps_state=PpsState.LOCKED,
            timesync_uncertainty_ns=850, sample_count=k * 10, gap_count=0, gnss_age_ms=40,
            uptime_s=int(time.monotonic() - self.start_mono), heartbeat=k & 0xFFFF,
        )
        return self.evaluator.apply(snap)


def run(args: argparse.Namespace) -> int:
    # The options override the configuration's [modbus] defaults (config.KEYS),
    # which checks them; what is not given stays at its default.
    rtu = {"enabled": args.rtu_port is not None, "port": args.rtu_port or _default("modbus.rtu.port")}
    rtu.update({k: v for k, v in (("baudrate", args.baudrate), ("parity", args.parity),
                                  ("unit_id", args.unit_id)) if v is not None})
    table = {"tcp": {"enabled": not args.no_tcp, "bind": args.bind, "port": args.port}, "rtu": rtu,
             "allow_writes": args.allow_writes, "allowed_clients": args.allow_client or [],
             "thresholds_file": args.thresholds_file or ""}
    if args.word_order is not None:
        table["word_order"] = args.word_order
    live = LiveState()
    export = ModbusExport(ModbusConfig.from_dict(table), live)
    word = export.config.word_order.value
    source = SyntheticSource(rate_hz=args.rate_hz, evaluator=AlarmEvaluator(export.thresholds),
                             leap_s=args.leap_s)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    live.publish(source.snapshot(0))  # so the first client to connect already sees data
    export.start()
    where = [f"tcp {export.tcp_address[0]}:{export.tcp_address[1]}"] if export.tcp_address else []
    if args.rtu_port:
        where.append(f"rtu {args.rtu_port} unit {export.config.rtu.unit_id}")
    print(f"midspan modbus-serve: serving {', '.join(where)} (word order {word})", flush=True)
    deadline = None if args.duration_s is None else time.monotonic() + args.duration_s
    period = 1.0 / args.rate_hz
    k, t_next = 1, time.monotonic()
    try:
        while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
            t_next += period
            wake = t_next if deadline is None else min(t_next, deadline)  # (a slow rate stops on time)
            if stop.wait(max(0.0, wake - time.monotonic())):
                break
            if deadline is not None and time.monotonic() >= deadline:
                break
            live.publish(source.snapshot(k))
            k += 1
    except KeyboardInterrupt:
        pass
    finally:
        export.stop()
    return 0


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("modbus-serve", description="Run the Modbus export fed by a synthetic vibrating deck, for SCADA integration tests.")
    p.add_argument("--bind", default=LOCAL_BIND, type=kinds.ip_address, help=f"TCP bind address (default {LOCAL_BIND})")
    p.add_argument("--port", type=kinds.tcp_port, default=LOCAL_PORT, help=f"TCP port (default {LOCAL_PORT}; 0 picks a free one)")
    p.add_argument("--no-tcp", action="store_true", help="serve RTU only")
    p.add_argument("--rtu-port", type=kinds.device_path, help="serial device for Modbus RTU (e.g. /dev/ttyUSB0)")
    p.add_argument("--baudrate", type=kinds.config_key("modbus.rtu.baudrate"), help=f"RTU baud rate (default {_default('modbus.rtu.baudrate')})")
    p.add_argument("--parity", choices=_key("modbus.rtu.parity").choices,
                   help=f"RTU parity (default {_default('modbus.rtu.parity')})")
    p.add_argument("--unit-id", type=kinds.config_key("modbus.rtu.unit_id"), help=f"RTU unit id (default {_default('modbus.rtu.unit_id')})")
    p.add_argument("--word-order", choices=_key("modbus.word_order").choices,
                   help=f"float32 word order (default {_default('modbus.word_order')})")
    p.add_argument("--allow-writes", action="store_true", help="allow SCADA to write alarm thresholds")
    p.add_argument("--allow-client", action="append", metavar="IP", type=kinds.ip_network, help="accept TCP clients only from these addresses or CIDR networks (repeatable)")
    p.add_argument("--thresholds-file", type=kinds.output_file, help="JSON file where written thresholds persist")
    # 0.2 Hz: two snapshots in the 10 s statistics window; 4000 Hz: the fastest accelerometer rate
    p.add_argument("--rate-hz", type=kinds.float_in(0.2, 4000.0, "Hz"), default=10.0,
                   help="snapshot rate, 0.2-4000 Hz (default 10)")
    p.add_argument("--duration-s", type=kinds.positive_float, help="stop after this many seconds")
    p.add_argument("--leap-s", type=kinds.config_key("timesync.leap_s"), default=DEFAULT_LEAP_S,
                   help=f"GPS - UTC for dating the synthetic snapshots (no receiver here; default {DEFAULT_LEAP_S})")
    p.set_defaults(func=run)


def main(argv: list[str] | None = None) -> int:
    """Run this command alone (``python -m firmware_host.cli.modbus_serve``), without the other subcommands."""
    parser = kinds.Parser(prog="midspan")
    sub = parser.add_subparsers(dest="command", required=True)
    add_parser(sub)
    args = parser.parse_args(["modbus-serve", *(argv if argv is not None else __import__("sys").argv[1:])])
    return int(args.func(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
