"""``midspan fleet`` (issue 16): recordings of two simulated boxes re-processed on a Dask
LocalCluster of 2 worker processes into Parquet partitioned by box and day, from a folder
and from a real S3 server on 127.0.0.1, with the faults the issue names: a worker killed
mid-task, a corrupt file, a file cut off mid-write, an object that vanishes between the
listing and the reading, and a full output disk (a 96 KiB tmpfs, mounted when this process
may mount; skipped where it may not)."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from firmware_host.cli import main
from firmware_host.fleet.report import fleet_report, read_table
from firmware_host.fleet.run import LOCAL_CLUSTER_CONFIG, _run_bounded, local_cluster, reprocess
from firmware_host.fleet.sources import box_hint, list_sources
from firmware_host.mcap_read import iter_rows
from tests.s3_server import s3_bucket, s3_server  # noqa: F401

# the module's recordings are made once: its tests run on one worker under pytest -n
pytestmark = pytest.mark.xdist_group("fleet-archive")

ROOT = Path(__file__).resolve().parents[2]
DAY = "2026-01-08"  # the simulated world's date (drivers/sim: the scenario's start)

# short mode windows, so that 40 s of recording has some; each box its own id
CONFIG = '[box]\nid = "{box}"\n[modes]\nwindow_s = 30.0\nevery_s = 5.0\n'


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    """box north: one 50 s file; box south: 30 s in two files. Simulated once, both at once."""
    root = tmp_path_factory.mktemp("archive")
    procs = []
    for box, duration, max_file_s in (("north", 50, 3600), ("south", 30, 15)):
        cfg = root / f"{box}.toml"
        cfg.write_text(CONFIG.format(box=box))
        out = root / box / DAY
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "firmware_host", "simulate", "--duration", str(duration), "--max-file-s",
             str(max_file_s), "--config", str(cfg), "--out", str(out), "--no-modbus", "--no-web", "--quiet"],
            cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE))
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err.decode()
    for cfg in root.glob("*.toml"):
        cfg.unlink()
    files = sorted(root.rglob("*.mcap"))
    assert len(files) == 3, files
    return root


@pytest.fixture(scope="module")
def client():
    """The cluster ``midspan fleet reprocess`` makes (its settings: the faults are tried on them)."""
    from dask.distributed import Client

    with local_cluster(2) as cluster, Client(cluster) as c:
        yield c


def _files(out: Path, table: str) -> list[Path]:
    return sorted((out / table).rglob("*.parquet"))


def test_reprocess_writes_tables_by_box_and_day_and_skips_what_is_done(archive, client, tmp_path):
    out = tmp_path / "tables"
    rep = reprocess([str(archive)], str(out), client=client, window_s=10.0)
    assert rep["failed"] == [] and rep["skipped"] == [] and len(rep["done"]) == 3
    assert {d["box"] for d in rep["done"]} == {"north", "south"}
    for table in ("state", "windows", "events", "modes"):
        boxes = {p.parent.parent.name for p in _files(out, table)}
        assert boxes == ({"box=north", "box=south"} if table != "modes" else boxes), table
        assert {p.parent.name for p in _files(out, table)} == {f"day={DAY}"}
    assert "box=north" in {p.parent.parent.name for p in _files(out, "modes")}  # 50 s: 30 s windows from 36 s on
    modes = read_table(out, "modes")
    assert modes.num_rows > 0 and np.all(np.asarray(modes.column("freq_hz")) > 0)

    # the same replay path as `midspan replay`: the state table is its /fusion/state, sample for sample;
    # the table holds the stream at full precision, the MCAP as recorded (2**-17 m steps in float32)
    north = next(p for p in archive.rglob("*.mcap") if "north" in str(p))
    replayed = tmp_path / "replay.mcap"
    assert main(["replay", str(north), "--out", str(replayed), "--quiet"]) == 0
    rows = list(iter_rows([str(replayed)], "/fusion/state"))
    want = np.array([r["height_m"] for r in rows])
    north_parts = [pq.read_table(p) for p in _files(out, "state") if "box=north" in str(p)]
    got = np.concatenate([t.column("height_m").to_numpy() for t in north_parts])
    np.testing.assert_array_equal(np.concatenate([t.column("t_gps_ns").to_numpy() for t in north_parts]),
                                  np.array([r["t_gps_ns"] for r in rows], dtype=np.int64))
    step = 2.0 ** 17  # firmware_host.sample_schemas: height_m's step
    np.testing.assert_array_equal(np.float32(np.round(got * step) / step).astype(np.float64), want)

    again = reprocess([str(archive)], str(out), client=client, window_s=10.0)
    assert again["done"] == [] and len(again["skipped"]) == 3
    south = sorted(p for p in archive.rglob("*.mcap") if "south" in str(p))[0]
    os.utime(south, ns=(time.time_ns(), time.time_ns()))  # a changed file is done again, alone
    third = reprocess([str(archive)], str(out), client=client, window_s=10.0)
    assert [d["url"] for d in third["done"]] == [str(south.resolve())] and len(third["skipped"]) == 2
    forced = reprocess([str(archive)], str(out), client=client, window_s=10.0, force=True, decimate=4)
    assert len(forced["done"]) == 3 and forced["skipped"] == []
    n_north = sum(pq.read_metadata(p).num_rows for p in _files(out, "state") if "box=north" in str(p))
    assert n_north == len(range(0, len(want), 4))
    report = json.loads((out / "run-report.json").read_text())
    assert len(report["done"]) == 3 and len(list((out / "_runs").glob("*.json"))) == 4


def test_tasks_are_submitted_a_window_at_a_time_longest_first(archive, client, tmp_path):
    """A year of 50 boxes is 438,000 files: the scheduler is handed a bounded window of them,
    in the order given; a failure is yielded with its input, and the rest go on."""
    submitted, finished, most = [], [], [0]

    def submit(x):
        submitted.append(x)
        most[0] = max(most[0], len(submitted) - len(finished))
        return client.submit(int, x, pure=False)  # "bad" is refused: a failing task

    items = ["1", "2", "bad", "3", "4", "5"]
    got = {}
    for x, outcome in _run_bounded(client, submit, items, 2):
        finished.append(x)
        got[x] = outcome
    assert most[0] == 2 and submitted == items and sorted(finished) == sorted(items)
    assert isinstance(got.pop("bad"), ValueError) and got == {x: int(x) for x in items if x != "bad"}

    # and the run hands the longest file first: in a window of one, they are done in size order
    rep = reprocess([str(archive)], str(tmp_path / "out"), client=client, max_in_flight=1)
    sizes = {s.url: s.size for s in list_sources([str(archive)])}
    order = sorted(rep["done"], key=lambda d: d["finished_t_unix_ns"])
    assert [sizes[d["url"]] for d in order] == sorted(sizes.values(), reverse=True)


def test_the_local_cluster_runs_with_the_fleets_settings(client):
    """Spawned workers get the settings (the profiler off, the monitors slowed): a worker's own
    dask configuration says so."""
    import dask

    seen = client.run(lambda: {k: dask.config.get(k) for k in LOCAL_CLUSTER_CONFIG})
    assert len(seen) == 2 and all(v == LOCAL_CLUSTER_CONFIG for v in seen.values())


def test_a_corrupt_file_fails_alone_and_a_cut_file_is_read_up_to_the_cut(archive, client, tmp_path):
    inputs = tmp_path / "in"
    shutil.copytree(archive, inputs)
    (inputs / "garbage.mcap").write_bytes(b"\x89MCAP0\r\n" + os.urandom(4000))
    north = next(p for p in inputs.rglob("*.mcap") if "north" in str(p))
    data = north.read_bytes()
    north.write_bytes(data[: int(len(data) * 0.6)])  # the recorder died mid-write
    rep = reprocess([str(inputs)], str(tmp_path / "out"), client=client, retries=1)
    assert [f["url"] for f in rep["failed"]] == [str((inputs / "garbage.mcap").resolve())]
    assert "garbage.mcap" in rep["failed"][0]["reason"] and rep["failed"][0]["reason"].count("\n") == 0
    assert rep["cut"] == [str(north.resolve())] and len(rep["done"]) == 3
    cut = next(d for d in rep["done"] if d["cut"])
    assert 0 < cut["rows"]["state"] and cut["data_s"] < 50 * 0.75
    assert not (tmp_path / "out" / "_done" / "x").exists()
    done_markers = list((tmp_path / "out" / "_done").glob("*.json"))
    assert len(done_markers) == 3  # the failed file has none: a re-run tries it again


def test_a_failed_file_is_one_line_naming_it_once_and_no_worker_traceback(tmp_path, capfd):
    # each attempt at a corrupt file printed distributed's "Compute Failed ... Traceback: ..."
    # block from the worker on stderr, and the reason named the file three times
    (tmp_path / "in").mkdir()
    bad = tmp_path / "in" / "garbage.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + os.urandom(4000))
    rc = main(["fleet", "reprocess", str(tmp_path / "in"), "--out", str(tmp_path / "out"), "--workers", "1",
               "--retries", "1"])
    out, err = capfd.readouterr()
    assert rc == 1
    assert "Traceback" not in err and "Compute Failed" not in err, err
    (line,) = [ln for ln in out.splitlines() if ln.strip().startswith("failed:")]
    assert line.count(str(bad.resolve())) == 1, line


def test_an_object_store_that_cannot_be_reached_is_one_line(tmp_path, capsys):
    # botocore's EndpointConnectionError (not an OSError) came out of the listing as a traceback
    opts = tmp_path / "so.json"
    opts.write_text(json.dumps({"key": "k", "secret": "s", "client_kwargs": {"endpoint_url": "http://127.0.0.1:9"},
                                "config_kwargs": {"retries": {"max_attempts": 1}}}))
    rc = main(["fleet", "reprocess", "s3://nobucket/box", "--out", str(tmp_path / "out"), "--workers", "1",
               "--storage-options", str(opts)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert "s3://nobucket/box: cannot list" in err and "127.0.0.1:9" in err, err


def test_a_worker_killed_mid_task_costs_the_attempt_not_the_file(archive, client, tmp_path):
    out = tmp_path / "out"
    result: dict = {}
    run = threading.Thread(target=lambda: result.update(rep=reprocess([str(archive)], str(out), client=client)))
    run.start()
    victim = None
    deadline = time.monotonic() + 300
    while victim is None and time.monotonic() < deadline and run.is_alive():
        busy = [w for w, keys in client.processing().items() if any(k.startswith("reprocess-") for k in keys)]
        if busy:
            victim = busy[0]
            pid = client.run(os.getpid, workers=[victim])[victim]
            os.kill(pid, signal.SIGKILL)
        time.sleep(0.05)
    run.join(600)
    assert victim is not None, "no task was seen running"
    rep = result["rep"]
    assert rep["failed"] == [] and len(rep["done"]) == 3
    assert pid not in {d["worker_pid"] for d in rep["done"]}
    client.wait_for_workers(2, timeout=120)


def test_from_s3_and_an_object_that_vanishes_after_the_listing(archive, client, tmp_path, s3_server, s3_bucket):  # noqa: F811
    fs = s3_server.filesystem()
    for p in archive.rglob("*.mcap"):
        fs.put(str(p), f"{s3_bucket}/archive/{p.relative_to(archive).as_posix()}")
    opts = s3_server.storage_options()
    listed = list_sources([f"s3://{s3_bucket}/archive"], opts)
    assert len(listed) == 3 and {s.box_hint for s in listed} == {"north", "south"}
    assert all(s.url.startswith(f"s3://{s3_bucket}/archive/") and s.version for s in listed)
    gone = listed[-1]
    fs.rm(gone.url[len("s3://"):])
    rep = reprocess(None, str(tmp_path / "out"), sources=listed, client=client, options=opts, retries=1)
    assert [f["url"] for f in rep["failed"]] == [gone.url]
    assert "vanished since it was listed" in rep["failed"][0]["reason"]
    assert len(rep["done"]) == 2 and {d["box"] for d in rep["done"]} <= {"north", "south"}


def _tiny_disk(path: Path, size: str) -> bool:
    path.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True)
    return r.returncode == 0


def _open_under(folder: Path) -> list[str]:
    """The files under ``folder`` that some process on this machine holds open."""
    held = []
    for fd in Path("/proc").glob("[0-9]*/fd/*"):
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith(str(folder) + os.sep):
            held.append(target)
    return held


def test_a_full_output_disk_fails_the_files_it_stops_and_leaves_no_half_file(archive, client, tmp_path):
    out = tmp_path / "tiny"
    if not _tiny_disk(out, "96k"):
        pytest.skip("cannot mount a size-limited tmpfs here (needs CAP_SYS_ADMIN)")
    try:
        rep = reprocess([str(archive)], str(out), client=client, retries=0)
        assert rep["failed"], rep
        # the run report itself may not fit either: said in the report returned, never raised
        assert all("No space left on device" in why for why in rep.get("report_not_written", []))
        assert all("No space left on device" in f["reason"] for f in rep["failed"])
        leftovers = [p for p in out.rglob("*") if p.name.startswith(".part-")]
        assert leftovers == []
        markers = {p.stem for p in (out / "_done").glob("*.json")} if (out / "_done").exists() else set()
        assert len(markers) == len(rep["done"])
        # no worker still holds a (deleted) temporary file there: it would keep the space
        assert _open_under(out) == []
    finally:
        if subprocess.run(["umount", str(out)], capture_output=True).returncode != 0:
            subprocess.run(["umount", "-l", str(out)], check=False)  # detached: no mount outlives the test


def test_the_commands_end_to_end_and_the_report(archive, tmp_path, capsys):
    out = tmp_path / "tables"
    north = str(archive / "north")
    rc = main(["fleet", "reprocess", north, str(archive / "south"), "--out", str(out), "--workers", "1",
               "--window-s", "10"])
    printed = capsys.readouterr().out
    assert rc == 0 and "3 done, 0 skipped" in printed, printed
    assert main(["fleet", "reprocess", north, "--out", str(out), "--workers", "1", "--window-s", "10"]) == 0
    assert "0 done, 1 skipped" in capsys.readouterr().out
    plots = tmp_path / "plots"
    assert main(["fleet", "report", str(out), "--plot", str(plots), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert set(summary["boxes"]) == {"north", "south"}
    windows = read_table(out, "windows")
    for box, b in summary["boxes"].items():
        day = b["days"][DAY]
        mine = windows.filter(np.asarray(windows.column("box")) == box)
        covered = float(np.sum(np.asarray(mine.column("completeness")) * np.asarray(mine.column("window_s"))))
        assert day["data_s"] == pytest.approx(covered) and 0 < day["completeness_of_day"] < 0.001
        assert day["dynamic_min_m"] <= day["dynamic_max_m"]
        assert (plots / f"fleet-{box}.png").stat().st_size > 1000
    assert any(m["freq_hz"] for m in summary["boxes"]["north"]["modes"])
    # the simulated deck's modes are steady sines: damping below what the windows resolve (one bin,
    # 1 / (f T), of each row's window) is said as that bound, not as "damping 0.0000"
    rows = read_table(out, "modes").to_pylist()
    for m in (m for m in summary["boxes"]["north"]["modes"] if m["freq_hz"]):
        mine = [r for r in rows if r["box"] == "north" and f"track {r['track_id']}" == m["track"]]
        assert m["damping_floor"] == pytest.approx(np.median([1 / (r["freq_hz"] * r["window_s"]) for r in mine])), m
        assert 1 / (m["freq_hz"] * 30.0) <= m["damping_floor"], m  # windows of at most modes.window_s
    assert main(["fleet", "report", str(out)]) == 0
    printed = capsys.readouterr().out
    lines = [ln for ln in printed.splitlines() if " Hz (scatter" in ln]
    assert lines and all("damping below" in ln or "damping 0.0000" not in ln for ln in lines), printed
    assert any("narrower than its windows resolve" in ln for ln in lines), printed
    assert (out / "report" / "days.csv").read_text().count("\n") == 3  # header + 2 box-days
    assert json.loads((out / "report" / "summary.json").read_text())["boxes"].keys() == summary["boxes"].keys()


def test_the_replays_warnings_reach_the_run_report_and_the_screen(archive, tmp_path, capsys):
    # a --config naming another part and rate is held to the recording's, as in `midspan replay`;
    # the fleet had thrown the replay's words away, so a user never learned the config was overridden
    toml = tmp_path / "c.toml"
    toml.write_text('[accel]\npart = "adxl345"\nodr_hz = 100\nrange_g = 16\n')
    out = tmp_path / "tables"
    north = archive / "north"
    assert main(["fleet", "reprocess", str(north), "--out", str(out), "--workers", "1", "--config", str(toml)]) == 0
    printed = capsys.readouterr().out
    url = str(next(north.rglob("*.mcap")).resolve())
    assert f"warning: {url}: the configuration's accel.part 'adxl345' is not the recording's 'adxl355'" in printed, printed
    said = json.loads((out / "run-report.json").read_text())["warnings"][url]
    assert [w.split(" is not")[0] for w in said] == [
        "the configuration's accel.part 'adxl345'", "the configuration's accel.odr_hz 100.0",
        "the configuration's accel.range_g 16.0"], said


def test_report_names_the_table_files_it_cannot_read_and_reports_the_rest(archive, tmp_path, capsys):
    # a part file damaged after the run (garbage, or columns of another type) was skipped without
    # a word (the box's day vanished from the report) or ended in pyarrow's ArrowInvalid traceback
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = tmp_path / "tables"
    assert main(["fleet", "reprocess", str(archive / "north"), str(archive / "south"), "--out", str(out),
                 "--workers", "1", "--window-s", "10"]) == 0
    capsys.readouterr()
    garbage = _files(out, "modes")[0]
    garbage.write_bytes(b"not parquet at all")
    typed = [f for f in _files(out, "windows") if "box=south" in str(f)][0]
    t = pq.read_table(typed)
    pq.write_table(pa.table({c: pa.array(["a"] * t.num_rows) for c in t.column_names}), typed)
    assert main(["fleet", "report", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    skipped = summary["skipped_files"]
    assert len(skipped) == 2 and str(garbage) in skipped[0] + skipped[1] and str(typed) in skipped[0] + skipped[1]
    assert "north" in summary["boxes"] and summary["boxes"]["north"]["days"][DAY]["data_s"] > 0
    assert main(["fleet", "report", str(out)]) == 0
    printed = capsys.readouterr().out
    assert printed.count("table file skipped") == 2 and str(typed) in printed


def test_the_same_recording_from_two_places_is_reported_once(archive, tmp_path, capsys):
    # a day's file in the archive and a copy of it in another folder, given together: both were
    # re-processed (two names) and the report summed them, twice the data the box recorded and
    # every mode "over 2 windows" with no scatter
    import shutil

    (f,) = sorted((archive / "north").rglob("*.mcap"))
    copy = tmp_path / "mirror" / "north" / DAY / "copy.mcap"
    copy.parent.mkdir(parents=True)
    shutil.copy(f, copy)
    one, two = tmp_path / "one", tmp_path / "two"
    assert main(["fleet", "reprocess", str(archive / "north"), "--out", str(one), "--workers", "1",
                 "--window-s", "10"]) == 0
    assert main(["fleet", "reprocess", str(archive / "north"), str(tmp_path / "mirror"), "--out", str(two),
                 "--workers", "1", "--window-s", "10"]) == 0
    capsys.readouterr()
    assert main(["fleet", "report", str(one), "--json"]) == 0
    a = json.loads(capsys.readouterr().out)
    assert main(["fleet", "report", str(two), "--json"]) == 0
    b = json.loads(capsys.readouterr().out)
    assert b["boxes"]["north"]["days"] == a["boxes"]["north"]["days"]
    assert b["boxes"]["north"]["modes"] == a["boxes"]["north"]["modes"]
    assert b["duplicated_rows"]["windows"] > 0 and a["duplicated_rows"] == {}
    assert main(["fleet", "report", str(two)]) == 0
    assert "counted once" in capsys.readouterr().out


def test_report_without_matplotlib_says_what_to_install(archive, tmp_path, monkeypatch, capsys):
    out = tmp_path / "tables"
    (out / "windows" / "box=x" / f"day={DAY}").mkdir(parents=True)
    import pyarrow as pa

    pq.write_table(pa.table({"t_gps_ns": [0], "window_s": [60.0], "samples": [10], "expected_samples": [10],
                             "completeness": [1.0], **{k: [0.0] for k in (
                                 "height_mean_m", "sigma_mean_m", "dynamic_min_m", "dynamic_max_m",
                                 "dynamic_rms_m", "deflection_min_m", "deflection_max_m")}}),
                   out / "windows" / "box=x" / f"day={DAY}" / "a.parquet")
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    assert main(["fleet", "report", str(out), "--plot", str(tmp_path / "p")]) == 2
    assert "optional 'plot' dependency" in capsys.readouterr().err
    assert fleet_report(str(out))["boxes"]["x"]["days"][DAY]["data_s"] == 60.0


def test_inputs_and_addresses_are_read_as_said():
    from firmware_host.cli import args as kinds

    assert kinds.scheduler_address("10.0.0.5:8786") == "tcp://10.0.0.5:8786"
    assert kinds.scheduler_address("tls://head:8786") == "tls://head:8786"
    assert kinds.archive_input("s3://bucket/prefix") == "s3://bucket/prefix"
    assert box_hint("s3://b/archive/north/2026-01-08/x.mcap") == "north"
    assert box_hint("/data/x.mcap") == ""


def test_reads_what_the_archive_uploader_shipped(archive, client, tmp_path, s3_server, s3_bucket):  # noqa: F811
    """Issue 21's contract: fleet reprocess reads the archive the box's uploader wrote, as it is
    (its layout <prefix>/<box.id>/<YYYY-MM-DD>/ and the manifest beside the recordings)."""
    import shutil

    from firmware_host.archive.settings import ArchiveSettings
    from firmware_host.archive.stores import S3Store
    from firmware_host.archive.uploader import Uploader

    folder = tmp_path / "rec"
    folder.mkdir()
    src = next((archive / "north").rglob("*.mcap"))
    shutil.copy(src, folder / src.name)
    up = Uploader(ArchiveSettings(url=f"s3://{s3_bucket}/shipped", box_id="north", retry_s=0.0, retry_max_s=0.0),
                  folder, store=S3Store(s3_server.filesystem()))
    up.finished(folder / src.name)
    for _ in range(5):
        if up.run_once() or up.status().files_waiting == 0:
            break
    assert up.status().files_verified == 1, up.status()
    fs = s3_server.filesystem()
    assert fs.glob(f"{s3_bucket}/shipped/north/*/manifest.json")  # the uploader's own layout
    opts = s3_server.storage_options()
    listed = list_sources([f"s3://{s3_bucket}/shipped"], opts)
    assert [s.box_hint for s in listed] == ["north"] and listed[0].url.endswith(src.name)
    rep = reprocess(None, str(tmp_path / "out"), sources=listed, client=client, options=opts)
    assert rep["failed"] == [] and [d["box"] for d in rep["done"]] == ["north"]
    assert _files(tmp_path / "out", "state")


@pytest.mark.parametrize("name, body, words", [
    ("deep.json", "[" * 100_000 + "]" * 100_000, "not JSON: nested deeper"),
    ("deep.toml", "a = " + "[" * 100_000 + "]" * 100_000, "not valid TOML: nested deeper"),
    ("bad.toml", "a = \n", "not valid TOML"),
])
def test_storage_options_that_are_not_a_table_are_one_line_naming_the_file(tmp_path, name, body, words):
    # JSON nested past the parser's depth raised RecursionError out of `fleet reprocess`; the TOML
    # is read by the configuration's one parser
    from firmware_host.fleet.sources import SourceError, storage_options

    path = tmp_path / name
    path.write_text(body)
    with pytest.raises(SourceError, match=words) as info:
        storage_options(str(path))
    assert str(info.value).startswith(f"{path}: ")
