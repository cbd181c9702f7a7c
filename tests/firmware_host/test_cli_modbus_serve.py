"""The demo server command and its synthetic source."""
from __future__ import annotations

import math
import re
import subprocess
import sys
import time

import pytest
from pymodbus.client import ModbusTcpClient

from firmware_host.alarms import AlarmEvaluator, AlarmThresholds
from firmware_host.cli.modbus_serve import SyntheticSource
from firmware_host.modbus_map import INPUT_REGISTER_COUNT, RegisterCodec


def test_synthetic_source_window_statistics_and_alarms():
    src = SyntheticSource(rate_hz=100.0, mode_freq_hz=2.0, amp_m=0.01, window_s=5.0, t0_gps_ns=10**18,
                          evaluator=AlarmEvaluator(AlarmThresholds(dynamic_limit_m=0.008)))
    snaps = [src.snapshot(k) for k in range(600)]
    last = snaps[-1]
    assert last.t_gps_ns == 10**18 + 599 * 10_000_000 and last.heartbeat == 599
    assert last.rms_m == pytest.approx(0.01 / math.sqrt(2), rel=1e-3)
    # 2 Hz sampled at 100 Hz misses the crests by up to half a sample: within 0.5 %
    assert last.p2p_m == pytest.approx(0.02, rel=5e-3) and last.peak_m == pytest.approx(0.01, rel=5e-3)
    assert last.p2p_m <= 0.02 and last.peak_m <= 0.01
    first_alarm = next(i for i, s in enumerate(snaps) if s.alarms.dynamic)
    assert 0 < first_alarm < 25 and snaps[first_alarm].alarms.changed == ("dynamic",)
    assert last.alarms.dynamic and not last.alarms.freq_shift


def test_modbus_serve_command_serves_the_source():
    proc = subprocess.Popen([sys.executable, "-m", "firmware_host.cli.modbus_serve", "--port", "0",
                             "--rate-hz", "50", "--duration-s", "20"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        m = re.search(r"tcp 127\.0\.0\.1:(\d+)", line)
        assert m, line + proc.stderr.read() if proc.poll() is not None else line
        with ModbusTcpClient("127.0.0.1", port=int(m[1]), timeout=2) as c:
            assert c.connect()
            codec = RegisterCodec()
            d1 = codec.decode_input_registers(c.read_input_registers(0, count=INPUT_REGISTER_COUNT).registers)
            d2, deadline = d1, time.monotonic() + 3
            while d2["t_gps_ns"] == d1["t_gps_ns"] and time.monotonic() < deadline:
                time.sleep(0.005)
                d2 = codec.decode_input_registers(c.read_input_registers(0, count=INPUT_REGISTER_COUNT).registers)
        assert d2["t_gps_ns"] > d1["t_gps_ns"] > 0 and d2["fix_type"] == 4
        assert abs(d2["dynamic_m"]) <= 0.0121 and d2["mode1_freq_hz"] == pytest.approx(2.04, rel=1e-6)
    finally:
        proc.terminate()
        proc.wait(10)
    assert proc.returncode == 0


@pytest.mark.parametrize("rate", ["1e9", "0.001"])
def test_a_snapshot_rate_its_window_cannot_hold_is_one_line(capsys, rate):
    """1e9 Hz would size the 10 s statistics window at 1e10 samples (75 GiB); 0.001 Hz gives it
    fewer than two."""
    from firmware_host.cli import main

    assert main(["modbus-serve", "--port", "0", "--rate-hz", rate, "--duration-s", "1"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--rate-hz" in err and "a number in 0.2..4000 Hz" in err, err


def test_a_slow_rate_still_stops_at_the_duration():
    t0 = time.monotonic()
    out = subprocess.run([sys.executable, "-m", "firmware_host.cli.modbus_serve", "--port", "0",
                          "--rate-hz", "0.2", "--duration-s", "1"], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    assert time.monotonic() - t0 < 4.5  # not the 5 s of its first period (1-2 s of it is the start)
