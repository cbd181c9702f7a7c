"""The whole appliance on the twins: simulate, record, inspect, replay, stop."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from firmware_host.cli import main
from firmware_host.mcap_read import iter_messages, iter_rows, metadata_records, summarize

# the tests that read the module's one paper-scenario run: one xdist group, so that under
# `pytest -n` (--dist loadgroup) they run on one worker and the run is made once
PAPER_RUN = pytest.mark.xdist_group("appliance-paper")

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def simulate(tmp_path, *extra, name="run"):
    out = tmp_path / name
    summary = tmp_path / f"{name}.json"
    # the status page on a free port (0): two runs at once (pytest -n) never meet on 8080
    rc = main(["simulate", "--no-modbus", "--web", "127.0.0.1:0", "--quiet", "--out", str(out),
               "--summary-json", str(summary), *extra])
    assert rc == 0
    return out, json.loads(summary.read_text())


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("paper")
    return simulate(tmp, "--scenario", "paper", "--duration", "40")


@PAPER_RUN
def test_simulate_summary_against_the_truth(paper):
    _, s = paper
    for key in ("fused_rms_m", "dynamic_rms_m", "modes_hz", "truth_modes_hz", "sample_time_error_us",
                "dropped_samples"):
        assert key in s
    assert s["truth_modes_hz"] == [0.8, 2.0, 5.0]
    assert s["fused_rms_m"] < 0.008  # GNSS alone is 10 mm
    assert s["dropped_samples"] == 0
    for f in (2.0, 5.0):
        assert min(abs(m - f) for m in s["modes_hz"]) < 0.02
    assert s["sample_time_error_us"]["samples"] > 3000
    assert s["pps_state"] == "locked"


@PAPER_RUN
def test_recording_has_every_topic_self_described(paper):
    out, s = paper
    summ = summarize(str(out))
    for topic in ("/imu/raw", "/imu/accel", "/gnss/raw", "/gnss/fix", "/pps", "/timesync/state",
                  "/fusion/state", "/fusion/modes", "/health", "/sim/truth"):
        assert summ.topics[topic].count > 0, topic
        assert summ.topics[topic].missing == 0
    assert all(f.complete for f in summ.files)
    meta = summ.metadata
    assert "config" in meta and "devices" in meta
    fix = next(iter_messages(str(out), topics=["/gnss/fix"])).data
    assert fix["fix_type"] in ("none", "single", "dgps", "rtk_float", "rtk_fixed")
    st = next(iter_messages(str(out), topics=["/fusion/state"])).data
    n = len(st["t_gps_ns"])
    assert n > 1  # one message per published run of samples
    for k in ("t_gps_ns", "height_m", "dynamic_m", "vel_mps"):
        assert len(st[k]) == n, k
    for k in ("sigma_m", "bias_mps2", "scale"):  # slow states: one value per message (storage2)
        assert isinstance(st[k], float), k


@PAPER_RUN
def test_replay_with_the_recorded_config_reproduces_the_fused_state(paper, tmp_path):
    out, _ = paper
    replayed = tmp_path / "replay.mcap"
    # the live stream again is --mode exact (the default, best, is the offline estimate)
    assert main(["replay", str(out), "--out", str(replayed), "--quiet", "--mode", "exact"]) == 0

    def states(p):
        return {r["t_gps_ns"]: (r["height_m"], r["sigma_m"], r["bias_mps2"], r["long_period_deflection_m"])
                for r in iter_rows(str(p), "/fusion/state")}

    a, b = states(out), states(replayed)
    assert len(a) > 2000 and a.keys() == b.keys()  # ~36 s of the 40 s: fusion waits for the sample clock
    assert all(a[t] == b[t] for t in a)
    # the same datum, learned again from the same data at the same sample: the same deflections
    assert any(v[3] is None for v in a.values()) and any(v[3] is not None for v in a.values())
    assert [(n, r) for n, r in metadata_records(replayed) if n == "datum"] == \
        [(n, r) for n, r in metadata_records(sorted(out.glob("*.mcap"))[0]) if n == "datum"]
    # chunked at the box's own period (recorder.flush_s), as its recorder says it wrote
    flush = [dict(metadata_records(p))["midspan"]["flush_s"] for p in (sorted(out.glob("*.mcap"))[0], replayed)]
    assert flush[0] == flush[1] and float(flush[0]) > 0
    from mcap.reader import make_reader

    with open(replayed, "rb") as fh:
        summary = make_reader(fh).get_summary()
    span_s = (summary.statistics.message_end_time - summary.statistics.message_start_time) / 1e9
    # one chunk per flush_s of log time (and the last): at the recorder's 1 s default there would be twice as many
    assert len(summary.chunk_indexes) <= span_s / float(flush[0]) + 2, (len(summary.chunk_indexes), span_s)
    # another lag re-processes: the stream differs
    other = tmp_path / "other.mcap"
    assert main(["replay", str(out), "--out", str(other), "--quiet", "--mode", "exact", "--lag-s", "0.5"]) == 0
    c = states(other)
    assert any(c[t] != a[t] for t in set(a) & set(c))


@PAPER_RUN
def test_inspect_reads_a_file_cut_mid_write(paper, tmp_path, capsys):
    out, _ = paper
    f = sorted(out.glob("*.mcap"))[0]
    cut = tmp_path / "cut.mcap"
    data = f.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    assert main(["inspect", str(cut), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["files"][0]["complete"] is False
    assert rep["topics"]["/fusion/state"]["samples"] > 1000
    assert main(["inspect", str(f), "--plot", str(tmp_path / "plots")]) == 0
    text = capsys.readouterr().out
    assert "Table 2" in text and "fused" in text
    assert (tmp_path / "plots" / "timeseries.png").stat().st_size > 10_000
    assert (tmp_path / "plots" / "spectra.png").stat().st_size > 10_000


@PAPER_RUN
def test_inspect_identifies_modes_as_the_box_does(paper, capsys):
    """inspect runs the box's mode identifier in the recording's own band, with damping."""
    out, _ = paper
    assert main(["inspect", str(out), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["mode_band_hz"] == [0.2, 15.0]  # the recorded configuration's band
    for k in ("accel", "fused"):
        found = [m["freq_hz"] for m in rep["modes"][k]]
        assert rep["frequencies_hz"][k] == [round(f, 4) for f in found]
        for f in (2.0, 5.0):
            assert min(abs(np.array(found) - f)) < 0.02, (k, found)
        assert all({"damping_ratio", "freq_std_hz", "snr_db"} <= set(m) for m in rep["modes"][k])
    assert main(["inspect", str(out), "--json", "--cutoff-hz", "3"]) == 0
    high = json.loads(capsys.readouterr().out)
    assert high["mode_band_hz"][0] == 3.0
    assert all(m["freq_hz"] >= 3.0 for k in ("accel", "fused") for m in high["modes"][k])


def test_accelerometer_unplug_is_reported_and_recording_goes_on(tmp_path):
    out, s = simulate(tmp_path, "--scenario", "wilford", "--duration", "40", "--fault", "accel_unplug:15:20")
    states = [(m.data["devices"].get("accel", {}).get("state"), m.data["t_gps_ns"])
              for m in iter_messages(str(out), topics=["/health"])]
    seq = [st for st, _ in states if st]
    assert "failed" in seq or "degraded" in seq
    assert seq[-1] == "ok"  # replugged and reopened
    assert s["dropped_samples"] > 0  # the lost samples are counted, not hidden
    t_fused = np.array([r["t_gps_ns"] for r in iter_rows(str(out), "/fusion/state")])
    assert (t_fused[-1] - t_fused[0]) / 1e9 > 30  # fusion kept going after the replug


def test_sigterm_closes_the_files_within_five_seconds(tmp_path):
    env = dict(os.environ, PYTHONPATH=ROOT)
    out = tmp_path / "rt"
    p = subprocess.Popen([sys.executable, "-m", "firmware_host", "simulate", "--realtime", "--duration", "120",
                          "--no-modbus", "--web", "127.0.0.1:0", "--out", str(out)], env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    # the first line comes once everything is open and running (start-up may be slow on a busy box)
    assert p.stdout.readline().startswith(b"midspan simulate:")
    time.sleep(4)
    t0 = time.monotonic()
    p.send_signal(signal.SIGTERM)
    p.wait(timeout=10)
    assert time.monotonic() - t0 < 5.0
    summ = summarize(str(out))
    assert summ.files and all(f.complete for f in summ.files)
    assert summ.topics["/imu/raw"].count > 10


def test_motion_csv_drives_the_world(tmp_path):
    t = np.arange(0, 30, 0.01)
    h = 0.01 * np.sin(2 * np.pi * 1.3 * t)
    csvp = tmp_path / "motion.csv"
    csvp.write_text("time_s,height_m\n" + "".join(f"{a:.3f},{b:.6f}\n" for a, b in zip(t, h)))
    conf = tmp_path / "converged.toml"  # the world's motion is the point here, not RTK convergence
    conf.write_text("[sim]\nrtk_converged = true\n")
    _, s = simulate(tmp_path, "--scenario", "wilford", "--motion", str(csvp), "--config", str(conf))
    assert s["duration_s"] == pytest.approx(29.99, abs=0.02)
    assert any(abs(m - 1.3) < 0.02 for m in s["modes_hz"])


def _motion_table(path, decimals):
    from drivers.sim.motion import DampedMode, ModeSum

    deck = ModeSum((DampedMode(1.3, 0.006, 0.01, 0.3), DampedMode(3.1, 0.002, 0.01, 1.1),
                    DampedMode(7.4, 0.0005, 0.01, 0.2)))
    t = np.arange(0.0, 40.0, 1 / 400.0)  # an FE export's 400 Hz table
    path.write_text("time_s,height_m\n" + "".join(f"{a:.4f},{b:.{decimals}f}\n" for a, b in zip(t, deck.height_m(t))))
    return str(path)


def test_a_motion_table_rounded_to_the_micrometre_fuses_as_the_exact_one(tmp_path):
    # issue 13: the twin outputs the table's acceleration through the part's own low-pass
    # (ADXL355 at 125 Hz: 31.25 Hz), not the spline's second derivative, which made the
    # micrometre rounding ~0.2 m/s^2 of noise aliased into the structural band
    # (40-110 mm fused error and modes lost, against 5-14 mm with ten decimals)
    conf = tmp_path / "converged.toml"
    conf.write_text("[sim]\nrtk_converged = true\n")
    runs = {}
    for decimals in (6, 10):
        table = _motion_table(tmp_path / f"motion{decimals}.csv", decimals)
        _, runs[decimals] = simulate(tmp_path, "--scenario", "wilford", "--motion", table, "--config", str(conf),
                                     "--no-scenario-faults", name=f"run{decimals}")
    rounded, exact = runs[6], runs[10]
    assert rounded["fused_rms_m"] == pytest.approx(exact["fused_rms_m"], rel=0.2)
    assert rounded["dynamic_rms_m"] == pytest.approx(exact["dynamic_rms_m"], rel=0.2)
    assert exact["fused_rms_m"] < 0.02
    assert rounded["modes_hz"] == pytest.approx(exact["modes_hz"], abs=0.01)
    # the truth is the table's own spectrum (not the Wilford scenario's modes), and is found
    for s in (rounded, exact):
        assert s["truth"] == "the motion file"
        assert s["truth_modes_hz"] == pytest.approx([1.3, 3.1, 7.4], abs=0.02)
        assert all(abs(s["modes_matched_hz"][k] - float(k)) < 0.02 for k in s["modes_matched_hz"])


def test_gnss_capture_replayed_through_the_pty(tmp_path):
    cap = os.path.join(ROOT, "tests", "data", "gnss", "ublox-zed-f9p-hp.log")
    out, s = simulate(tmp_path, "--scenario", "wilford", "--gnss-replay", cap)
    assert s["gnss_fixes"] >= 25  # the capture's 29 epochs, decoded on the real path
    fixes = [m.data for m in iter_messages(str(out), topics=["/gnss/fix"])]
    assert len(fixes) == s["gnss_fixes"]


def test_bad_options_get_one_line(tmp_path, capsys):
    assert main(["simulate", "--fault", "accel_unplug:x", "--out", str(tmp_path)]) == 2
    assert "NAME:START" in capsys.readouterr().err
    assert main(["simulate", "--motion", str(tmp_path / "none.csv"), "--out", str(tmp_path)]) == 2
    assert "cannot read" in capsys.readouterr().err
