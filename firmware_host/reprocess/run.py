"""``reprocess_file``: one recording to a re-processed MCAP, the best estimate or the live stream again.

``mode="best"``: decode the raw channels, time the samples with the live clocks,
fuse offline in chunks (noise identified per chunk, RTS smoother, zero-phase
multipath split), modes over back-to-back windows; ``mode="exact"``: the
live processor over the raw channels (``midspan replay --mode exact``).
Arguments are plain values (paths, numbers), no global state: a Dask task
can call it.
"""
from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from threadpoolctl import threadpool_limits

from fusion.clipping import range_g, range_mps2
from fusion.errors import FusionError

from ..batch_gc import batch_gc
from ..datum import datum_from_metadata
from ..errors import MidspanError
from ..mcap_read import FileReport, expand_paths, metadata_records
from ..mcap_writer import REPROCESS_ZSTD_LEVEL
from ..recorded_config import NUMBER, PART, DamagedRecord, recorded
from ..recorder import Recorder, reprocessed_metadata
from .chunks import ChunkedFuser
from .inputs import InputDecoder
from .reads import ordered_reads
from .outputs import OutputWriter

MODES = ("best", "exact")


@dataclass
class ReprocessReport:
    """What a re-processing run did; ``as_dict()`` is JSON-ready."""

    source: list[str]
    out_path: str
    mode: str
    complete: bool = True  # every input file was read to its end
    cut: list[str] = field(default_factory=list)  # why reading stopped early, per file cut off
    warnings: list[str] = field(default_factory=list)
    raw_messages: int = 0
    samples: int = 0
    samples_fused: int = 0
    fixes: int = 0
    chunks: int = 0
    mode_windows: int = 0
    first_t_gps_ns: int | None = None
    last_t_gps_ns: int | None = None
    cpu_s: float = 0.0
    wall_s: float = 0.0

    @property
    def duration_s(self) -> float:
        if self.first_t_gps_ns is None or self.last_t_gps_ns is None:
            return 0.0
        return (self.last_t_gps_ns - self.first_t_gps_ns) * 1e-9

    def as_dict(self) -> dict:
        return dict(asdict(self), duration_s=self.duration_s)


def load_settings(meta: dict, config=None, warnings: list[str] | None = None):
    """The processor settings: ``config`` (a TOML path or a validated Config) or the recording's own
    (``meta``: its metadata records by name). A config's accelerometer part and rate are held to
    the recording's (:func:`hold_to_recording`), said in ``warnings``."""
    from ..processor import ProcessorSettings

    if config is None:
        from ..cli.replay import settings_from_metadata

        return settings_from_metadata(meta)
    if isinstance(config, (str, os.PathLike)):
        from ..config import load

        config = load(str(config))
    settings = ProcessorSettings.from_config(config)
    said = hold_to_recording(settings, meta)
    if warnings is not None:
        warnings.extend(said)
    return settings


def hold_to_recording(settings, meta: dict) -> list[str]:
    """The accelerometer's part, rate and range as the recording states them, whatever a
    configuration says: its counts are that part's LSBs at that range, read at that rate
    (another part's scale made a bias of 1e4 m/s^2, another rate dropped half the samples,
    another range moves the clipping test). What was changed, said; a recorded value that is
    damaged leaves the configuration's, said too."""
    said = []
    held = (("part", PART, settings.part),
            ("odr_hz", NUMBER, settings.odr_hz),
            ("range_g", NUMBER, range_g(settings.fusion.accel_range_mps2)))
    for key, kind, mine in held:
        try:
            v = recorded(meta, f"accel.{key}", kind)
        except DamagedRecord as exc:
            said.append(f"{exc}: the configuration's accel.{key} {mine!r} is used")
            continue
        if v is None or v == mine:  # (range_g gives the settings' range in g as it was given)
            continue
        said.append(f"the configuration's accel.{key} {mine!r} is not the recording's {v!r}: "
                    "the recording's is used (its samples were read so)")
        if key == "range_g":
            settings.fusion = replace(settings.fusion, accel_range_mps2=range_mps2(v))
        else:
            setattr(settings, key, v)
    return said


def _scale(meta: dict, settings) -> float:
    """m/s^2 per FIFO count: the settings' part at the recording's range (older files that state
    none ran at 2 g); a damaged recorded range gives way to the settings' (a configuration's,
    said by ``hold_to_recording``), with none there the refusal."""
    from ..cli.replay import scale_mps2_per_lsb

    try:
        g = recorded(meta, "accel.range_g", NUMBER)
    except DamagedRecord:
        g = range_g(settings.fusion.accel_range_mps2)
        if g is None:
            raise
    return scale_mps2_per_lsb(settings.part, 2.0 if g is None else g)


def replay_recorder(out: Path, paths: list[str], records: list, replay: dict, **recorder_kw):
    """The recorder of a re-processing's output (both modes), in a temporary folder beside
    ``out``: the source's metadata ``records`` (in file order) as ``reprocessed_metadata`` keeps
    them, with ``replay``'s items in its ``replay`` record, and the datum the box measured from
    when the recording started (the file's first datum record, not one the box added while
    recording). Returns (the folder, the recorder, that datum or None)."""
    tmp = Path(tempfile.mkdtemp(prefix=".replay-", dir=str(out.parent.resolve())))
    first = dict(reversed(records))
    start = {"datum": first["datum"]} if "datum" in first else {}
    rec = Recorder(tmp, metadata={**reprocessed_metadata(dict(records), paths, **replay), **start},
                   max_file_bytes=2**62, max_file_s=1e12, fsync=False, prefix="replay", zstd_level=REPROCESS_ZSTD_LEVEL,
                   **recorder_kw)
    return tmp, rec, datum_from_metadata(first)


def reading_errors(reports: list[FileReport]) -> str:
    """What stopped or skipped reading (a cut, damaged chunks), said after a refusal it may explain."""
    said = [r.error for r in reports if r.error]
    if not said:
        return ""
    return "; reading: " + "; ".join(said[:3]) + (f"; and {len(said) - 3} more file(s)" if len(said) > 3 else "")


def _move_out(tmp: Path, out: Path) -> None:
    files = sorted(tmp.glob("*.mcap"))
    if not files:
        shutil.rmtree(tmp, ignore_errors=True)
        raise MidspanError(f"re-processing wrote nothing to {out}")
    os.replace(files[0], out)
    shutil.rmtree(tmp, ignore_errors=True)


def reprocess_file(path, out_path, *, config=None, mode: str = "best", chunk_s: float | None = 1800.0,
                   overlap_s: float = 120.0, identify_noise: bool = True,
                   modes_every_s: float | None = None, identify_span_s: float | None = None,
                   sink=None, blas_threads: int | None = 1) -> ReprocessReport:
    """Re-process the recording ``path`` (a file, a folder of ``*.mcap`` or a list) into ``out_path``.

    ``config``: a TOML path or a validated Config (None: the recording's own).
    ``chunk_s``/``overlap_s``: the offline fusion's chunks (None: one chunk, all in memory).
    ``identify_noise``: identify the noise model per chunk (the profile is its prior).
    ``modes_every_s``: the mode windows' cadence in best mode (None: back to back, every
    ``modes.window_s``: ``outputs.best_modes_every_s``; the box's ``modes.every_s`` reproduces
    the live cadence).
    ``identify_span_s``: each chunk's noise identified on its last this many seconds
    (None: ``fusion.identify``'s default, 900 s).
    ``sink`` (best mode): a :class:`~firmware_host.reprocess.outputs.StreamSink` that gets the
    fused stream and the modes as they are made; with ``out_path=None`` no MCAP is written at
    all (the fleet's tables are built from the sink: nothing is encoded to be read back).
    ``blas_threads``: BLAS threads in best mode (None: the library's own). One, because
    the mode identification's SVDs are small: OpenBLAS's extra threads spin on them, and
    measured on 600 s at 125 Hz the whole run took 1.6x the CPU with them (per-core throughput
    is the goal; Dask's workers hold BLAS to one thread by themselves).
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, not {mode!r}")
    if mode == "exact" and (out_path is None or sink is not None):
        raise ValueError("mode 'exact' writes an MCAP (out_path) and takes no sink")
    paths = expand_paths(path)
    if not paths:
        raise MidspanError(f"{path}: no recording (no *.mcap files)")
    for p in paths:
        if not os.path.isfile(p):
            raise MidspanError(f"{p}: no such file")
    # best mode only: exact reproduces the box's numbers, so it keeps the library's threading
    limits = threadpool_limits(limits=int(blas_threads), user_api="blas") \
        if blas_threads is not None and mode == "best" else contextlib.nullcontext()
    with limits, batch_gc():
        return _reprocess(paths, out_path, config, mode, sink=sink, chunk_s=chunk_s, overlap_s=overlap_s,
                          identify_noise=identify_noise, modes_every_s=modes_every_s,
                          identify_span_s=identify_span_s)


def _reprocess(paths, out_path, config, mode, **kw) -> ReprocessReport:
    t_wall, t_cpu = time.monotonic(), time.process_time()
    records = metadata_records(paths[0])  # the summary's index, or a scan to a cut
    said: list[str] = []
    settings = load_settings(dict(records), config, said)
    out = None if out_path is None else Path(out_path)
    report = ReprocessReport([str(p) for p in paths], "" if out is None else str(out), mode)
    report.warnings.extend(said)
    reports: list[FileReport] = []
    if mode == "exact":
        from ..cli.replay import replay_exact

        report.raw_messages = replay_exact(paths, out, settings, reports)
    else:
        _best(paths, out, settings, records, reports, report, **kw)
    cut = [r for r in reports if not r.complete]
    report.complete = not cut
    report.cut = [r.error for r in cut]
    report.cpu_s = time.process_time() - t_cpu
    report.wall_s = time.monotonic() - t_wall
    return report


def _best(paths, out: Path | None, settings, records, reports, report: ReprocessReport, **kw) -> None:
    if out is not None:
        tmp, rec, datum = replay_recorder(out, paths, records, {"mode": "best"}, utc_clock=lambda: 0)
    else:
        tmp, rec, datum = None, None, datum_from_metadata(dict(reversed(records)))
    sink = kw["sink"]
    ok = False
    try:
        writer = OutputWriter(rec, settings, datum_m=None if datum is None else datum.height_m,
                              modes_every_s=kw["modes_every_s"], sink=sink)
        fuser = ChunkedFuser(settings.fusion, writer.fused, chunk_s=kw["chunk_s"], overlap_s=kw["overlap_s"],
                             identify_noise=kw["identify_noise"], prior=settings.fusion.sensor,
                             on_chunk=writer.chunk, identify_span_s=kw["identify_span_s"])

        def on_fix(f):
            writer.fix(f)
            fuser.push_fix(f.t_gps_ns, f.height_m, f.fix_type.gga_quality, f.sigma_v_m)

        dec = InputDecoder(settings, _scale(dict(records), settings), fuser.push_accel, on_fix,
                           on_leap=writer.set_leap_s)
        writer._first_rtk = lambda: dec.first_rtk_t_gps_ns
        writer.set_leap_s(dec.stats.leap_s)
        others = tuple(getattr(sink, "source_topics", ()) or ())
        for block in ordered_reads(paths, reports, other_topics=others,
                                   on_other=sink.source_message if others else None):
            dec.feed(*block)
        dec.finish()
        if not dec.stats.raw_messages:
            from ..cli.replay import RAW_TOPICS

            raise MidspanError(f"{paths[0]}: no raw channels ({', '.join(RAW_TOPICS)}) to re-process (a file "
                               "re-processed already keeps none)" + reading_errors(reports))
        if not dec.stats.samples_fused:
            raise MidspanError(f"{paths[0]}: no accelerometer sample could be timed in GPS time "
                               "(no PPS lock or receiver time in the recording?)" + reading_errors(reports))
        try:
            fuser.finish()
        except FusionError as exc:
            raise MidspanError(f"{paths[0]}: the recording's decoded inputs cannot be fused offline: {exc}") from None
        writer.close()
        ok = True
    except BaseException:
        if rec is not None:
            rec.close()
            shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        if ok and rec is not None:
            rec.close()
    if out is not None:
        _move_out(tmp, out)
    st = dec.stats
    report.raw_messages, report.samples, report.samples_fused = st.raw_messages, st.samples, st.samples_fused
    report.fixes, report.chunks, report.mode_windows = st.fixes, fuser.chunks, writer.mode_windows
    report.first_t_gps_ns, report.last_t_gps_ns = writer.first_t_gps_ns, writer.last_t_gps_ns
    if st.first_bad_frame:
        report.warnings.append(f"{st.bad_frames} receiver frame(s) failed their check and were skipped; "
                               f"the first: {st.first_bad_frame}")
    if fuser.unidentified_chunks:
        report.warnings.append(f"the noise model could not be identified on {fuser.unidentified_chunks} of "
                               f"{fuser.chunks} chunk(s) (too short or no fit): fused with the previous "
                               "chunk's model, or the configured profile")
    if st.refused_reads:
        report.warnings.append(f"{st.refused_reads} FIFO read(s) refused by the sample clock "
                               f"(last: {dec.timeline.last_refusal})")
