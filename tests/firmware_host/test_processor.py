"""The processor: its periodic outputs, its observer hooks, and scoring kept outside it."""
from __future__ import annotations

import argparse
import threading

import numpy as np
import pytest

from firmware_host.cli import simulate as cs
from firmware_host import sample_schemas, schemas
from firmware_host.compose import build_box
from firmware_host.mcap_read import iter_messages
from firmware_host.processor import Observer
from firmware_host.schedule import Every
from firmware_host.sim_score import SimScore

from timesync.gpstime import NS_PER_S as NS

# the tests that read the module's one scored run: one xdist group, so that under
# `pytest -n` (--dist loadgroup) they run on one worker and the run is made once
SCORED_RUN = pytest.mark.xdist_group("processor-scored")


# ---------------------------------------------------------------- Every

def test_every_is_due_at_its_first_call_then_one_period_after_each_due_instant():
    e = Every(0.5)
    t0 = 7 * NS
    assert e.due(t0)
    assert not e.due(t0 + NS // 2 - 1)
    assert e.due(t0 + NS // 2)
    # a late check moves the schedule: no burst of catch-up instants
    late = t0 + 3 * NS
    assert e.due(late) and not e.due(late + 1) and not e.due(late + NS // 2 - 1)
    assert e.due(late + NS // 2)


def test_every_can_start_one_delay_later():
    e = Every(10.0, first_after_s=10.0)
    assert not e.due(0) and not e.due(10 * NS - 1)
    assert e.due(10 * NS) and not e.due(15 * NS) and e.due(20 * NS)


@pytest.mark.parametrize("period", [0.0, -1.0, float("nan")])
def test_every_refuses_a_period_that_is_not_positive(period):
    with pytest.raises(ValueError, match="period_s must be > 0"):
        Every(period)


# ---------------------------------------------------------------- observers on a run

class Watcher(Observer):
    """Records what the hooks are given."""

    def __init__(self) -> None:
        self.tags: list = []
        self.batch_lengths: list[int] = []
        self.published_n = 0
        self.published_t: list[np.ndarray] = []

    def sample_times(self, bt, tag) -> None:
        self.tags.append(tag)
        self.batch_lengths.append(len(bt))

    def published(self, t_gps_ns, series, dynamic_m) -> None:
        assert len(t_gps_ns) == len(series) == len(dynamic_m)
        self.published_n += len(t_gps_ns)
        self.published_t.append(np.asarray(t_gps_ns).copy())


def _run(tmp_path, duration_s: float = 25.0, *, score: bool, tag_reads: bool = False):
    ns = argparse.Namespace(scenario="paper", duration=duration_s, seed=3, out=str(tmp_path), realtime=False,
                            summary_json=None, motion=None, gnss_replay=None, odr_hz=None, gnss_hz=None,
                            fault=[], modbus_port=0, no_modbus=True, tick_ms=None, quiet=True)
    cfg, backend, duration = cs.build(ns)
    box = build_box(cfg, backend, live=False, modbus=False)
    proc = box.proc
    if not score:  # a processor with no scorer: what `run` on real devices builds
        proc.observers.clear()
    watcher = Watcher()
    proc.attach(watcher)
    read_sizes = []
    if tag_reads:
        on_accel = proc.on_accel

        def tagged(batch, tag=None):
            read_sizes.append(len(batch))
            on_accel(batch, len(read_sizes) - 1)  # the k-th read is tagged k
        proc.on_accel = tagged
    try:
        box.run(threading.Event(), duration)
    finally:
        box.close()
    return proc, watcher, box.rec, read_sizes


@pytest.fixture(scope="module")
def scored(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("scored"), score=True)


@SCORED_RUN
def test_score_is_what_the_recording_shows(scored):
    proc, watcher, rec, _ = scored
    score = SimScore.of(proc)
    assert score is not None and score.err_n == watcher.published_n > 0
    fused, truth = {}, {}
    for m in iter_messages(rec.files, topics=("/fusion/state", "/sim/truth")):
        (fused if m.topic == "/fusion/state" else truth).update(zip(m.data["t_gps_ns"], m.data["height_m"]))
    assert fused.keys() == truth.keys() and len(fused) == score.err_n
    e = np.array([fused[t] - truth[t] for t in fused])
    # the recording rounds heights to the micrometre; the score uses the full values
    assert np.sqrt(np.mean(e * e)) == pytest.approx(score.summary()["fused_rms_m"], abs=2e-6)
    # a real score, not a placeholder (the receiver is float until RTK converges: centimetres)
    assert 0 < score.summary()["fused_rms_m"] < 0.1
    te = score.summary()["sample_time_error_us"]
    assert te["samples"] > 0 and 0 < te["rms"] < 1000 and te["max"] >= te["rms"]


@SCORED_RUN
def test_published_runs_cover_the_fused_stream_once_in_order(scored):
    proc, watcher, _, _ = scored
    t = np.concatenate(watcher.published_t)
    assert len(t) == proc.samples_fused and np.all(np.diff(t) > 0)


def test_sample_times_come_back_with_the_tag_of_their_read(tmp_path):
    proc, watcher, _, read_sizes = _run(tmp_path, 12.0, score=False, tag_reads=True)
    assert SimScore.of(proc) is None
    # every read that the sample clock released, in order, with its own size
    assert watcher.tags == list(range(len(watcher.tags))) and len(watcher.tags) >= len(read_sizes) - 2
    assert watcher.batch_lengths == read_sizes[:len(watcher.tags)]


def test_without_a_scorer_nothing_is_scored_or_recorded_as_truth(tmp_path):
    proc, watcher, rec, _ = _run(tmp_path, 25.0, score=False)
    assert watcher.published_n > 0
    topics = {m.topic for m in iter_messages(rec.files)}
    assert "/fusion/state" in topics and "/sim/truth" not in topics
    assert not hasattr(proc, "err_sum2") and not hasattr(proc, "truth")


# ---------------------------------------------------------------- payloads

def test_periodic_payloads_match_their_schemas():
    jsonschema = pytest.importorskip("jsonschema")
    from fusion.spectrum import Mode

    modes = [Mode(freq_hz=2.0, amplitude=0.003, snr_db=20.0), Mode(freq_hz=5.0, amplitude=0.001, snr_db=12.0)]
    p = schemas.fusion_modes(10 * NS, 300.0, modes)
    assert p["freq_hz"] == [2.0, 5.0] and p["mode1_hz"] == 2.0
    jsonschema.validate(p, schemas.json_schema("/fusion/modes"))
    assert schemas.fusion_modes(10 * NS, 300.0, [])["mode1_hz"] is None
    h = schemas.health(10 * NS, "degraded", {"gnss": {"state": "degraded", "reason": "fix rtk_float"}},
                       dropped_samples=3, recorder_dropped=None, alarms={})
    jsonschema.validate(h, schemas.json_schema("/health"))
    assert h["dropped_samples"] == 3 and h["recorder_dropped"] is None


# ---------------------------------------------------------------- the mode window

def test_the_mode_window_starts_at_the_receivers_first_rtk_solution():
    """Before it the fused height follows stand-alone fixes; after it nothing restarts the window."""
    from firmware_host.processor import Processor, ProcessorSettings
    from fusion.series import FusedSeries

    odr = 100.0
    p = Processor(ProcessorSettings(odr_hz=odr))
    p.t_ref_gps_ns = 1_000 * NS

    def run(t0_s: float, n: int, sigma: float = 0.005) -> FusedSeries:
        t = t0_s + np.arange(n) / odr
        z = np.zeros(n)
        return FusedSeries(t, 0.01 * np.sin(2 * np.pi * 2.0 * t), z, z, z, z, np.full(n, sigma))

    p._publish(run(0.0, 500, sigma=1.2))  # single fixes: no RTK yet
    assert p._mode_n == 0
    p.first_fix_t_gps_ns["rtk_float"] = p.t_ref_gps_ns + int(7.5 * NS)  # the first float epoch, inside the next run
    p._publish(run(5.0, 500))
    assert p._mode_n == 250 and p._mode_t[0][0] == p.first_rtk_t_gps_ns
    p._publish(run(10.0, 300, sigma=0.8))  # an outage later: the accelerometer carries the vibration
    assert p._mode_n == 550


# ---------------------------------------------------------------- clipping

def test_samples_at_full_scale_are_marked_on_imu_accel_and_counted_for_health():
    jsonschema = pytest.importorskip("jsonschema")
    from firmware_host.config import default
    from firmware_host.processor import Processor, ProcessorSettings
    from fusion.model import G0_MPS2

    class Sink:
        def __init__(self):
            self.msgs = []

        def write(self, topic, t, payload):
            self.msgs.append((topic, payload))

    settings = ProcessorSettings.from_config(default().with_(accel__range_g=2))
    assert settings.fusion.accel_range_mps2 == pytest.approx(2 * G0_MPS2)
    sink = Sink()
    p = Processor(settings, recorder=sink)
    n = 20
    t = 1_000 * NS + np.arange(n, dtype=np.int64) * (NS // 100)
    a = np.tile([0.0, 0.0, G0_MPS2], (n, 1))
    a[5, 2] = 2 * G0_MPS2  # the vertical at the rail
    a[6, 0] = -1.99 * G0_MPS2  # a horizontal axis within the margin
    a[7, 2] = 1.9 * G0_MPS2  # large, but not at full scale
    p._record_accel(t, a)
    p._write_accel()
    (topic, payload), = [m for m in sink.msgs if m[0] == "/imu/accel"]
    assert payload["clipped_idx"] == [5, 6]
    msg = sample_schemas.MESSAGE_CLASSES["/imu/accel"].FromString(sample_schemas.encode("/imu/accel", payload))
    assert sample_schemas.to_dict(msg)["clipped_idx"] == [5, 6]  # what the recording holds
    assert p.accel_clipped == 2
    # none at full scale: the field is absent, the message as before
    p._record_accel(t + n * (NS // 100), np.tile([0.0, 0.0, G0_MPS2], (n, 1)))
    p._write_accel()
    assert "clipped_idx" not in sink.msgs[-1][1] and p.accel_clipped == 2
    h = schemas.health(10 * NS, "ok", {}, dropped_samples=0, recorder_dropped=None, alarms={},
                       clipped_samples=p.accel_clipped)
    jsonschema.validate(h, schemas.json_schema("/health"))
    assert h["clipped_samples"] == 2


def test_imu_accel_writes_the_held_samples_up_to_each_fused_run_in_order():
    """_write_accel(upto) writes the held samples up to that time, in the order held, however the
    runs are cut; runs that overlap (the sample clock moved its phase back) are searched as one."""
    from firmware_host.config import default
    from firmware_host.processor import Processor, ProcessorSettings

    class Sink:
        def __init__(self):
            self.msgs = []

        def write(self, topic, t, payload):
            self.msgs.append((topic, t, payload))

    def written(runs, uptos):
        sink = Sink()
        p = Processor(ProcessorSettings.from_config(default()), recorder=sink)
        for t, a in runs:
            p._record_accel(t, a)
        for u in uptos:
            p._write_accel(u)
        p._write_accel()
        return [(t, pl["t_gps_ns"], pl["accel_z_lsb"]) for topic, t, pl in sink.msgs if topic == "/imu/accel"]

    step = NS // 125
    t = 1_000 * NS + np.arange(60, dtype=np.int64) * step
    a = (np.tile([0, 0, 256000], (60, 1)) + np.arange(60)[:, None]) * schemas.ACCEL_LSB_MPS2  # whole LSBs
    cuts = [0, 12, 13, 30, 41, 60]
    runs = [(t[i:j], a[i:j]) for i, j in zip(cuts, cuts[1:])]
    uptos = [int(t[5]), int(t[5]), int(t[12]) - 1, int(t[29]), int(t[40]) + 1, int(t[45])]
    one = written([(t, a)], uptos)
    assert written(runs, uptos) == one
    assert [len(x[1]) for x in one] == [6, 6, 18, 11, 5, 14]  # (the second call at t[5]: nothing new)
    assert [v for x in one for v in x[1]] == t.tolist()
    # a run that starts before the last one ended: the runs searched as one array, as held
    late = [(t[:30], a[:30]), (t[25:45] - step // 2, a[25:45]), (t[45:], a[45:])]
    joined = np.concatenate([r[0] for r in late]), np.concatenate([r[1] for r in late])
    got = written(late, uptos)
    assert [v for x in got for v in x[1]] == joined[0].tolist()
    k = [int(joined[0].searchsorted(u, side="right")) for u in uptos]
    assert [len(x[1]) for x in got][:3] == [k[0], k[2] - k[0], k[3] - k[2]]


def test_imu_accel_is_written_with_the_fused_run_of_its_samples(scored):
    """Once the fused stream flows, each /fusion/state record (the runs of a chunk) is preceded
    in the file by the /imu/accel record of the same samples (the same time array, in the same chunk: zstd
    keeps it once, docs/storage.md), and every accelerometer sample is recorded once. (At
    start-up the live fuser publishes its first seconds late, after the samples were
    written on their own.)"""
    from mcap.reader import make_reader
    _proc, _watcher, rec, _ = scored
    accel_t, paired, datum = [], [], []
    for path in rec.files:
        with open(path, "rb") as fh:
            last_accel = None
            for _s, ch, m in make_reader(fh).iter_messages(log_time_order=False):  # file order
                if ch.topic not in ("/imu/accel", "/fusion/state"):
                    continue
                msg = sample_schemas.MESSAGE_CLASSES[ch.topic].FromString(m.data)
                t = list(msg.t_gps_ns)
                if ch.topic == "/imu/accel":
                    accel_t += t
                    last_accel = t
                else:
                    paired.append(last_accel is not None and last_accel[-len(t):] == t)
                    datum.append(msg.datum_m if msg.HasField("datum_m") else None)
    first = paired.index(True)
    # (records: the runs of one chunk are one message of each stream, run_batches; a new datum,
    # learned here, starts a new batch of runs (storage14): the runs before it are then written
    # at once, before the chunk's /imu/accel, and those from the datum on after it, paired)
    new_datum = [i for i in range(1, len(datum)) if datum[i] != datum[i - 1]]
    assert len(new_datum) == 1
    # (15 records of one-second chunks; recorder.flush_s makes them longer: storage14)
    assert len(paired) >= 15 / (rec.flush_ns / NS) and first < len(paired) // 4
    assert [i for i in range(first, len(paired)) if not paired[i]] in ([], [new_datum[0] - 1])
    assert len(accel_t) == len(set(accel_t))


def _alarm_run(tmp_path, live: bool):
    ns = argparse.Namespace(scenario="paper", duration=20.0, seed=5, out=str(tmp_path), realtime=False,
                            summary_json=None, motion=None, gnss_replay=None, odr_hz=None, gnss_hz=None,
                            fault=[], modbus_port=0, no_modbus=True, tick_ms=None, quiet=True)
    cfg, backend, duration = cs.build(ns)
    box = build_box(cfg, backend, live=live, modbus=False, web=False)
    try:
        box.run(threading.Event(), duration)
    finally:
        box.close()
    health = [m.data["alarms"] for m in iter_messages(str(tmp_path), topics=["/health"])]
    return box.proc, health


def test_alarms_are_evaluated_alike_with_and_without_a_live_snapshot_to_carry_them(tmp_path):
    # without a LiveState (and no MQTT) the processor evaluates the alarms on their own rather
    # than building the snapshot that would carry them: the same evaluations, the same /health
    with_live, health_live = _alarm_run(tmp_path / "live", live=True)
    without, health_bare = _alarm_run(tmp_path / "bare", live=False)
    assert with_live.live is not None and without.live is None
    assert with_live.heartbeat == without.heartbeat > 100
    # repr: the states hold NaN while nothing is measured
    assert repr(without.alarms.state) == repr(with_live.alarms.state) == repr(with_live.live.latest().alarms)
    assert np.isfinite(without.alarms.state.dynamic_peak_m) and without.alarms.state.dynamic_peak_m > 0
    assert len(health_bare) > 3 and repr(health_bare) == repr(health_live)
