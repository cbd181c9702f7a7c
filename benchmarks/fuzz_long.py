"""The long fuzz run: every byte-level input of the appliance, each for a
given time, with the inputs tried and the distinct failures found per target.

    .venv/bin/python benchmarks/fuzz_long.py --seconds 60 [--targets gnss-stream,mcap-reader] [--seed 0]
                                             [--json fuzz.json]

The checks and generators are the CI fuzz tests' (tests/fuzz/targets.py,
tests/fuzz/strategies.py); here hypothesis runs them in batches of new seeds
until the time is up, without the CI profile's fixed inputs. A failure is
shrunk to a small input and reported once per distinct place (exception
type + the line it came from); the run goes on with the next batch. Exit
code 1 when any target failed.

Engine: hypothesis. atheris (coverage-guided) installs here from a wheel for
x86-64, but has none for aarch64 (the appliance's Raspberry Pi), so it
cannot be a project dependency; hypothesis also lets this run share its
structured generators (mutated real captures, recordings, Modbus frames)
with the CI tests.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import tempfile
import time
import traceback
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hypothesis import HealthCheck, Phase, given, seed, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from tests.fuzz import targets as T  # noqa: E402
from tests.fuzz.seeds import config_seeds, fuse_seeds, gnss_seeds  # noqa: E402
from tests.fuzz.strategies import (byte_inputs, chunking, mcap_chunk_mutated, mcap_record_offsets,  # noqa: E402
                                   mutated)


@dataclass
class Target:
    name: str
    what: str
    make: Callable  # resources -> (strategy, check(value))
    batch: int = 100  # examples per hypothesis run (slow targets: fewer)
    needs: tuple[str, ...] = ()


@dataclass
class Result:
    name: str
    inputs: int = 0
    seconds: float = 0.0
    batches: int = 0
    failures: dict = field(default_factory=dict)  # place -> {"error", "count", "input"}


def _gnss(_r):
    s = byte_inputs(gnss_seeds(), max_ops=16, max_random=2048).flatmap(chunking)
    return s, T.check_gnss_stream


def _adxl355(_r):
    from tests.fuzz.test_accel_fifo import WORDS

    return st.tuples(WORDS | st.binary(max_size=400), st.binary(max_size=9)), lambda v: T.check_adxl355_decode(*v)


def _adxl345(_r):
    return st.binary(max_size=600), T.check_adxl345_decode


def _read_fifo(_r):
    from tests.fuzz.test_accel_fifo import ERRNOS, POOL

    s = st.tuples(st.sampled_from(["adxl355", "adxl345"]), POOL,
                  st.dictionaries(st.integers(1, 60), ERRNOS, max_size=8), st.integers(1, 30), st.booleans())
    return s, lambda v: T.check_driver_hostile(*v)


def _config(_r):
    from tests.fuzz.test_config import MUTATED_TEXT, generated_toml

    return generated_toml() | MUTATED_TEXT | st.text(max_size=400), T.check_config_text


def _read_table(r):
    from tests.fuzz.test_fuse_io import csv_texts

    seeds = [fuse_seeds()[0][:800], b"time_s,height_m,quality,sigma_m\n1,2,3,4\n2,3,4,5\n"]
    s = csv_texts() | mutated(seeds, max_ops=12) | st.binary(max_size=600)
    return s, lambda v: T.check_read_table(v, r["folder"])


def _fuse_cli(r):
    g, a = fuse_seeds()
    return st.tuples(mutated([g], 6), mutated([a], 6)), lambda v: T.check_fuse_cli(v[0], v[1], r["folder"])


def _damaged(rec: bytes, ops: int):
    """Byte mutations of the file, or of the records inside one chunk (re-compressed, CRC right)."""
    return mutated([rec], max_ops=ops, hot=mcap_record_offsets(rec)) | mcap_chunk_mutated(rec, ops)


def _mcap(r):
    return _damaged(r["recording"], 8), lambda v: T.check_mcap_reader(v, r["folder"])


def _inspect(r):
    return _damaged(r["recording"], 6), lambda v: T.check_inspect_cli(v, r["folder"])


def _replay(r):
    return _damaged(r["recording"], 6), lambda v: T.check_replay_cli(v, r["folder"])


def _pdu(_r):
    from tests.fuzz.test_modbus_server import pdus

    return st.tuples(pdus() | st.binary(max_size=300), st.booleans()), lambda v: T.check_request_pdu_target(*v)


def _rtu(_r):
    from tests.fuzz.test_modbus_server import pdus

    s = st.binary(max_size=300) | st.builds(lambda u, p, x: T.rtu_frame(u, p) + x, st.integers(0, 255), pdus(),
                                             st.binary(max_size=16))
    return s, T.check_rtu_frame


def _tcp(r):
    from tests.fuzz.test_modbus_server import HOSTILE_TAILS, pdus

    s = st.tuples(st.lists(st.tuples(st.integers(0, 255), pdus().filter(lambda p: 1 <= len(p) <= 253)),
                           max_size=40), st.lists(st.integers(0, 12000), max_size=12), HOSTILE_TAILS)
    return s, lambda v: r["modbus"].check(*v)


TARGETS = [
    Target("gnss-stream", "StreamDecoder.feed: mutated captures in random chunks", _gnss),
    Target("adxl355-decode", "decode_fifo(raw, carry)", _adxl355),
    Target("adxl345-decode", "decode_sets(raw)", _adxl345),
    Target("accel-read-fifo", "ADXL355/345 read_fifo, hostile registers, failing transfers", _read_fifo, 50),
    Target("config-loads", "config.loads(text)", _config),
    Target("fuse-read-table", "fuse_io.read_table on fuzzed CSV", _read_table, needs=("folder",)),
    Target("fuse-cli", "midspan fuse on mutated GNSS/accel CSV", _fuse_cli, 20, ("folder",)),
    Target("mcap-reader", "iter_messages/summarize on mutated recordings and chunks", _mcap, 50, ("folder", "recording")),
    Target("inspect-cli", "midspan inspect on mutated recordings and chunks", _inspect, 20, ("folder", "recording")),
    Target("replay-cli", "midspan replay on mutated recordings and chunks", _replay, 10, ("folder", "recording")),
    Target("modbus-pdu-check", "check_request_pdu vs the spec", _pdu),
    Target("modbus-rtu-frame", "rtu_request_frame", _rtu),
    Target("modbus-tcp-server", "running ModbusExport, raw MBAP frames", _tcp, 50, ("modbus",)),
]


def _place(exc: BaseException) -> str:
    """Where a failure comes from: the exception type and the last frame in the project."""
    frames = traceback.extract_tb(exc.__traceback__)
    mine = [f for f in frames if str(ROOT) in f.filename and "/.venv/" not in f.filename] or frames
    f = mine[-1] if mine else None
    where = f"{os.path.relpath(f.filename, ROOT)}:{f.lineno}" if f else "?"
    deepest = frames[-1] if frames else None
    if deepest is not None and deepest is not f:
        where += f" (raised in {Path(deepest.filename).name}:{deepest.lineno})"
    return f"{type(exc).__name__} at {where}"


def run_target(t: Target, resources: dict, seconds: float, seed0: int, hang_s: float) -> Result:
    strategy, check = t.make(resources)
    res = Result(t.name)
    start = time.monotonic()
    end = start + seconds
    state = {"last": None}

    def body(value):
        res.inputs += 1
        state["last"] = value
        with T.time_bound(hang_s):
            check(value)

    while time.monotonic() < end:
        prop = settings(max_examples=t.batch, database=None, deadline=None, derandomize=False,
                        report_multiple_bugs=False, suppress_health_check=list(HealthCheck),
                        phases=(Phase.generate, Phase.shrink))(
            seed(seed0 * 1_000_003 + res.batches)(given(strategy)(body)))
        res.batches += 1
        try:
            prop()
        except (Exception, T.Hang) as exc:  # a failure, shrunk; the last input run is the small one
            key = _place(exc)
            f = res.failures.setdefault(key, {"error": f"{type(exc).__name__}: {str(exc)[:300]}",
                                              "count": 0, "input": repr(state["last"])[:600]})
            f["count"] += 1
    res.seconds = time.monotonic() - start
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="time per target (default 60 s)")
    ap.add_argument("--targets", help="comma-separated names (default: all): "
                                      + ", ".join(t.name for t in TARGETS))
    ap.add_argument("--seed", type=int, default=0, help="first hypothesis seed (the run is reproducible)")
    ap.add_argument("--hang-s", type=float, default=60.0, help="an input taking longer is a hang")
    ap.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    args = ap.parse_args(argv)
    chosen = TARGETS
    if args.targets:
        names = [n.strip() for n in args.targets.split(",") if n.strip()]
        unknown = sorted(set(names) - {t.name for t in TARGETS})
        if unknown:
            ap.error(f"unknown target(s) {', '.join(unknown)}")
        chosen = [t for t in TARGETS if t.name in names]
    # The code under test logs warnings for every hostile input it handles
    # (that is its job); the figures are what this run prints.
    logging.disable(logging.CRITICAL)
    # hypothesis warns when it prints a large failing input (a whole recording)
    warnings.filterwarnings("ignore", message="Generating overly large repr")
    needs = {n for t in chosen for n in t.needs}
    results: list[Result] = []
    with tempfile.TemporaryDirectory(prefix="midspan-fuzz-") as tmp:
        resources: dict = {"folder": os.path.join(tmp, "work")}
        os.makedirs(resources["folder"])
        if "recording" in needs:
            resources["recording"] = T.make_recording(os.path.join(tmp, "rec"), 12.0)
            print(f"seed recording: midspan simulate --scenario paper --duration 12 "
                  f"({len(resources['recording'])} bytes)", flush=True)
        if "modbus" in needs:
            resources["modbus"] = T.ModbusTarget(allow_writes=True)
        try:
            print(f"{'target':<20} {'inputs':>9} {'per s':>8} {'failures':>8}  what", flush=True)
            for t in chosen:
                r = run_target(t, resources, args.seconds, args.seed, args.hang_s)
                results.append(r)
                print(f"{r.name:<20} {r.inputs:>9} {r.inputs / r.seconds:>8.1f} {len(r.failures):>8}  {t.what}",
                      flush=True)
                for place, f in r.failures.items():
                    print(f"    FAIL {place} (x{f['count']}): {f['error']}\n         input: {f['input']}",
                          flush=True)
        finally:
            if "modbus" in resources:
                resources["modbus"].close()
    total = sum(r.inputs for r in results)
    failed = sum(len(r.failures) for r in results)
    print(f"{'total':<20} {total:>9} {'':>8} {failed:>8}  ({args.seconds:g} s per target, seed {args.seed})")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"seconds_per_target": args.seconds, "seed": args.seed,
                       "targets": [{"name": r.name, "inputs": r.inputs, "seconds": round(r.seconds, 1),
                                    "batches": r.batches, "failures": r.failures} for r in results]},
                      fh, indent=2)
            fh.write("\n")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
