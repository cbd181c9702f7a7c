"""``midspan replay IN.mcap --out OUT.mcap [--mode best|exact] [--config FILE]``: re-run time sync
and fusion from the raw channels of a recording.

``--mode best`` (the default): the best estimate from the whole file: the raw
channels decoded, the samples timed by the live clocks, the offline fusion
(noise identified, RTS smoother, zero-phase multipath split) in chunks, the
modes over windows as the box does (``firmware_host.reprocess``,
``docs/reprocess.md``). ``--mode exact``: the live stream again, as follows.

The raw inputs (``/imu/raw`` register counts, ``/gnss/raw`` receiver bytes,
``/pps`` and ``/imu/drdy`` edges) are fed to the same processor the live
appliance runs, in the order they were read (host monotonic time). With the
recorded configuration the fused state comes out as it was recorded; with
another ``--config`` (or ``--lag-s``) it is re-processed.
"""
from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from drivers.gnss.decode import ReadAheadDecoder, StreamDecoder
from drivers.types import AccelBatch, Edge, RawBytes
from fusion.config import FusionConfig
from fusion.model import SENSOR_MODELS

from .. import schemas
from ..batch_gc import batch_gc
from ..errors import ConfigError, MidspanError
from ..datum import DatumStore
from ..mcap_read import FileReport, RecordedBatch, expand_paths, iter_messages, metadata_records, read_metadata
from ..processor import Processor, ProcessorSettings
from . import args as kinds

RAW_TOPICS = ("/imu/raw", "/gnss/raw", "/pps", "/imu/drdy")


def add_parser(sub) -> None:
    p = sub.add_parser("replay", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input", metavar="IN.mcap", nargs="+", type=kinds.mcap_input, help="recording file(s) or folder")
    p.add_argument("--out", metavar="OUT.mcap", required=True, type=kinds.output_file)
    p.add_argument("--config", metavar="FILE", type=kinds.toml_file, help="TOML configuration to re-process with")
    p.add_argument("--mode", choices=("best", "exact"), default="best",
                   help="best: the best estimate from the whole file (offline smoother; default); "
                        "exact: the live processor again (reproduces the recorded stream)")
    p.add_argument("--lag-s", type=kinds.non_negative_float, help="override the live smoother's lag (exact mode)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=main)


def settings_from_metadata(meta: dict) -> ProcessorSettings:
    """The processor settings the recording states (``recorded_config``): the whole flat
    configuration of `midspan run`, validated as a file would be, or the older short keys with the
    settings' own defaults for the rest. A damaged or missing value is refused, naming the key."""
    from fusion.clipping import range_mps2

    from ..recorded_config import INTEGER, NUMBER, PART, TEXT, recorded

    cfg = meta.get("config") or {}
    try:
        if "accel.odr_hz" in cfg:  # recorded by `midspan run`: the flat configuration, JSON values
            from ..config import _nest, validate

            flat = {k: recorded(meta, k, lambda v: v) for k in cfg if not k.startswith("_")}
            return ProcessorSettings.from_config(validate(_nest(flat), "recorded configuration"))
        odr_hz = recorded(meta, "accel.odr_hz", NUMBER)
        if odr_hz is None:
            raise ConfigError("the recording's configuration metadata is incomplete (no accel.odr_hz)")
        given = {}
        for name, key, kind in (("part", "accel.part", PART), ("merge_delay_s", "timesync.merge_delay_s", NUMBER),
                                ("leap_s", "timesync.leap_s", INTEGER), ("i2c_clock_hz", "accel.i2c_clock_hz", NUMBER)):
            v = recorded(meta, key, kind)
            if v is not None:
                given[name] = v
        profile = recorded(meta, "fusion.sensor_profile", TEXT) or "adxl355"
        if profile not in SENSOR_MODELS:
            raise ConfigError(f"the recording's fusion profile {profile!r} is not one of {', '.join(SENSOR_MODELS)}")
        range_g = recorded(meta, "accel.range_g", NUMBER)
        return ProcessorSettings(
            odr_hz=odr_hz, **given,
            fusion=FusionConfig(sensor=SENSOR_MODELS[profile], accel_range_mps2=range_mps2(range_g)))
    except ConfigError as exc:
        raise ConfigError(f"{exc}; give --config FILE") from None
    except (KeyError, ValueError) as exc:
        raise ConfigError(f"the recording's configuration metadata is incomplete or damaged ({exc}); "
                          "give --config FILE") from None


def scale_mps2_per_lsb(part: str, range_g: float) -> float:
    """m/s^2 per count, from the drivers' register maps (the FIFO counts are lossless); a part or
    range the drivers do not have is refused (a recording that states one is damaged)."""
    from drivers.accel import regmap

    if part == "adxl355":
        lsb = regmap.ADXL355_LSB_PER_G.get(range_g)
        if lsb is None:
            raise ConfigError(f"the recording's accelerometer range {range_g:g} g is not one of the adxl355's "
                              f"({', '.join(f'{r:g}' for r in sorted(regmap.ADXL355_LSB_PER_G))} g)")
        return regmap.G0_MPS2 / lsb
    if part == "adxl345":
        return regmap.G0_MPS2 / regmap.ADXL345_FULL_RES_LSB_PER_G
    from drivers.accel import PARTS

    raise ConfigError(f"the recording's accelerometer part {part!r} is not one the drivers read ({', '.join(PARTS)})")


def raw_items(paths: list[str], reports: list[FileReport]):
    """The raw inputs in read order: (t_mono_ns, topic, payload, log time). A recorded batch of
    reads (``raw_batches``) is taken as arrays (``reprocess.reads.from_batch``: the counts of all
    its reads as one array, the DRDY edges decoded once), its reads as tuples: ``/imu/raw``
    (t_mono_start_ns, t_mono_ns, counts, overrun, part, odr_hz, temperature_c, dropped_sets,
    t_mono_count_ns), ``/gnss/raw`` (t_mono_ns, bytes, source), ``/imu/drdy`` the edges (host
    monotonic ns); a per-read message (recordings before the batches, ``/pps``) as its dict,
    a DRDY one as its edges."""
    from ..reprocess.reads import from_batch

    items = []
    order = {"/imu/raw": 0, "/imu/drdy": 1, "/gnss/raw": 2, "/pps": 3}
    # in file order (the batches' reads are in read order; sorted below by their in_seq)
    for m in iter_messages(paths, topics=RAW_TOPICS, reports=reports, columns=RAW_TOPICS):
        if isinstance(m, RecordedBatch):
            if len(m.columns):
                _batch_items(m, from_batch(m), order[m.topic], items)
            continue
        d = m.data
        # the live processing order when recorded (in_seq), else the read order
        seq = d.get("in_seq")
        if m.topic == "/imu/drdy":
            edges = schemas.drdy_times(d)
            key = int(edges[-1]) if len(edges) else 0
            d = edges
        else:
            key = int(d["t_mono_ns"])
        items.append(((seq if seq is not None else key), order[m.topic], len(items), key, m.topic, d,
                      m.log_time_ns))
    items.sort()
    return [(key, topic, d, log_ns) for (_s, _o, _i, key, topic, d, log_ns) in items]


def _batch_items(b: RecordedBatch, r, code: int, items: list) -> None:
    """The reads of one recorded batch (``r``: its ``RawReads``) as raw_items' entries."""
    topic, n0 = b.topic, len(items)
    keys, logs = r.key.tolist(), r.log_ns.tolist()
    if topic == "/imu/raw":
        c = b.columns
        part = c.strs.get("part")
        odr = c.floats["odr_hz"].tolist() if "odr_hz" in c.floats else [None] * len(r)
        temp = [None if x != x else x for x in c.floats["temperature_c"].tolist()] \
            if "temperature_c" in c.floats else [None] * len(r)
        v = r.values
        reads = [(s, t, v[lo:hi], bool(ov), part, f, tc_, int(ds), tc)
                 for (t, lo, hi, s, tc, ov, ds), f, tc_ in zip(r.rows, odr, temp)]
    elif topic == "/gnss/raw":
        source, v = b.columns.strs.get("source"), r.values
        reads = [(t, v[lo:hi], source) for t, lo, hi in r.rows]
    else:  # /imu/drdy
        v = r.values
        reads = [v[lo:hi] for _t, lo, hi in r.rows]
    items.extend((k, code, n0 + i, row[0], topic, d, lg)
                 for i, (k, row, d, lg) in enumerate(zip(keys, r.rows, reads, logs)))


def main(args) -> int:
    paths = expand_paths(args.input)
    for p in paths:
        if not os.path.exists(p):
            raise MidspanError(f"{p}: no such file")
    clash = kinds.overwrite_clash([("--out", args.out)], [("input", p) for p in paths])
    if clash:
        raise MidspanError(clash)
    one_box(paths)
    if args.mode == "best":
        if args.lag_s is not None:
            raise ConfigError("--lag-s is the live smoother's: it applies to --mode exact only")
        from ..reprocess import reprocess_file

        rep = reprocess_file(paths, args.out, config=args.config, mode="best")
        if not args.quiet:
            print(f"re-processed {rep.raw_messages} raw messages from {len(paths)} file(s) (best estimate: "
                  f"{rep.samples_fused} samples, {rep.chunks} chunk(s), {rep.mode_windows} mode windows) "
                  f"in {rep.wall_s:.1f} s -> {args.out}"
                  + (f"; {len(rep.cut)} file(s) were cut off and read up to the cut" if rep.cut else ""))
            for w in rep.warnings:
                print(f"  warning: {w}")
        return 0
    from ..reprocess.run import load_settings

    said: list[str] = []  # a --config's part or rate held to the recording's
    settings = load_settings(read_metadata(paths[0]), args.config, said)
    for w in said:
        print(f"  warning: {w}", file=sys.stderr)
    if args.lag_s is not None:
        settings.fusion = settings.fusion.with_(lag_s=args.lag_s)
    reports: list[FileReport] = []
    t0 = time.monotonic()
    n = replay_exact(paths, Path(args.out), settings, reports, progress=not args.quiet)
    if not args.quiet:
        if sys.stderr.isatty():
            sys.stderr.write("\r")
        cut = [r for r in reports if not r.complete]
        print(f"replayed {n} raw messages from {len(paths)} file(s) in {time.monotonic() - t0:.1f} s -> {args.out}"
              + (f"; {len(cut)} file(s) were cut off and read up to the cut" if cut else ""))
    return 0


def one_box(paths: list[str]) -> None:
    """Refuse recordings of more than one box (the ``box.id`` each states): their raw reads
    would be merged into one stream, as if one box had read them all."""
    if len(paths) < 2:
        return
    from ..fleet.tables import recording_info

    boxes: dict[str, list[str]] = {}
    for p in paths:
        box = recording_info(p, fallback_box="").box_id
        if box != "unknown":
            boxes.setdefault(box, []).append(p)
    if len(boxes) > 1:
        said = "; ".join(f"{b}: {', '.join(ps[:2])}{' ...' if len(ps) > 2 else ''}" for b, ps in boxes.items())
        raise MidspanError(f"the recordings are of {len(boxes)} boxes ({said}): replay one box's files at a time "
                           "(fleet reprocess takes many boxes)")


def recorded_flush(meta: dict) -> dict:
    """The chunk period the box recorded with, as the replay recorder's ``flush_s`` (the recording's
    ``midspan`` record: its ``recorder.flush_s``, 2 s by default); none where the recording does not
    say (the recorder's own default, 1 s). The box's period rather than the recorder's default: half
    the chunks and batches, each with its fixed cost (the recorder fed a 600 s replay's writes at
    125 Hz: 0.43 CPU s against 0.53), and a file 9 % smaller; the messages read back are the same."""
    from ..recorded_config import DamagedRecord, recorded_own

    try:
        flush_s = recorded_own(meta, "flush_s")
    except DamagedRecord:  # (only the chunking is at stake: the recorder's default, as with none)
        return {}
    return {"flush_s": flush_s} if flush_s is not None and 0 < flush_s < math.inf else {}


def read_ahead_decoder(items: list, settings: ProcessorSettings) -> ReadAheadDecoder | None:
    """The processor's receiver decoder over the recording's receiver reads, decoded a block at a
    time (the values and counters read by read as the box's decoder had them), or None (the
    processor's own) where a read is a per-read message (recordings before the batches)."""
    reads = []
    for _t, topic, d, _l in items:
        if topic == "/gnss/raw":
            if type(d) is not tuple:
                return None
            reads.append((d[0], d[1]))
    return ReadAheadDecoder(StreamDecoder(leap_s=settings.leap_s), reads)


def replay_exact(paths: list[str], out: Path, settings: ProcessorSettings, reports: list[FileReport], *,
                 progress: bool = False) -> int:
    """The live processor over the raw channels of ``paths`` into ``out``; the raw messages replayed.

    A batch run: the cyclic collector relaxed for it (``batch_gc``), as ``reprocess_file``
    relaxes it (``midspan replay --mode exact`` comes here directly)."""
    with batch_gc():
        return _replay_exact(paths, out, settings, reports, progress)


def _replay_exact(paths: list[str], out: Path, settings: ProcessorSettings, reports: list[FileReport],
                  progress: bool) -> int:
    records = metadata_records(paths[0])
    meta = dict(records)
    try:
        items = raw_items(paths, reports)
    except (KeyError, TypeError, ValueError) as exc:  # as in inspect: a malformed payload
        raise MidspanError(f"{paths[0]}: a raw message lacks a field or has a bad value "
                           f"({type(exc).__name__} {exc})") from None
    from ..reprocess.run import _scale, reading_errors, replay_recorder

    if not items:
        raise MidspanError(f"{paths[0]}: no raw channels ({', '.join(RAW_TOPICS)}) to replay" + reading_errors(reports))

    scale = _scale(meta, settings)
    out = Path(out)
    leap = settings.leap_s
    last_log = [0]
    # (the datum learned again if the recording had none)
    tmp, rec, datum = replay_recorder(out, paths, records, {}, leap_s=leap, utc_clock=lambda: last_log[0],
                                      # chunks paced by the recording's time, not this host's: the same
                                      # file however fast the replay runs (the host clock cut chunks by load)
                                      clock=lambda: last_log[0], **recorded_flush(meta))
    proc = Processor(settings, rec, datum=DatumStore(None, datum), decoder=read_ahead_decoder(items, settings))
    n = len(items)
    try:
        for k, (t_mono, topic, d, log_ns) in enumerate(items):
            last_log[0] = log_ns  # the log time of what has no GPS time yet: as recorded
            if topic == "/imu/raw":
                if type(d) is tuple:  # a read of a recorded batch (raw_items)
                    s, e, counts, overrun, part, odr, temp, dropped, tc = d
                    # absent part or rate: the settings', as for a per-read message below
                    batch = AccelBatch(s, e, counts, counts.astype(np.float64) * scale, overrun,
                                       settings.part if part is None else part,
                                       settings.odr_hz if odr is None else odr, temp, dropped, t_mono_count_ns=tc)
                else:
                    counts = schemas.imu_raw_counts(d)
                    tc = d.get("t_mono_count_ns")
                    batch = AccelBatch(int(d["t_mono_start_ns"]), int(d["t_mono_ns"]), counts,
                                       counts.astype(np.float64) * scale, bool(d["overrun"]),
                                       d.get("part", settings.part), float(d.get("odr_hz", settings.odr_hz)),
                                       d.get("temperature_c"), int(d.get("dropped_sets", 0)),
                                       t_mono_count_ns=None if tc is None else int(tc))
                proc.on_accel(batch)
            elif topic == "/gnss/raw":
                if type(d) is tuple:
                    proc.on_gnss_bytes(RawBytes(*d))
                else:
                    proc.on_gnss_bytes(RawBytes(int(d["t_mono_ns"]), schemas.raw_bytes_data(d),
                                                d.get("source", "gnss")))
            elif topic == "/pps":
                proc.on_pps(Edge(int(d["t_mono_ns"]), int(d.get("line_offset", 0)),
                                 int(d.get("global_seqno", 0)), int(d["line_seqno"]), bool(d.get("rising", True))))
            elif topic == "/imu/drdy":
                proc.on_drdy_mono(d)  # the edges raw_items decoded
            proc.step(t_mono)
            if progress and k % 2000 == 0 and sys.stderr.isatty():
                sys.stderr.write(f"\r  replay {100.0 * k / n:5.1f} %")
                sys.stderr.flush()
        proc.finish()
    except (KeyError, TypeError, ValueError) as exc:
        # a raw message lacking a field or holding a wrong type: one clear line,
        # and no half-written replay folder left behind
        rec.close()
        shutil.rmtree(tmp, ignore_errors=True)
        raise MidspanError(f"{paths[0]}: raw message {k + 1} of {n} ({topic}) cannot be replayed: "
                           f"{type(exc).__name__} {exc}") from None
    finally:
        rec.close()
    files = sorted(tmp.glob("*.mcap"))
    if not files:
        shutil.rmtree(tmp, ignore_errors=True)
        raise MidspanError(f"replay wrote nothing to {out}")
    os.replace(files[0], out)
    shutil.rmtree(tmp, ignore_errors=True)
    return n
