"""From the raw device values to everything the appliance publishes.

The processor takes exactly what the recorder keeps losslessly - FIFO
batches (``AccelBatch``), receiver bytes (``RawBytes``), PPS and DRDY edges
(``Edge``) - so the live appliance and ``midspan replay`` run the same code:

    RawBytes --decoder--> fixes, TIM-TP, leap s --> PpsClock labels, merger
    Edge (PPS) ---------> PpsClock
    AccelBatch ---------> SampleClock (GPS time per sample, gaps) --> merger
    merger (GPS-time order, bounded delay) --> OnlineFuser --> live stream
    live stream - datum (DatumStore, or learned) --> deflection
    live stream --> multipath split, window statistics, modes, alarms
                --> /fusion/state, /fusion/modes, /health, LiveState (Modbus)

Observers (:meth:`Processor.attach`) see the pipeline from outside without
being part of it: each FIFO read's released sample times with the tag the
read was given, and each published run of the fused stream. The simulation
scores against its truth that way (``firmware_host.sim_score``).

Every input is recorded before it is used. Time: each call passes the host
monotonic instant the value was read (``t_mono_ns``); the processor turns it
into GPS time with the PPS clock. Fusion runs on float seconds since
``t_ref_gps_ns`` (a whole GPS second before the first sample).
Not thread-safe: one loop owns it.
"""
from __future__ import annotations

import math
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from drivers.gnss.decode import StreamDecoder
from drivers.types import AccelBatch, Edge, FixType, GnssFix, LeapSeconds, RawBytes, TimePulse
from fusion.clipping import clipped_mask, range_mps2
from fusion.config import FusionConfig
from fusion.errors import FusionError
from fusion.initial import UpDirection
from fusion.mode_track import ModeTracker
from fusion.model import SENSOR_MODELS
from fusion.multipath import CausalSplitter
from fusion.online import OnlineFuser
from fusion.series import FusedSeries
from timesync.clock import PpsClock
from timesync.errors import TimeSyncError
from timesync.merge import StreamMerger
from timesync.sample_times import SampleClock
from timesync.gpstime import DEFAULT_LEAP_S
from timesync.gpstime import NS_PER_S as NS
from timesync.types import AccelRun, BatchTimes, FixItem, PhaseSource

from . import payload_kernels, schemas
from .alarms import AlarmEvaluator
from .datum import DatumLearner, DatumStore
from .health import DecoderWatch, DeviceHealth
from .health_record import HealthRecordRule
from .live_state import LiveState, WindowStats
from .processor_datum import DatumOutputs
from .noise_schedule import NoiseSchedule
from .processor_outputs import PeriodicOutputs
from .schedule import Every


class _Run(NamedTuple):
    """Consecutive samples held to be handed on together: GPS times and their values."""

    t_gps_ns: np.ndarray
    values: np.ndarray


def _joined(runs: list[_Run]) -> _Run:
    """Consecutive runs as one (a lone run as it is: the callers only read it)."""
    if len(runs) == 1:
        return runs[0]
    return _Run(np.concatenate([r.t_gps_ns for r in runs]), np.concatenate([r.values for r in runs]))


_RTK_TYPES = (FixType.RTK_FLOAT.value, FixType.RTK_FIXED.value)  # first_rtk_t_gps_ns's solution types


def _no_cpu_clock() -> float:
    """The CPU clock while ``Processor.account_cpu`` is off: no reading taken."""
    return 0.0


# The live fuser initialises bias and gravity on this much accelerometer data (the
# batch fusion on FusionConfig.init_window_s, 5 s): the live stream starts that much
# after the first timed sample, and SCADA waits for it; 3 s spans more than two
# periods of a 0.8 Hz mode, and the filter refines the bias from there.
LIVE_INIT_WINDOW_S = 3.0


@dataclass
class ProcessorSettings:
    odr_hz: float
    part: str = "adxl355"
    fusion: FusionConfig = field(default_factory=FusionConfig)
    merge_delay_s: float = 0.5
    leap_s: int = DEFAULT_LEAP_S  # until the receiver reports it
    i2c_clock_hz: float = 400_000.0  # the FIFO count is latched 10 clocks before a read returns
    stats_window_s: float = 60.0
    modes_window_s: float = FusionConfig.modes_window_s
    modes_every_s: float = FusionConfig.modes_every_s
    timesync_every_s: float = 1.0
    health_every_s: float = 1.0  # the report to the live page and Modbus (the recording's: the recorder's)
    snapshot_every_s: float = 0.1
    datum_learn_s: float = 0.0  # learn the datum over this much RTK-fixed data when none exists; 0 = no
    noise_every_s: float = 0.0  # re-identify the noise model this often (data s), 0 = never
    noise_window_s: float = 600.0  # ... from this much of the newest fused input
    noise_first_s: float = 0.0  # identify early, after this much data (and once the bias fits); 0 = not

    @classmethod
    def from_config(cls, cfg) -> "ProcessorSettings":
        """From a validated ``firmware_host.config.Config``."""
        f = FusionConfig(sensor=SENSOR_MODELS[cfg["fusion.sensor_profile"]],
                         lag_s=float(cfg["fusion.lag_s"]), block_s=float(cfg["fusion.block_s"]),
                         multipath_cutoff_hz=float(cfg["fusion.multipath_cutoff_hz"]),
                         gate_chi2=float(cfg["fusion.gate_chi2"]), init_window_s=LIVE_INIT_WINDOW_S,
                         accel_range_mps2=range_mps2(float(cfg["accel.range_g"])),
                         adapt_window_epochs=int(cfg["fusion.adapt_window_epochs"]),
                         adapt_confidence=float(cfg["fusion.adapt_confidence"]),
                         consistent_dt_s=float(cfg["fusion.consistent_dt_s"]),
                         clip_margin=float(cfg["fusion.clip_margin"]),
                         modes_fmax_hz=float(cfg["modes.fmax_hz"]))
        return cls(odr_hz=float(cfg["accel.odr_hz"]), part=cfg["accel.part"], fusion=f,
                   merge_delay_s=float(cfg["timesync.merge_delay_s"]), leap_s=int(cfg["timesync.leap_s"]),
                   i2c_clock_hz=float(cfg["accel.i2c_clock_hz"]),
                   datum_learn_s=float(cfg["datum.learn_s"]),
                   modes_window_s=float(cfg["modes.window_s"]), modes_every_s=float(cfg["modes.every_s"]),
                   noise_every_s=float(cfg["fusion.identify_every_s"]),
                   noise_window_s=float(cfg["fusion.identify_window_s"]),
                   noise_first_s=float(cfg["fusion.identify_first_s"]))


class Observer:
    """What watches the pipeline from outside (the simulation's scoring); each hook is optional.

    Hooks are called synchronously in the processor's loop and must not
    change what they are given.
    """

    def sample_times(self, bt: BatchTimes, tag: object) -> None:
        """The sample times released for one FIFO read, with the ``tag`` :meth:`Processor.on_accel` got."""

    def published(self, t_gps_ns: np.ndarray, series: FusedSeries, dynamic_m: np.ndarray) -> None:
        """One run of the published fused stream, its GPS times and its dynamic part."""


class Processor(PeriodicOutputs, DatumOutputs):
    def __init__(self, settings: ProcessorSettings, recorder=None, live: LiveState | None = None,
                 alarms: AlarmEvaluator | None = None, start_mono_ns: int | None = None,
                 datum: DatumStore | None = None, feed=None, archive=None, telemetry=None, decoder=None):
        self.s = settings
        self.rec = recorder
        self.archive = archive  # firmware_host.archive.Uploader (its status()), or None
        self.live = live
        self.feed = feed  # firmware_host.web.WebFeed: what the status page shows, or None
        self.telemetry = telemetry  # firmware_host.mqtt.telemetry.Telemetry: to the office, or None
        self._health_devices: dict = {}  # the device entries of the last /health, for the feed
        self.alarms = alarms or AlarmEvaluator()
        self.datum = datum if datum is not None else DatumStore()
        self._datum_seen = self.datum.current()  # the one the recording's metadata holds
        self.learner = DatumLearner(settings.datum_learn_s) if settings.datum_learn_s > 0 else None
        self.observers: list[Observer] = []
        self.clock = PpsClock()
        # the count's byte and the STOP: 10 clocks of the bus
        self.sample_clock = SampleClock(settings.odr_hz, self.clock,
                                        count_latch_lead_ns=int(round(10 * NS / settings.i2c_clock_hz)))
        # the receiver's decoder: a StreamDecoder (or one with its feed and counters: replay's
        # drivers.gnss.decode.ReadAheadDecoder over the recorded reads)
        self.decoder = decoder if decoder is not None else StreamDecoder(leap_s=settings.leap_s)
        self.merger = StreamMerger(int(settings.merge_delay_s * NS))
        self.fuser = OnlineFuser(settings.fusion, causal=False, keep_innovations=2000)
        from fusion.passes import warm_up

        warm_up()  # compile now, not on the first FIFO read
        payload_kernels.warm_up()
        # the configured profile is the prior of the identification, and the model until its first result
        self.noise = (NoiseSchedule(settings.noise_every_s, settings.noise_window_s, settings.fusion,
                                    prior=settings.fusion.sensor, first_s=settings.noise_first_s)
                      if settings.noise_every_s > 0 else None)
        self.splitter: CausalSplitter | None = None
        self.window: WindowStats | None = None
        self.t_ref_gps_ns: int | None = None
        self.up: np.ndarray | None = None  # unit vector of "up" in the sensor frame
        self._up = UpDirection(self.s.odr_hz)
        self.leap_s = settings.leap_s
        self.start_mono_ns = start_mono_ns
        self.now_mono_ns = 0
        self.now_gps_ns: int | None = None
        # modes: a bounded window of the live stream
        self._mode_t: deque[np.ndarray] = deque()
        self._mode_h: deque[np.ndarray] = deque()
        self._mode_n = 0
        self.modes: list = []  # the last window's modes (fusion.spectrum.Mode)
        self.mode_tracker = ModeTracker()  # the modes followed over windows; the alarm's and SCADA's
        self._mode_windows = 0  # the tracker's updates so far (processor_outputs._shown_modes)
        self._shown_key: tuple | None = None
        self._shown: tuple = ()
        # the periodic outputs, in the order they are checked at each step
        self._snap_every = Every(settings.snapshot_every_s)
        self._timesync_every = Every(settings.timesync_every_s)
        self._modes_every = Every(settings.modes_every_s, first_after_s=settings.modes_every_s)
        self._health_every = Every(settings.health_every_s)
        # which reports go into the recording: the recorder's cadence (recorder.health_every_s)
        # and every change; a sink without one (a test's list) gets the key's default
        self._health_record = (HealthRecordRule(recorder.health_every_s) if hasattr(recorder, "health_every_s")
                               else HealthRecordRule(10.0))
        self.last_fix: GnssFix | None = None
        self.last_height_fix: GnssFix | None = None  # the last fix with a height (published before fusion)
        self.first_fix_t_gps_ns: dict[str, int] = {}
        self.gnss_device_state: tuple[str, str] = ("ok", "")  # (state, reason) the appliance reported
        self.fix_types: Counter = Counter()  # epochs per solution type
        self.last_fix_mono_ns: int | None = None
        self.last_row: dict | None = None
        self.devices: dict[str, DeviceHealth] = {}
        self.heartbeat = 0
        # counters
        self.samples_in = 0
        self.samples_unsynced = 0  # read before GPS time was known: kept raw, not fused
        self.samples_fused = 0
        self.accel_clipped = 0  # samples at full scale on any axis (marked on /imu/accel)
        self.gap_samples = 0
        self.gap_events = 0
        self.fixes = 0
        self.fusion_errors = 0
        self._nis = deque(maxlen=600)
        self._pending_accel: deque[tuple] = deque()  # (accel, tag) of reads the sample clock holds back
        self.cpu_s = 0.0  # the processor's own CPU s, counted only with account_cpu (see there)
        self._cpu_clock = _no_cpu_clock
        # order in which raw inputs were processed, recorded with each so replay repeats it
        self.in_seq = 0
        self._edges_rejected_seen = 0
        self._decoder_watch = DecoderWatch()
        self._last_fused_t_gps_ns: int | None = None
        self.samples_overlapped = 0  # samples whose clock-corrected time fell behind the fused stream
        self.first_fused_t_gps_ns: int | None = None
        self._held: list[_Run] = []  # accelerometer runs not yet pushed
        self._accel_out: list[_Run] = []  # for /imu/accel, not yet written
        self._accel_out_ordered = True  # whether those runs follow each other in time

    @property
    def account_cpu(self) -> bool:
        """Whether :attr:`cpu_s` counts the CPU the processor's calls take (``benchmarks/soak.py``
        sets it). Off by default: a CPU-time reading is a system call (~1.8 us on the
        project's host, two per input: ~0.1 s of a 600 s replay's ~6.5), and nothing on the
        box reads it."""
        return self._cpu_clock is time.process_time

    @account_cpu.setter
    def account_cpu(self, on: bool) -> None:
        self._cpu_clock = time.process_time if on else _no_cpu_clock

    @property
    def first_rtk_t_gps_ns(self) -> int | None:
        """The receiver's first RTK float or fixed epoch (GPS ns), None before it."""
        f = self.first_fix_t_gps_ns
        times = [f[k] for k in _RTK_TYPES if k in f]
        return min(times) if times else None

    def attach(self, observer: Observer) -> None:
        """Let ``observer`` see the released sample times and the published stream."""
        self.observers.append(observer)

    # ------------------------------------------------------------------ inputs
    def on_accel(self, batch: AccelBatch, tag: object = None) -> None:
        """One FIFO read; ``tag`` comes back to the observers with its sample times.

        (The simulation tags each read with the twin's true conversion times.)
        """
        t0 = self._cpu_clock()
        self._tick(batch.t_mono_ns)
        self.in_seq += 1
        now = self._gps_or_none(batch.t_mono_ns)  # the read's GPS time: /imu/raw's log time, the merge's now
        if self.rec is not None:
            self.rec.write("/imu/raw", now, schemas.imu_raw(batch, in_seq=self.in_seq))
        self.samples_in += len(batch)
        self._pending_accel.append((np.asarray(batch.accel_mps2), tag))
        try:
            released = self.sample_clock.add_batch(len(batch), batch.t_mono_start_ns, batch.t_mono_ns,
                                                   overrun=batch.overrun, dropped_sets=batch.dropped_sets,
                                                   t_mono_count_ns=getattr(batch, "t_mono_count_ns", None))
        except TimeSyncError as exc:
            self._pending_accel.pop()
            self._device("timesync", "degraded", f"sample clock refused a FIFO read: {exc}")
            released = []
        for bt in released:
            accel3, tag = self._pending_accel.popleft()
            self._on_batch_times(bt, accel3, now)
            for o in self.observers:
                o.sample_times(bt, tag)
        self.cpu_s += self._cpu_clock() - t0

    def on_failed_read(self, t_mono_start_ns: int, t_mono_ns: int) -> None:
        """A FIFO read that failed: the samples it would have carried become a counted gap."""
        self.sample_clock.add_failed_read(int(t_mono_start_ns), int(t_mono_ns))

    def _on_batch_times(self, bt, accel3: np.ndarray, now_gps_ns: int | None) -> None:
        if len(accel3) != len(bt):
            raise RuntimeError(f"sample clock released {len(bt)} times for a batch of {len(accel3)}")
        for g in bt.gaps:
            self.gap_events += 1
            self.gap_samples += int(g.n_samples)
        # gravity's direction needs no sample times: learn it from the first reads, before
        # GPS time or the sample clock's phase is known, so that fusion does not wait for it
        self._learn_up(accel3)
        if bt.t_gps_ns is None or now_gps_ns is None or len(bt) == 0:
            self.samples_unsynced += len(bt)  # kept in /imu/raw; fused once time is known
            return
        if bt.phase_source is PhaseSource.NOMINAL:
            # the sample clock has no phase yet and may still assume the nominal
            # rate: its times can be tens of ms off (a part 2 % fast drifts 20 ms/s);
            # recorded, not fused, until it locks on FIFO read times or DRDY
            self.samples_unsynced += len(bt)
            self._record_accel(bt.t_gps_ns, accel3)
            return
        self._record_accel(bt.t_gps_ns, accel3)
        v = self._vertical(accel3)
        if v is None:
            self.samples_unsynced += len(bt)
            return
        try:
            self.merger.push_accel(bt.t_gps_ns, v, now_gps_ns, first_index=bt.first_index,
                                   gap_before=sum(int(g.n_samples) for g in bt.gaps) if bt.gaps else 0)
        except TimeSyncError as exc:
            self._device("timesync", "degraded", f"merge refused samples: {exc}")

    # /imu/accel is written with the fused run of the same samples, just before its
    # /fusion/state: the two time arrays are then the same bytes in the same chunk, and
    # zstd keeps one (measured, docs/storage.md: -44 MB a day at 125 Hz). Samples no run
    # takes (no GPS time yet, not fused) are written once they are this much older than
    # the newest, beyond the fused output's own delay (lag_s + block_s + merge_delay_s)
    record_accel_hold_s = 1.0

    def _record_accel(self, t_gps_ns: np.ndarray, accel3: np.ndarray) -> None:
        if self.rec is None:
            return
        if self._accel_out and t_gps_ns[0] <= self._accel_out[-1].t_gps_ns[-1]:
            self._accel_out_ordered = False  # (a refit moved the phase back: _write_accel's plain way)
        self._accel_out.append(_Run(t_gps_ns, accel3))
        f = self.s.fusion
        hold_ns = (f.lag_s + f.block_s + self.s.merge_delay_s + self.record_accel_hold_s) * NS
        if t_gps_ns[-1] - self._accel_out[0].t_gps_ns[0] >= hold_ns:
            self._write_accel()

    def _write_accel(self, upto_t_gps_ns: int | None = None) -> None:
        """Record the held samples as one /imu/accel message: those up to ``upto_t_gps_ns``
        (the last sample of the fused run about to be recorded), or all."""
        if not self._accel_out:
            return
        if upto_t_gps_ns is not None and self._accel_out_ordered:
            # the held runs in time order (each a read's, each increasing): the samples up to the
            # time are the runs that end by it and the head of the next, joined alone; the rest
            # stay as they are, not copied again at every run (~2 s of samples held, ~12 written)
            runs, i = self._accel_out, 0
            while i < len(runs) and runs[i].t_gps_ns[-1] <= upto_t_gps_ns:
                i += 1
            k = int(runs[i].t_gps_ns.searchsorted(upto_t_gps_ns, side="right")) if i < len(runs) else 0
            if i == 0 and k == 0:
                return
            taken = runs[:i]
            if k:
                r = runs[i]
                taken.append(_Run(r.t_gps_ns[:k], r.values[:k]))
                runs[i] = _Run(r.t_gps_ns[k:], r.values[k:])
            del runs[:i]
            t, a = _joined(taken)
        else:
            t, a = _joined(self._accel_out)
        if upto_t_gps_ns is None:
            self._accel_out = []
            self._accel_out_ordered = True
        elif not self._accel_out_ordered:
            k = int(t.searchsorted(upto_t_gps_ns, side="right"))
            if k == 0:
                return
            self._accel_out = [_Run(t[k:], a[k:])] if k < len(t) else []
            self._accel_out_ordered = not self._accel_out
            t, a = t[:k], a[:k]
        f = self.s.fusion
        # (the ufunc's reduce is .any(axis=1) without numpy's Python wrapper around it)
        clipped = np.logical_or.reduce(clipped_mask(a, f.accel_range_mps2, f.clip_margin), axis=1)
        n_clipped = int(np.count_nonzero(clipped))
        self.accel_clipped += n_clipped
        # (no samples clipped, the usual case: nothing for imu_accel to mark)
        self.rec.write("/imu/accel", int(t[0]), schemas.imu_accel(t, a, clipped if n_clipped else None))

    def on_gnss_bytes(self, raw: RawBytes) -> None:
        t0 = self._cpu_clock()
        self._tick(raw.t_mono_ns)
        for v in self.decoder.feed(raw.data, raw.t_mono_ns):
            if isinstance(v, RawBytes):
                self.in_seq += 1
                if self.rec is not None:
                    self.rec.write("/gnss/raw", self._gps_or_none(v.t_mono_ns),
                                   schemas.gnss_raw(v.t_mono_ns, v.data, v.source, in_seq=self.in_seq))
            elif isinstance(v, GnssFix):
                self._on_fix(v)
            elif isinstance(v, TimePulse):
                try:
                    self.clock.add_time_pulse(v.t_mono_ns, v.t_gps_pulse_ns)
                except TimeSyncError:
                    pass
            elif isinstance(v, LeapSeconds):
                if v.valid and v.leap_s != self.leap_s:
                    self.leap_s = v.leap_s
                    if self.rec is not None:
                        self.rec.set_leap_s(v.leap_s)
        self.cpu_s += self._cpu_clock() - t0

    def on_pps(self, edge: Edge) -> None:
        t0 = self._cpu_clock()
        self._tick(edge.t_mono_ns)
        accepted = self.clock.add_edge(edge.t_mono_ns)
        self.in_seq += 1
        if self.rec is not None:
            t_gps = self._gps_or_none(edge.t_mono_ns)
            self.rec.write("/pps", t_gps, schemas.pps(edge, t_gps, accepted=accepted, in_seq=self.in_seq))
        self.cpu_s += self._cpu_clock() - t0

    def on_drdy_mono(self, t_mono_ns) -> None:
        """DRDY edges of one poll (host monotonic ns), recorded and given to the sample clock."""
        t = np.asarray(t_mono_ns, dtype=np.int64)
        if len(t) == 0:
            return
        self.in_seq += 1
        if self.rec is not None:
            self.rec.write("/imu/drdy", self._gps_or_none(int(t[-1])), schemas.imu_drdy(t, self.in_seq))
        self.sample_clock.add_drdy(t)

    def set_device_health(self, name: str, state: str, reason: str = "", **extra) -> None:
        if name == "gnss":  # the receiver device's own state, which the fix's joins in /health
            self.gnss_device_state = (state, reason)
        self._device(name, state, reason, **extra)

    # --------------------------------------------------------------- internals
    def _device(self, name: str, state: str, reason: str = "", **extra) -> None:
        self.devices[name] = DeviceHealth(state, reason, extra)

    def _gps_or_none(self, t_mono_ns: int) -> int | None:
        return self.clock.gps_ns_or_none(int(t_mono_ns))

    def _tick(self, t_mono_ns: int) -> None:
        if t_mono_ns > self.now_mono_ns:
            self.now_mono_ns = int(t_mono_ns)
        if self.start_mono_ns is None:
            self.start_mono_ns = int(t_mono_ns)

    def _on_fix(self, fix: GnssFix) -> None:
        self.fixes += 1
        # when each solution type was first seen (GPS ns): "RTK float at t, fixed at t"
        self.first_fix_t_gps_ns.setdefault(fix.fix_type.value, int(fix.t_gps_ns))
        self.fix_types[fix.fix_type.value] += 1
        self.last_fix = fix
        self.last_fix_mono_ns = fix.t_mono_ns
        if fix.fix_type is not FixType.NONE and math.isfinite(fix.height_m):
            self.last_height_fix = fix
        if self.learner is not None:
            self.learner.on_fix(int(fix.t_gps_ns), fix.fix_type is FixType.RTK_FIXED)
        try:
            self.clock.add_epoch(fix.t_mono_ns, fix.t_gps_ns)
        except TimeSyncError:
            pass
        if self.rec is not None:
            self.rec.write("/gnss/fix", fix.t_gps_ns, schemas.gnss_fix(fix))
        now = self._gps_or_none(fix.t_mono_ns)
        if now is not None and fix.fix_type is not FixType.NONE and math.isfinite(fix.height_m):
            self.merger.push_fix(int(fix.t_gps_ns), fix, now)

    def _learn_up(self, a: np.ndarray) -> None:
        """"Up" in the sensor frame: the mean direction of gravity over the first second of samples."""
        self._up.add(a)
        self.up = self._up.up

    def _vertical(self, a: np.ndarray) -> np.ndarray | None:
        """Specific force along "up"; None until "up" is known."""
        return None if self.up is None else a @ self.up

    # Consecutive accelerometer runs are handed to the fuser together, up to the
    # next fix or this much data: each push has a fixed cost (array checks,
    # node building, a forward pass), and the merge releases one short run per
    # FIFO read. The fuser's output does not depend on how its input is cut.
    hold_accel_s = 0.1

    def _fuse_items(self, items) -> None:
        for it in items:
            if isinstance(it, AccelRun):
                if self.t_ref_gps_ns is None:
                    self.t_ref_gps_ns = (int(it.t_gps_ns[0]) // NS - 1) * NS
                t_gps, values = it.t_gps_ns, it.values
                if self._last_fused_t_gps_ns is not None and t_gps[0] <= self._last_fused_t_gps_ns:
                    # the sample clock moved its phase back at a refit, so the first
                    # samples of this run overlap the last one fused: they cannot be
                    # fused in order; counted, not hidden (and kept in /imu/raw)
                    keep = t_gps > self._last_fused_t_gps_ns
                    self.samples_overlapped += int((~keep).sum())
                    t_gps, values = t_gps[keep], values[keep]
                    if len(t_gps) == 0:
                        continue
                self._last_fused_t_gps_ns = int(t_gps[-1])
                self._held.append(_Run(t_gps, values))
                if t_gps[-1] - self._held[0].t_gps_ns[0] >= self.hold_accel_s * NS:
                    self._push_held()
            elif isinstance(it, FixItem):
                if self.t_ref_gps_ns is None:
                    continue
                self._push_held()
                f = it.fix
                g = ([(it.t_gps_ns - self.t_ref_gps_ns) * 1e-9], [f.height_m], [f.fix_type.gga_quality],
                     [np.nan if f.sigma_v_m is None else f.sigma_v_m])
                try:
                    self.fuser.push_gnss(*g)
                    if self.noise is not None:
                        self.noise.push_gnss(*g)
                except FusionError as exc:
                    self.fusion_errors += 1
                    self._device("fusion", "degraded", str(exc))

    def _push_held(self) -> None:
        """Give the fuser the accelerometer runs held so far, as one."""
        if not self._held:
            return
        t_gps, values = _joined(self._held)
        self._held = []
        t_s = (t_gps - self.t_ref_gps_ns) * 1e-9
        try:
            _, smooth = self.fuser.push_accel(t_s, values)
        except FusionError as exc:
            self.fusion_errors += 1
            self._device("fusion", "degraded", str(exc))
            return
        self.samples_fused += len(t_gps)
        if self.noise is not None:
            self.noise.push_accel(t_s, values)
        if len(smooth):
            self._publish(smooth)

    def _publish(self, s: FusedSeries) -> None:
        t_gps = self.t_ref_gps_ns + np.rint(s.time_s * 1e9).astype(np.int64)
        if self.first_fused_t_gps_ns is None:
            self.first_fused_t_gps_ns = int(t_gps[0])
        if self.splitter is None:
            fs = self.s.odr_hz
            self.splitter = CausalSplitter(fs, self.s.fusion.multipath_cutoff_hz)
            self.window = WindowStats(self.s.stats_window_s, fs)
        long, dyn = self.splitter.push(s.height_m)
        self.window.push(dyn)
        datum = self._datum_for(t_gps, s.height_m)
        # the splitter is linear and starts from its first input, so its slow part less the
        # datum is the slow part of the deflection: one filter, not two. The deflection itself
        # is that plus dynamic_m (the split is complementary), so it is not recorded twice.
        long_deflection = long - (math.nan if datum is None else datum.height_m)
        if self.rec is not None:
            self._write_accel(int(t_gps[-1]))  # the same samples' /imu/accel first (see _record_accel)
            self.rec.write("/fusion/state", int(t_gps[0]), schemas.fusion_state(
                t_gps, s.height_m, s.sigma_m, dyn, s.vel_mps, s.bias_mps2, 1.0 + s.scale,
                long_period_m=long, long_period_deflection_m=long_deflection))
        for o in self.observers:
            o.published(t_gps, s, dyn)
        self.last_row = {"t_gps_ns": int(t_gps[-1]), "height_m": float(s.height_m[-1]),
                         "dynamic_m": float(dyn[-1]), "long_period_m": float(long[-1]),
                         "vel_mps": float(s.vel_mps[-1]), "bias_mps2": float(s.bias_mps2[-1]),
                         "scale": 1.0 + float(s.scale[-1]), "sigma_m": float(s.sigma_m[-1])}
        if self.feed is not None:  # the status page's plot
            self.feed.series.push(t_gps, height_m=s.height_m, dynamic_m=dyn, long_period_m=long,
                                  deflection_m=long_deflection + dyn)
        # Before the receiver's first RTK solution the fused height follows stand-alone or
        # DGPS fixes (metres of noise, in every band): the mode window starts at it, so that
        # noise cannot swamp small modes. (Later outages and float spells stay in: there the
        # accelerometer carries the vibration, and the window is not restarted.)
        first_rtk = self.first_rtk_t_gps_ns
        start = len(s) if first_rtk is None else int(t_gps.searchsorted(first_rtk))
        if start < len(s):
            self._mode_t.append(t_gps[start:])
            self._mode_h.append(s.height_m[start:].copy())
            self._mode_n += len(s) - start
        keep = int(self.s.modes_window_s * self.s.odr_hz)
        while self._mode_t and self._mode_n - len(self._mode_t[0]) >= keep:
            self._mode_n -= len(self._mode_t.popleft())
            self._mode_h.popleft()

    # ------------------------------------------------------------------ stepping
    def step(self, t_mono_ns: int | None = None) -> None:
        """Deliver what the merge releases by now, and the periodic outputs."""
        t0 = self._cpu_clock()
        if t_mono_ns is not None:
            self._tick(t_mono_ns)
        now = self._gps_or_none(self.now_mono_ns)
        if now is None:
            self.cpu_s += self._cpu_clock() - t0
            return
        self.now_gps_ns = now
        self._fuse_items(self.merger.pop(now))
        if self.noise is not None and self.t_ref_gps_ns is not None:
            self._noise_step(now)
        self._periodic(now)
        self.cpu_s += self._cpu_clock() - t0

    def _noise_step(self, now: int) -> None:
        """Start a due identification, or apply a finished one (between two pushes: a block boundary)."""
        res = self.noise.poll((now - self.t_ref_gps_ns) * 1e-9)
        if res is None:
            if self.noise.last_error is not None:
                self._device("fusion", "degraded", self.noise.last_error)
                self.noise.last_error = None
            return
        self.fuser.set_noise_model(res.sensor, res.noise)
        if self.rec is not None:
            self.rec.write("/fusion/noise", now, schemas.fusion_noise(now, self.noise.last_window_s, res))

    def _periodic(self, now: int) -> None:
        if self._snap_every.due(now):
            self._snapshot(now)
        if self._timesync_every.due(now):
            self._timesync_state(now)
        if self._modes_every.due(now):
            self._update_modes(now)
        if self._health_every.due(now):
            self.poll_datum()
            self._health(now)

    # ------------------------------------------------------------------ the end
    def finish(self) -> None:
        """End of data: release everything held and smooth the tail."""
        self._fuse_items(self.merger.flush())
        self._push_held()
        if self.noise is not None:
            self.noise.close()  # a result now would change nothing still to come
        if self.fuser.ff is not None:
            tail = self.fuser.flush()
            if len(tail):
                self._publish(tail)
        if self.rec is not None:
            self._write_accel()  # what no fused run took (each run took its own samples first)
        if self.now_gps_ns is not None:
            self._update_modes(self.now_gps_ns)
            self._health(self.now_gps_ns, final=True)
