"""The status page in a real browser (headless system Chromium through playwright) against a
running ``midspan simulate --realtime``: what it shows is what Modbus serves and the MCAP
records, its plot moves, and a lost device shows within 2 s.

Skipped, saying why, where playwright or Chromium is missing (``.ci/system-deps`` installs
Debian's chromium when run as root; playwright is in the ``test`` extra).
"""
from __future__ import annotations

import time

import numpy as np
import pytest
from pymodbus.client import ModbusTcpClient

from firmware_host import sample_schemas
from firmware_host.mcap_read import iter_rows
from firmware_host.modbus_map import RegisterCodec, Table, table_size

from . import browser

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(bool(browser.why_no_browser()), reason=browser.why_no_browser() or "-")]

# What the page shows, read at one instant: the epoch of its snapshot (an attribute, full
# precision) and the values as displayed (text, rounded by the page).
READ_PAGE = """() => ({
  t: document.getElementById('epoch').dataset.tGpsNs,
  height_m: document.getElementById('v-height_m').textContent,
  dynamic_mm: document.getElementById('v-dynamic_m').textContent,
  long_period_m: document.getElementById('v-long_period_m').textContent,
  points: window.midspan.t.length,
})"""
# Half a unit of the last digit shown: height and long-period in m with 4 decimals,
# dynamic in mm with 2; the MCAP rounds heights and displacements to their stated step
# (sample_schemas.STREAMS, 2**-17 m: half a step 3.8e-6 m; it kept 6 decimals while it was
# JSON); a float32 register holds ~7 significant digits (half an ulp at 64-128 m: 3.8e-6 m).
SHOWN_HEIGHT_M = 0.5e-4
SHOWN_DYNAMIC_M = 0.5e-5
MCAP_M = max(sample_schemas.resolution("/fusion/state", k) for k in ("height_m", "dynamic_m", "long_period_m")) / 2
F32_HALF_ULP_M = 3.9e-6


@pytest.fixture
def run(tmp_path):
    web, mb = browser.free_port(), browser.free_port()
    started = []

    def start(duration_s, *extra):
        p = browser.start_simulate(tmp_path / "rec", web, mb, duration_s, *extra)
        started.append(p)
        return p, f"http://127.0.0.1:{web}/", mb

    yield start
    for p in started:
        browser.stop(p)


def modbus_reader(port):
    codec, n = RegisterCodec(), table_size(Table.INPUT_REGISTER)
    client = ModbusTcpClient("127.0.0.1", port=port, timeout=2)
    assert client.connect(), f"no Modbus server on 127.0.0.1:{port}"

    def read() -> dict:
        rr = client.read_input_registers(0, count=n)
        assert not rr.isError(), rr
        return codec.decode_input_registers(rr.registers)
    return client, read


def test_values_shown_match_modbus_and_the_recording_and_the_plot_moves(run, tmp_path):
    from playwright.sync_api import sync_playwright

    p, base, mb = run(48)
    # the fused stream, whose epochs /fusion/state records (before it the page shows the
    # receiver's own height, flagged GNSS-only, which has no slow part yet)
    browser.wait_status(base, p, lambda s: s["snapshot"].get("height_source") == "fused")
    client, modbus = modbus_reader(mb)
    samples = []
    with sync_playwright() as pw:
        b = browser.launch(pw)
        page = b.new_page(viewport={"width": 1280, "height": 800})
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(base)
        page.wait_for_function("window.midspan && window.midspan.t.length > 0", timeout=15000)
        canvas = page.locator("#plot canvas")
        before = (page.evaluate(READ_PAGE)["points"], canvas.screenshot())
        for _ in range(20):
            shown = page.evaluate(READ_PAGE)  # the page, then Modbus right after
            samples.append((shown, modbus()))
            time.sleep(0.3)
        after = (page.evaluate(READ_PAGE)["points"], canvas.screenshot())
        b.close()
    client.close()
    assert not errors
    # the plot updates: more points, and the canvas drawn differently
    assert after[0] > before[0]
    assert after[1] != before[1]
    assert p.wait(timeout=90) == 0, p.stderr.read().decode()[-2000:]

    rows = {r["t_gps_ns"]: r for r in iter_rows(str(tmp_path / "rec"), "/fusion/state")}
    epochs = set()
    for shown, reg in samples:
        t_page, t_reg = int(shown["t"]), int(reg["t_gps_ns"])
        epochs.add(t_page)
        page_h, page_dyn = float(shown["height_m"]), float(shown["dynamic_mm"]) * 1e-3
        page_lp = float(shown["long_period_m"])
        # the page shows exactly the recorded epoch, to the digits it shows
        r = rows[t_page]
        assert abs(page_h - r["height_m"]) <= SHOWN_HEIGHT_M + MCAP_M
        assert abs(page_dyn - r["dynamic_m"]) <= SHOWN_DYNAMIC_M + MCAP_M
        # the recording's slow part is height_m - dynamic_m (storage14), two stepped values:
        # up to a half step of each from the live one
        assert abs(page_lp - r["long_period_m"]) <= SHOWN_HEIGHT_M + 2 * MCAP_M
        # Modbus was read just after: a newer epoch (the page updates at 2 Hz, the snapshot
        # at 10 Hz), so the two agree within what the recording says changed between them
        q = rows[t_reg]
        assert t_reg >= t_page
        # (the recorded change q - r is off the live one by up to two half steps, one of each)
        assert abs(page_h - reg["height_m"]) <= (abs(q["height_m"] - r["height_m"]) + SHOWN_HEIGHT_M
                                                 + 2 * MCAP_M + F32_HALF_ULP_M)
        assert abs(page_dyn - reg["dynamic_m"]) <= (abs(q["dynamic_m"] - r["dynamic_m"]) + SHOWN_DYNAMIC_M
                                                    + 2 * MCAP_M + 1e-9)
    assert len(epochs) > 5  # the values moved while they were compared


def test_a_lost_accelerometer_shows_within_2_s(run):
    """The accelerometer stops answering at 30 s of world time (``accel_unplug``). The test
    polls Modbus and the page together: the last poll at which Modbus' sample count still
    grew is when the box last had samples (late by at most one poll, 0.05 s, plus the 0.1 s
    snapshot period); the page must show the accelerometer not ok, with a reason, within
    2 s of it."""
    from playwright.sync_api import sync_playwright

    p, base, mb = run(45, "--fault", "accel_unplug:30:45")
    browser.wait_status(base, p, lambda s: s["devices"].get("accel", {}).get("state") == "ok")
    client, modbus = modbus_reader(mb)
    with sync_playwright() as pw:
        b = browser.launch(pw)
        page = b.new_page(viewport={"width": 390, "height": 844})
        page.goto(base)
        page.wait_for_selector("#dev-accel[data-state='ok']", timeout=15000)
        last_count, last_growth, shown = -1, None, None
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and shown is None:
            count = int(modbus()["sample_count"])
            now = time.monotonic()
            if count > last_count:
                last_count, last_growth = count, now
            row = page.evaluate("""() => { const r = document.getElementById('dev-accel');
                return r ? [r.dataset.state, r.querySelector('.reason').textContent] : null; }""")
            if row is not None and row[0] != "ok":
                shown = (time.monotonic(), row)
            time.sleep(0.05)
        b.close()
    client.close()
    assert shown is not None, "the page never showed the accelerometer lost"
    state, reason = shown[1]
    assert state in ("degraded", "failed") and reason  # with its reason
    print(f"the lost accelerometer was shown {shown[0] - last_growth:.2f} s after its last sample ({state}: {reason})")
    assert shown[0] - last_growth <= 2.0, f"shown {shown[0] - last_growth:.2f} s after the last sample"


def _page_server(tmp_path, snapshot, modes_payload):
    """The server alone on a snapshot and a feed made here (no simulate)."""
    from firmware_host.live_state import LiveState
    from firmware_host.web.feed import WebFeed
    from firmware_host.web.server import StatusServer

    live, feed = LiveState(), WebFeed(60)
    live.publish(snapshot)
    t = snapshot.t_gps_ns - np.arange(400, dtype=np.int64)[::-1] * 50_000_000
    x = 0.002 * np.sin(2 * np.pi * 1.7 * np.arange(400) / 20)
    cols = {"height_m": 45 + x, "dynamic_m": x}
    if np.isfinite(snapshot.deflection_m):  # a datum: the deflection too
        cols["deflection_m"] = -0.012 + x
    feed.series.push(t, **cols)
    f = np.arange(600) / 60
    feed.publish_modes(modes_payload, f, 1e-8 + 1e-5 * np.exp(-((f - 1.7) / 0.05) ** 2))
    srv = StatusServer("127.0.0.1", 0, live, feed, tmp_path)
    assert srv.start()
    return srv


@pytest.mark.parametrize("later_fields", [False, True])
def test_fields_other_parts_add_later_show_when_present_and_break_nothing_when_absent(tmp_path, later_fields):
    """deflection_m in the snapshot (NaN until a datum exists) and damping per mode (the
    mode identifier) in /fusion/modes: shown when the box sends them; without a datum the
    deflection says so and the plot shows the height, and no damping column breaks nothing."""
    from playwright.sync_api import sync_playwright

    from firmware_host.live_state import LiveSnapshot

    t = 1_451_908_000 * 10**9
    snap = LiveSnapshot(t_gps_ns=t, height_m=45.0123, dynamic_m=0.0021,
                        **({"deflection_m": -0.01234} if later_fields else {}))
    modes = {"t_gps_ns": t, "window_s": 300.0, "freq_hz": [1.7], "amplitude_m": [0.002], "snr_db": [30.0]}
    if later_fields:
        modes["damping_ratio"] = [0.0123]
    srv = _page_server(tmp_path, snap, modes)
    try:
        with sync_playwright() as pw:
            b = browser.launch(pw)
            page = b.new_page(viewport={"width": 390, "height": 844})
            errors = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(srv.url)
            page.wait_for_function("window.midspan && window.midspan.t.length > 0 && window.midspan.spectrum")
            page.wait_for_selector("#modes tr td")
            deflection = page.locator("#v-deflection_m")
            damping = page.locator("#modes td.damping").first
            title = page.locator("#plot-title").text_content()
            if later_fields:
                assert deflection.is_visible() and deflection.text_content() == "-12.34"
                assert damping.is_visible() and damping.text_content() == "1.23 %"
                assert title == "Deflection from the datum"
            else:
                assert deflection.is_visible() and deflection.text_content() == "no datum"
                assert not damping.is_visible()
                assert title == "Height and dynamic deflection"
            assert page.locator("#modes td").nth(1).text_content() == "1.700 Hz"
            if later_fields:
                # a mode narrower than its 300 s window resolves (a line, as the simulated deck's
                # steady sines): its damping shown as the bound 1 / (f T), not as "0.00 %"
                srv.feed.publish_modes({**modes, "t_gps_ns": t + 10**9, "damping_ratio": [2e-6]})  # a new window
                page.wait_for_function("document.querySelector('#modes td.damping').textContent.startsWith('<')")
                assert damping.text_content() == f"< {100 / (1.7 * 300):.2f} %"
            # a phone's width: nothing wider than the screen
            assert page.evaluate("document.documentElement.scrollWidth") <= 390
            b.close()
        assert not errors
    finally:
        srv.stop()
