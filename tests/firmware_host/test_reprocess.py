"""The offline re-processing path (firmware_host.reprocess) on a simulated recording."""
import numpy as np
import pytest

from firmware_host.cli import main
from firmware_host.mcap_read import iter_messages, iter_rows, summarize
from firmware_host.recorder import Recorder
from firmware_host.reprocess import reprocess_file
from firmware_host.reprocess.inputs import InputDecoder
from firmware_host.reprocess.reads import BadRawMessage, ordered_reads
from firmware_host.reprocess.run import _scale, load_settings
from firmware_host.mcap_read import metadata_records
from fusion.pipeline import run as fuse_run
from tests.firmware_host.sim_recording import simulated_recording

# the module's recordings are made once: its tests run on one worker under pytest -n
pytestmark = pytest.mark.xdist_group("reprocess-paper")

# the recorded heights are float32 on a 2**-17 m step (firmware_host.sample_schemas)
STEP_M = 2.0 ** -17


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return simulated_recording(tmp_path_factory.mktemp("rec"), "paper", 60)


def state(path):
    rows = list(iter_rows(str(path), "/fusion/state"))
    return {k: np.array([r[k] for r in rows], dtype=float if k != "t_gps_ns" else np.int64)
            for k in ("t_gps_ns", "height_m", "dynamic_m", "long_period_m")}


def decoded(path):
    """The decoded fusion inputs, gathered whole (what the chunked fuser is fed)."""
    records = metadata_records(path)
    settings = load_settings(dict(records))
    ta, a, fixes = [], [], []
    dec = InputDecoder(settings, _scale(dict(records), settings), lambda t, v: (ta.append(t), a.append(v)),
                       fixes.append)
    for block in ordered_reads([str(path)], []):
        dec.feed(*block)
    dec.finish()
    return settings, np.concatenate(ta), np.concatenate(a), fixes


def test_best_equals_fuse_on_the_same_decoded_inputs(recording, tmp_path):
    out = tmp_path / "best.mcap"
    rep = reprocess_file(recording, out, chunk_s=None, identify_noise=False)
    assert rep.complete and rep.chunks == 1 and rep.samples_fused > 5000
    settings, t_ns, a, fixes = decoded(recording)
    ref = (int(t_ns[0]) // 10**9 - 1) * 10**9
    tg = np.array([f.t_gps_ns for f in fixes])
    inside = (tg >= t_ns[0]) & (tg <= t_ns[-1])
    fixes = [f for f, k in zip(fixes, inside) if k]
    res = fuse_run((t_ns - ref) * 1e-9, a, (tg[inside] - ref) * 1e-9, np.array([f.height_m for f in fixes]),
                   np.array([f.fix_type.gga_quality for f in fixes]),
                   np.array([np.nan if f.sigma_v_m is None else f.sigma_v_m for f in fixes]),
                   mode="offline", cfg=settings.fusion)
    s = state(out)
    np.testing.assert_array_equal(s["t_gps_ns"], t_ns)
    for k, want in (("height_m", res.series.height_m), ("dynamic_m", res.dynamic_m),
                    ("long_period_m", res.long_period_m)):
        assert np.max(np.abs(s[k] - want)) <= STEP_M, k
    # the recorded topics, with the live replay's schemas
    topics = summarize(str(out)).topics
    for t in ("/fusion/state", "/gnss/fix", "/fusion/modes"):
        assert topics[t].count > 0, t


def test_chunked_equals_unchunked_within_tolerance(recording, tmp_path):
    one = tmp_path / "one.mcap"
    many = tmp_path / "many.mcap"
    reprocess_file(recording, one, chunk_s=None, identify_noise=False)
    rep = reprocess_file(recording, many, chunk_s=15.0, overlap_s=6.0, identify_noise=False)
    assert rep.chunks >= 3
    a, b = state(one), state(many)
    np.testing.assert_array_equal(a["t_gps_ns"], b["t_gps_ns"])  # every sample once, in order
    sigma = np.median([r["sigma_m"] for r in iter_rows(str(one), "/fusion/state")])
    # a chunk starts its filter afresh; three seconds from its edge it agrees with the whole-file
    # smoother to well within the estimate's own uncertainty
    for k in ("height_m", "dynamic_m"):
        d = np.abs(a[k] - b[k])
        assert np.max(d) < 0.5 * sigma, (k, np.max(d), sigma)


def test_a_truncated_recording_is_read_up_to_the_cut_and_reported(recording, tmp_path):
    cut = tmp_path / "cut.mcap"
    data = recording.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    out = tmp_path / "cut-best.mcap"
    rep = reprocess_file(cut, out, identify_noise=False)
    assert not rep.complete
    assert len(rep.cut) == 1 and str(cut) in rep.cut[0] and "cut off" in rep.cut[0]
    full = reprocess_file(recording, tmp_path / "full.mcap", identify_noise=False)
    assert 0.3 * full.samples_fused < rep.samples_fused < 0.9 * full.samples_fused
    assert len(state(out)["t_gps_ns"]) == rep.samples_fused


def test_a_bad_raw_message_names_the_file_and_its_log_time(recording, tmp_path):
    bad = tmp_path / "bad"
    rec = Recorder(bad, metadata=dict(metadata_records(recording)), fsync=False, utc_clock=lambda: log[0])
    log = [0]
    spoiled = None
    for k, m in enumerate(iter_messages(str(recording), topics=["/imu/raw", "/imu/drdy", "/pps", "/gnss/raw"])):
        d = dict(m.data)
        if m.topic == "/imu/raw" and k > 400 and spoiled is None:
            d["counts_y"] = list(d["counts_y"])[:-1]  # one axis a sample short
            spoiled = m.log_time_ns
        log[0] = m.log_time_ns
        rec.write(m.topic, None, d)
    rec.close()
    path = sorted(bad.glob("*.mcap"))[0]
    with pytest.raises(BadRawMessage) as e:
        reprocess_file(path, tmp_path / "out.mcap", identify_noise=False)
    msg = str(e.value)
    assert str(path) in msg and "/imu/raw" in msg and f"log_time {spoiled} ns" in msg
    assert "ValueError" in msg
    assert not list(tmp_path.glob(".replay-*"))  # no half-written output left behind


def test_replay_cli_modes(recording, tmp_path, capsys):
    out = tmp_path / "b.mcap"
    assert main(["replay", str(recording), "--out", str(out)]) == 0
    assert "best estimate" in capsys.readouterr().out
    assert main(["replay", str(recording), "--out", str(out), "--lag-s", "1"]) == 2
    assert "--mode exact" in capsys.readouterr().err


@pytest.mark.parametrize("mode", ["best", "exact"])
@pytest.mark.parametrize("how", ["the file", "the folder's file"])
def test_replay_out_over_its_own_input_is_refused_and_the_recording_kept(recording, tmp_path, capsys, mode, how):
    # 'replay r.mcap --out r.mcap' re-processed and renamed the result over the recording
    # (exit 0): the raw channels were gone
    import shutil

    rec = tmp_path / "box" / "r.mcap"
    rec.parent.mkdir()
    shutil.copy(recording, rec)
    before = rec.read_bytes()
    given = str(rec) if how == "the file" else str(rec.parent)
    assert main(["replay", given, "--out", str(rec), "--mode", mode, "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "would overwrite" in err and str(rec) in err, err
    assert rec.read_bytes() == before
    assert [p.name for p in rec.parent.iterdir()] == ["r.mcap"]  # no temporary folder left


@pytest.fixture(scope="module")
def other_box(tmp_path_factory):
    """10 s of another box (box.id other-box)."""
    d = tmp_path_factory.mktemp("other")
    (d / "other.toml").write_text('[box]\nid = "other-box"\nbackend = "sim"\n[sim]\nscenario = "paper"\n')
    assert main(["simulate", "--no-modbus", "--quiet", "--no-web", "--config", str(d / "other.toml"),
                 "--scenario", "paper", "--duration", "10", "--out", str(d / "run")]) == 0
    return sorted((d / "run").glob("*.mcap"))[0]


@pytest.mark.parametrize("mode", ["best", "exact"])
def test_replay_of_two_boxes_recordings_together_is_refused_naming_them(recording, other_box, tmp_path, capsys, mode):
    # a folder holding two boxes' files was re-processed as one stream (exit 0) or, with the
    # same hours, refused as "DRDY edges must be CLOCK_MONOTONIC timestamps in order"
    import shutil

    folder = tmp_path / "two boxes"
    folder.mkdir()
    shutil.copy(recording, folder / "a.mcap")
    shutil.copy(other_box, folder / "b.mcap")
    assert main(["replay", str(folder), "--out", str(tmp_path / "o.mcap"), "--mode", mode, "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "2 boxes" in err and "other-box" in err and "b.mcap" in err, err
    assert not (tmp_path / "o.mcap").exists()


@pytest.mark.parametrize("mode", ["best", "exact"])
def test_a_config_naming_another_part_rate_and_range_is_held_to_the_recordings(recording, tmp_path, capsys, mode):
    # the counts are the recorded part's, read at its rate: '--config' naming an adxl355 at 125 Hz
    # for this adxl345 at 100 Hz scaled them by the other part's LSB (a bias of ~1e4 m/s^2 with
    # the parts swapped) and timed them at the other rate, exit 0 and no word said
    toml = tmp_path / "c.toml"
    toml.write_text('[accel]\npart = "adxl355"\nodr_hz = 125\nrange_g = 2\n')
    plain, given = tmp_path / "plain.mcap", tmp_path / "given.mcap"
    assert main(["replay", str(recording), "--out", str(plain), "--mode", mode, "--quiet"]) == 0
    capsys.readouterr()
    assert main(["replay", str(recording), "--out", str(given), "--mode", mode, "--config", str(toml)]) == 0
    said = capsys.readouterr()
    text = said.out + said.err
    assert "accel.part 'adxl355' is not the recording's 'adxl345'" in text, text
    assert "accel.odr_hz 125.0 is not the recording's 100.0" in text, text
    assert "accel.range_g 2.0 is not the recording's 16.0" in text, text  # the clipping test's full scale
    a, b = state(plain), state(given)
    assert len(b["t_gps_ns"]) == len(a["t_gps_ns"])
    bias = np.array([r["bias_mps2"] for r in iter_rows(str(given), "/fusion/state")], dtype=float)
    assert abs(np.nanmedian(bias)) < 1.0


@pytest.mark.parametrize("mode", ["best", "exact"])
def test_a_recording_whose_chunks_are_all_damaged_says_so(recording, tmp_path, capsys, mode):
    # every chunk with a compression no reader knows: replay said "no PPS lock or receiver time
    # in the recording?" (best) or "no raw channels" (exact), not that its chunks were skipped
    data = recording.read_bytes()
    assert data.count(b"\x04\x00\x00\x00zstd") >= 1
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(data.replace(b"\x04\x00\x00\x00zstd", b"\x04\x00\x00\x00zzzz"))
    assert main(["replay", str(bad), "--out", str(tmp_path / "o.mcap"), "--mode", mode, "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "damaged chunk(s) skipped" in err and str(bad) in err, err


@pytest.mark.parametrize("mode", ["best", "exact"])
def test_replaying_a_replays_output_says_it_has_no_raw_channels(recording, tmp_path, capsys, mode):
    # a re-processed file keeps no raw channels; best mode said "no PPS lock or receiver time
    # in the recording?"
    once = tmp_path / "best.mcap"
    assert main(["replay", str(recording), "--out", str(once), "--quiet"]) == 0
    assert main(["replay", str(once), "--out", str(tmp_path / "again.mcap"), "--mode", mode, "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no raw channels" in err and str(once) in err, err


def test_replay_output_is_compressed_for_speed_not_for_the_card(recording, tmp_path):
    """The box records at level 15 (at 125 Hz); what replay writes, off the box, at zstd's 3."""
    assert dict(metadata_records(recording))["midspan"]["zstd_level"] == "15"
    for mode in ("best", "exact"):
        out = tmp_path / f"{mode}.mcap"
        assert main(["replay", str(recording), "--out", str(out), "--mode", mode, "--quiet"]) == 0
        assert dict(metadata_records(out))["midspan"]["zstd_level"] == "3", mode


def test_sample_times_are_the_live_boxs(recording):
    """The offline path times the samples with the live clocks: the times it fuses are the
    ones the box recorded on /imu/accel (which also holds those it recorded but did not fuse)."""
    _, t_ns, _, _ = decoded(recording)
    live = np.array([r["t_gps_ns"] for r in iter_rows(str(recording), "/imu/accel")], dtype=np.int64)
    assert np.all(np.diff(t_ns) > 0)
    assert np.isin(t_ns, live).all()
    assert len(t_ns) > 0.95 * len(live)


class _Collect:
    """A StreamSink that keeps what it is given."""

    source_topics = ("/health",)

    def __init__(self):
        self.t, self.h, self.defl, self.windows, self.health = [], [], [], [], []

    def state(self, run, deflection_m):
        self.t.append(run.t_gps_ns)
        self.h.append(run.height_m)
        self.defl.append(deflection_m)

    def modes(self, payload):
        self.windows.append(payload)

    def source_message(self, m):
        self.health.append(m)


def test_a_sink_gets_the_stream_the_mcap_gets_and_without_out_path_nothing_is_written(recording, tmp_path):
    out = tmp_path / "best.mcap"
    reprocess_file(recording, out, identify_noise=False)
    sink = _Collect()
    rep = reprocess_file(recording, None, identify_noise=False, sink=sink)
    assert rep.out_path == "" and not list(tmp_path.glob(".replay-*"))
    s = state(out)
    np.testing.assert_array_equal(np.concatenate(sink.t), s["t_gps_ns"])
    # the MCAP holds the heights on a 2**-17 m step, the sink the values themselves
    assert np.max(np.abs(np.concatenate(sink.h) - s["height_m"])) <= STEP_M / 2
    assert len(np.concatenate(sink.defl)) == len(s["t_gps_ns"])
    recorded = [m.data for m in iter_messages(str(out), topics=["/fusion/modes"])]
    assert len(sink.windows) == len(recorded) == rep.mode_windows > 0
    assert [p["t_gps_ns"] for p in sink.windows] == [p["t_gps_ns"] for p in recorded]
    assert [p["freq_hz"] for p in sink.windows] == [p["freq_hz"] for p in recorded]
    # the source's /health, in the same pass over the file
    assert len(sink.health) == summarize(str(recording)).topics["/health"].count > 0
    assert all(m.topic == "/health" for m in sink.health)
    with pytest.raises(ValueError, match="exact"):
        reprocess_file(recording, None, mode="exact")


def test_the_noise_is_identified_on_the_span_asked(recording):
    from firmware_host.reprocess.chunks import fuse_span

    settings, t_ns, a, fixes = decoded(recording)
    ref = (int(t_ns[0]) // 10**9 - 1) * 10**9
    tg = (np.array([f.t_gps_ns for f in fixes]) - ref) * 1e-9
    args = ((t_ns - ref) * 1e-9, a, tg, np.array([f.height_m for f in fixes]),
            np.array([f.fix_type.gga_quality for f in fixes]),
            np.array([np.nan if f.sigma_v_m is None else f.sigma_v_m for f in fixes]), settings.fusion)
    whole = fuse_span(*args, identify_noise=True, prior=settings.fusion.sensor)[3]
    last = fuse_span(*args, identify_noise=True, prior=settings.fusion.sensor, identify_span_s=25.0)[3]
    assert whole.span_s[1] - whole.span_s[0] > 40.0
    assert last.span_s[1] - last.span_s[0] <= 25.0 + 1e-6
    assert last.span_s[1] == pytest.approx(whole.span_s[1])


def test_best_mode_holds_blas_to_the_threads_asked(recording):
    from threadpoolctl import threadpool_info

    seen = []

    class Threads(_Collect):
        def state(self, run, deflection_m):
            seen.append({i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"})

    before = {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}
    reprocess_file(recording, None, identify_noise=False, sink=Threads())
    assert seen and all(s == {1} for s in seen)
    assert {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"} == before  # given back
