"""The status page's server: read-only, what it serves, and a box that goes on without it."""
from __future__ import annotations

import json
import logging
import socket
import subprocess
import sys
import threading
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from firmware_host.backends import make_backend
from firmware_host.compose import build_box
from firmware_host.config import ConfigError, default, loads
from firmware_host.live_state import LiveSnapshot, LiveState
from firmware_host.web.feed import WebFeed
from firmware_host.web.server import StatusServer

REPO = Path(__file__).resolve().parents[2]
ENDPOINTS = ("/", "/api/status", "/api/series", "/api/spectrum", "/api/events",
             "/static/app.js", "/static/vendor/uPlot.iife.min.js")


def get(url, method="GET", timeout=5):
    req = urllib.request.Request(url, method=method)
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, r.headers.get("Content-Type", ""), r.read(2_000_000)
    except urllib.error.HTTPError as e:
        return e.code, e.headers.get("Content-Type", ""), e.read()


@pytest.fixture
def server(tmp_path):
    live, feed = LiveState(), WebFeed(60)
    live.publish(LiveSnapshot(t_gps_ns=1_451_908_000 * 10**9, height_m=45.0123, dynamic_m=0.0021))
    t = 1_451_908_000 * 10**9 + np.arange(250, dtype=np.int64) * 8_000_000
    feed.series.push(t, height_m=45 + np.zeros(len(t)), dynamic_m=np.zeros(len(t)))
    s = StatusServer("127.0.0.1", 0, live, feed, tmp_path, update_s=0.1)
    assert s.start()
    yield s
    s.stop()


def test_every_endpoint_answers_a_get(server):
    for path in ENDPOINTS[:4] + ENDPOINTS[5:]:
        code, ctype, body = get(server.url.rstrip("/") + path)
        assert code == 200, (path, body[:200])
    st = json.loads(get(server.url + "api/status")[2])
    assert st["snapshot"]["height_m"] == 45.0123 and st["snapshot"]["fix_type"] == "none"
    assert st["recording"]["free_bytes"] > 0 and st["history_s"] == 60
    series = json.loads(get(server.url + "api/series")[2])
    assert series["seq"] == len(series["t_gps_ns"]) == 40  # 2 s at 20 Hz
    assert len(json.loads(get(server.url + f"api/series?since={series['seq'] - 3}")[2])["t_gps_ns"]) == 3
    # the page and its plotting library come from the box itself, not from a CDN
    page = get(server.url)[2].decode()
    assert 'name="viewport"' in page and "/static/vendor/uPlot.iife.min.js" in page and "https://" not in page


def test_the_event_stream_sends_updates(server):
    with urllib.request.urlopen(server.url + "api/events", timeout=5) as r:
        assert r.headers["Content-Type"].startswith("text/event-stream")
        events = []
        while len([e for e in events if e == b"event: update"]) < 3:
            line = r.readline().strip()
            if line.startswith(b"event:"):
                events.append(line)
            elif line.startswith(b"data: {\"status\""):
                msg = json.loads(line[6:])
                assert msg["status"]["snapshot"]["height_m"] == 45.0123
    assert events[0] == b"event: spectrum"


@pytest.mark.parametrize("method", ["POST", "PUT", "DELETE", "PATCH"])
def test_nothing_changes_the_box_through_the_page(server, method):
    for path in ENDPOINTS:
        code, _, _ = get(server.url.rstrip("/") + path, method=method)
        assert code == 405, (method, path, code)


def test_a_bad_query_says_what_is_allowed(server):
    code, _, body = get(server.url + "api/series?since=x")
    assert code == 400 and b"since='x' is not allowed: a whole number >= 0" in body


def test_a_port_already_taken_is_said_and_not_fatal(tmp_path, caplog):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        srv = StatusServer("127.0.0.1", port, LiveState(), WebFeed(60), tmp_path)
        with caplog.at_level(logging.WARNING, logger="midspan.web"):
            assert srv.start() is False
        srv.stop()
    assert srv.url is None and "in use" in srv.error
    assert f"cannot listen on 127.0.0.1:{port}" in caplog.text and "goes on without the page" in caplog.text


def test_simulate_goes_on_when_the_page_cannot_listen(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "firmware_host", "simulate", "--duration", "6", "--no-modbus",
                            "--web", f"127.0.0.1:{port}", "--out", str(tmp_path / "rec")],
                           cwd=REPO, capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"status page: cannot listen on 127.0.0.1:{port}" in r.stderr
    assert list((tmp_path / "rec").glob("*.mcap"))  # recorded all the same


def test_web_keys_are_checked():
    cfg = default()
    assert (cfg["web.enabled"], cfg["web.host"], cfg["web.port"]) == (True, "127.0.0.1", 8080)
    with pytest.raises(ConfigError, match='web.host = "localhost" is not allowed: expected an IP address'):
        loads('[web]\nhost = "localhost"')
    with pytest.raises(ConfigError, match="web.port"):
        loads("[web]\nport = 70000")


def _sim_cfg(tmp_path, **extra):
    changes = {"box.backend": "sim", "recorder.out_dir": str(tmp_path / "rec"), "recorder.fsync": False,
               "modbus.tcp.enabled": False, "modbus.thresholds_file": "", "web.port": 0, **extra}
    return default().with_(**{k.replace(".", "__"): v for k, v in changes.items()})


def test_the_composed_box_serves_what_it_publishes(tmp_path):
    """build_box (``run`` and ``simulate``) wires the page to the box's own snapshot and feed."""
    cfg = _sim_cfg(tmp_path)
    box = build_box(cfg, make_backend(cfg, duration_s=30.0))
    try:
        assert box.start_web()
        box.run(threading.Event(), 30.0)  # (the fused height comes after ~20 s: issue 14)
        st = json.loads(get(box.web.url + "api/status")[2])
        snap = box.live.latest()
        assert np.isfinite(snap.height_m)
        assert st["snapshot"]["t_gps_ns"] == snap.t_gps_ns and st["snapshot"]["height_m"] == snap.height_m
        assert {"accel", "gnss", "pps", "timesync", "recorder"} <= set(st["devices"])
        assert st["recording"]["current"]["path"] == str(box.rec.current_file)
        series = json.loads(get(box.web.url + "api/series")[2])
        assert series["seq"] > 0 and series["t_gps_ns"][-1] <= box.proc.last_row["t_gps_ns"]
        url = box.web.url
    finally:
        box.close()
    with pytest.raises(urllib.error.URLError):
        get(url + "api/status", timeout=2)


def test_no_page_when_the_configuration_says_so(tmp_path):
    cfg = _sim_cfg(tmp_path, **{"web.enabled": False})
    box = build_box(cfg, make_backend(cfg, duration_s=1.0))
    try:
        assert box.web is None and box.proc.feed is None and box.start_web() is False
    finally:
        box.close()


def test_a_since_past_any_seq_is_an_empty_answer_not_a_server_error(server):
    seq = json.loads(get(server.url + "api/series")[2])["seq"]
    for since in (seq + 5, 10**30):
        code, _, body = get(server.url + f"api/series?since={since}")
        assert code == 200, (since, body[:200])
        answer = json.loads(body)
        assert answer["seq"] == seq and answer["t_gps_ns"] == []


def test_a_malformed_request_is_refused_without_a_traceback_in_the_log(server, caplog):
    host, port = server.address
    with caplog.at_level(logging.DEBUG, logger="aiohttp"):
        for head in (b"GET /api/status HTTP/1.1\r\nHost: x\r\nX-Big: " + b"a" * 100_000 + b"\r\n\r\n",
                     b"GET /api/status HTTP/1.1\r\nHost: x\r\nContent-Length: -5\r\n\r\n",
                     b"GET / HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\n\r\nzz\r\n"):
            with socket.create_connection((host, port), timeout=5) as s:
                s.sendall(head)
                reply = s.recv(200)
                assert reply.startswith(b"HTTP/1.") and reply.split(b" ")[1] == b"400", reply
        assert get(server.url + "api/status")[0] == 200  # the page goes on
    assert not [r for r in caplog.records if r.exc_info], [r.getMessage() for r in caplog.records if r.exc_info]
    said = [r.getMessage() for r in caplog.records if r.name == "aiohttp.server"]
    assert len(said) == 3 and all("bad request from 127.0.0.1" in m for m in said), said
