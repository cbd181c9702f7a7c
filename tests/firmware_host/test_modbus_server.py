"""The Modbus export against independent clients: mbpoll (TCP and RTU on a socat pty pair),
pymodbus' own clients, and hostile frames on raw sockets. Loopback and kernel-chosen free ports only."""
from __future__ import annotations

import asyncio
import json
import math
import os
import random
import re
import shutil
import socket
import struct
import subprocess
import threading
import time

import pytest
import serial
from pymodbus.client import AsyncModbusTcpClient, ModbusSerialClient, ModbusTcpClient
from pymodbus.framer import FramerRTU

from firmware_host.alarms import AlarmState, AlarmThresholds, ThresholdStore
from firmware_host.errors import ConfigError
from firmware_host.live_state import LiveSnapshot, LiveState
from firmware_host.modbus_map import (
    DISCRETE_INPUT_COUNT, HOLDING_REGISTER_COUNT, INPUT_REGISTER_COUNT, POINT_BY_NAME, RegisterCodec,
)
from firmware_host.modbus_server import (MAX_PENDING_PER_CONNECTION, ModbusConfig, ModbusError, ModbusExport, RateLimit,
                                          check_request_pdu)

HOST = "127.0.0.1"
MBPOLL = shutil.which("mbpoll")
SOCAT = shutil.which("socat")
needs_mbpoll = pytest.mark.skipif(MBPOLL is None, reason="mbpoll not installed (apt-get install mbpoll; see .ci/system-deps)")
needs_socat = pytest.mark.skipif(SOCAT is None, reason="socat not installed (apt-get install socat; see .ci/system-deps)")


def sample_snapshot(**kw) -> LiveSnapshot:
    base = dict(t_gps_ns=1_418_000_000_987_654_321, height_m=48.3125, dynamic_m=-0.01234, long_period_m=0.0041,
                vel_mps=0.0215, rms_m=0.0085, p2p_m=0.0241, peak_m=0.0121, window_s=10.0,
                mode_freqs_hz=(2.04, 5.92), mode_amps_m=(0.012, 0.0015), bias_mps2=0.00213, scale=1.0003,
                sigma_m=0.0042, fix_type="rtk_fixed", num_sats=17, pps_state="locked",
                timesync_uncertainty_ns=850, sample_count=123456, gap_count=2, gnss_age_ms=40, uptime_s=3600,
                heartbeat=4242, alarms=AlarmState(long_period=True))
    base.update(kw)
    return LiveSnapshot(**base)


@pytest.fixture
def make_export(tmp_path):
    started = []

    def make(config=None, live=None, **kw):
        cfg = {"tcp": {"bind": HOST, "port": 0}, "thresholds_file": ""}
        cfg.update(config or {})
        live = live or LiveState(sample_snapshot())
        ex = ModbusExport(cfg, live, **kw)
        ex.start()
        started.append(ex)
        return ex

    yield make
    for ex in started:
        ex.stop()


def tcp_client(ex) -> ModbusTcpClient:
    c = ModbusTcpClient(ex.tcp_address[0], port=ex.tcp_address[1], timeout=2, retries=0)
    assert c.connect()
    return c


def mbpoll(*args, timeout_s=1.0):
    """Run mbpoll once; returns (returncode, {reference: text}, stderr)."""
    out = subprocess.run([MBPOLL, "-1", "-q", "-o", str(timeout_s), *map(str, args)],
                         capture_output=True, text=True, timeout=15)
    values = {int(m[1]): m[2].split()[0] for m in re.finditer(r"^\[(\d+)\]:\s+(\S.*)$", out.stdout, re.M)}
    return out.returncode, values, out.stderr


def mbpoll_tcp(ex, *args, write=()):
    """mbpoll against the export's TCP port; ``write`` values go after the host, as mbpoll wants."""
    return mbpoll("-m", "tcp", "-p", ex.tcp_address[1], *args, HOST, *write)


def ref(name: str) -> int:
    return POINT_BY_NAME[name].number


# ---- raw Modbus/TCP ------------------------------------------------------------------

def raw_connect(ex, source: str | None = None) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.settimeout(2.0)
    if source:
        s.bind((source, 0))
    s.connect(ex.tcp_address)
    return s


def recv_exact(s: socket.socket, n: int) -> bytes:
    buf = b""
    while len(buf) < n:
        chunk = s.recv(n - len(buf))
        if not chunk:
            raise ConnectionError("closed by server")
        buf += chunk
    return buf


def mbap(tid: int, pdu: bytes, unit: int = 1) -> bytes:
    return struct.pack(">HHHB", tid, 0, len(pdu) + 1, unit) + pdu


def transact(s: socket.socket, frame: bytes) -> tuple[int, int, bytes]:
    """Send a frame; return (tid, unit, pdu) of the response."""
    s.sendall(frame)
    tid, pid, length, unit = struct.unpack(">HHHB", recv_exact(s, 7))
    assert pid == 0
    return tid, unit, recv_exact(s, length - 1)


def read_ok(s: socket.socket, tid: int = 99) -> None:
    rtid, _, pdu = transact(s, mbap(tid, struct.pack(">BHH", 4, 0, INPUT_REGISTER_COUNT)))
    assert rtid == tid and pdu[0] == 4 and pdu[1] == 2 * INPUT_REGISTER_COUNT


def closed_by_server(s: socket.socket) -> bool:
    try:
        return s.recv(16) == b""
    except ConnectionResetError:
        return True
    except socket.timeout:
        return False


# ---- tests: values ---------------------------------------------------------------------

def test_registers_equal_the_published_snapshot_pymodbus_client(make_export):
    live = LiveState(sample_snapshot())
    ex = make_export(live=live)
    codec = RegisterCodec()
    with tcp_client(ex) as c:
        for snap in (sample_snapshot(), sample_snapshot(t_gps_ns=5, height_m=-3.25, mode_freqs_hz=(), mode_amps_m=(),
                                                        alarms=AlarmState(dynamic=True))):
            live.publish(snap)
            rr = c.read_input_registers(0, count=INPUT_REGISTER_COUNT, device_id=1)
            assert not rr.isError()
            assert tuple(rr.registers) == codec.encode_snapshot(snap).input_registers
            d = codec.decode_input_registers(rr.registers)
            assert d["t_gps_ns"] == snap.t_gps_ns and d["height_m"] == pytest.approx(snap.height_m, rel=1e-7)
            di = c.read_discrete_inputs(0, count=DISCRETE_INPUT_COUNT, device_id=1)
            assert di.bits[:DISCRETE_INPUT_COUNT] == list(codec.encode_snapshot(snap).discrete_inputs)
        hr = c.read_holding_registers(0, count=HOLDING_REGISTER_COUNT, device_id=1)
        assert codec.decode_holding_registers(hr.registers)["dynamic_limit_m"] == pytest.approx(0.05)


def test_one_response_is_one_snapshot_while_the_producer_publishes(make_export):
    live = LiveState(LiveSnapshot(t_gps_ns=1, height_m=1.0, dynamic_m=-1.0, sample_count=1))
    ex = make_export(live=live)
    stop = threading.Event()

    def produce():
        k = 1
        while not stop.is_set() and k < 2_000_000:
            k += 1
            live.publish(LiveSnapshot(t_gps_ns=k, height_m=float(k), dynamic_m=-float(k), sample_count=k,
                                      sigma_m=float(k)))
            if k % 50 == 0:
                time.sleep(0)

    t = threading.Thread(target=produce)
    t.start()
    codec, seen = RegisterCodec(), set()
    try:
        with tcp_client(ex) as c:
            for _ in range(300):
                d = codec.decode_input_registers(c.read_input_registers(0, count=INPUT_REGISTER_COUNT).registers)
                k = d["t_gps_ns"]
                assert d["height_m"] == k and d["dynamic_m"] == -k and d["sample_count"] == k and d["sigma_m"] == k
                seen.add(k)
    finally:
        stop.set()
        t.join()
    assert len(seen) > 10  # the producer really was replacing snapshots under the reads


@needs_mbpoll
@pytest.mark.parametrize("order", ["ABCD", "CDAB"])
def test_mbpoll_reads_floats_in_the_configured_word_order(make_export, order):
    snap = sample_snapshot()
    ex = make_export({"word_order": order})
    # mbpoll's default is CDAB (low word first); -B selects ABCD.
    right, wrong = (["-B"], []) if order == "ABCD" else ([], ["-B"])
    rc, v, err = mbpoll_tcp(ex, "-t", "3:float", *right, "-r", ref("height_m"), "-c", 3)
    assert rc == 0, err
    assert float(v[ref("height_m")]) == pytest.approx(snap.height_m, rel=1e-5)
    assert float(v[ref("dynamic_m")]) == pytest.approx(snap.dynamic_m, rel=1e-5)
    assert float(v[ref("long_period_m")]) == pytest.approx(snap.long_period_m, rel=1e-5)
    rc, v, err = mbpoll_tcp(ex, "-t", "3:float", *wrong, "-r", ref("height_m"), "-c", 1)
    assert rc == 0 and float(v[ref("height_m")]) != pytest.approx(snap.height_m, rel=1e-3)
    rc, v, err = mbpoll_tcp(ex, "-t", "3:int", *right, "-r", ref("sample_count"), "-c", 1)
    assert rc == 0 and int(v[ref("sample_count")]) == snap.sample_count


@needs_mbpoll
def test_mbpoll_integers_alarms_and_exceptions_over_tcp(make_export):
    ex = make_export()
    rc, v, err = mbpoll_tcp(ex, "-t", "3", "-r", ref("heartbeat"), "-c", 4)
    assert rc == 0, err
    assert [int(v[ref(n)]) for n in ("heartbeat", "alarm_bits", "fix_type", "num_sats")] == [4242, 0b010, 4, 17]
    rc, v, err = mbpoll_tcp(ex, "-t", "1", "-r", 1, "-c", DISCRETE_INPUT_COUNT)
    assert rc == 0 and [v[i] for i in range(1, 5)] == ["0", "1", "0", "1"]
    rc, v, err = mbpoll_tcp(ex, "-t", "3", "-r", INPUT_REGISTER_COUNT, "-c", 2)
    assert rc != 0 and "Illegal data address" in err
    rc, v, err = mbpoll_tcp(ex, "-t", "0", "-r", 1)           # coils do not exist
    assert rc != 0 and "Illegal function" in err
    rc, v, err = mbpoll_tcp(ex, "-t", "4:float", "-B", "-r", 1, write=["0.2"])   # read-only by default
    assert rc != 0 and "Illegal function" in err
    rc, v, err = mbpoll_tcp(ex, "-t", "3", "-r", 1, "-c", 1)  # still serving
    assert rc == 0


@needs_mbpoll
def test_threshold_writes_are_range_checked_and_survive_a_restart(make_export, tmp_path):
    path = tmp_path / "thresholds.json"
    cfg = {"allow_writes": True, "thresholds_file": str(path)}
    ex = make_export(cfg)
    rc, _, err = mbpoll_tcp(ex, "-t", "4:float", "-B", "-r", ref("long_period_limit_m"), write=["0.25"])
    assert rc == 0, err
    assert json.loads(path.read_text())["long_period_limit_m"] == 0.25
    assert ex.thresholds.current().long_period_limit_m == 0.25
    before = path.read_bytes()
    rc, _, err = mbpoll_tcp(ex, "-t", "4:float", "-B", "-r", ref("dynamic_limit_m"), write=["30"])    # max 5 m
    assert rc != 0 and "Illegal data value" in err
    rc, _, err = mbpoll_tcp(ex, "-t", "4", "-r", ref("dynamic_limit_m"), write=["7"])     # half a float32
    assert rc != 0 and "Illegal data address" in err
    assert path.read_bytes() == before
    ex.stop()
    ex2 = make_export(cfg)                                     # a restart reads the file
    rc, v, err = mbpoll_tcp(ex2, "-t", "4:float", "-B", "-r", 1, "-c", 5)
    assert rc == 0 and float(v[ref("long_period_limit_m")]) == 0.25 and float(v[ref("dynamic_limit_m")]) == 0.05


def test_pymodbus_write_paths(make_export, tmp_path):
    store = ThresholdStore(tmp_path / "t.json")
    ex = make_export({"allow_writes": True}, thresholds=store)
    codec = RegisterCodec()
    with tcp_client(ex) as c:
        regs = codec.encode_holding(AlarmThresholds(freq_baseline_hz=2.5, freq_shift_limit_pct=3.0))
        assert not c.write_registers(4, list(regs[4:8]), device_id=1).isError()
        assert store.current().freq_baseline_hz == 2.5 and store.current().freq_shift_limit_pct == 3.0
        nan = struct.unpack(">HH", struct.pack(">f", math.nan))
        r = c.write_registers(4, list(nan), device_id=1)
        assert r.isError() and r.exception_code == 3
        r = c.write_register(0, 0x3D4C, device_id=1)
        assert r.isError() and r.exception_code == 2
        r = c.write_registers(HOLDING_REGISTER_COUNT - 2, [0, 0, 0, 0], device_id=1)  # past the end of the table
        assert r.isError() and r.exception_code == 2
    ro = make_export()
    with tcp_client(ro) as c:
        r = c.write_registers(0, list(regs[0:2]), device_id=1)
        assert r.isError() and r.exception_code == 1


def test_allow_list_refuses_other_clients(make_export, caplog):
    refusing = make_export({"allowed_clients": ["127.0.0.2/32", "10.0.0.0/8"]})
    with caplog.at_level("WARNING", logger="firmware_host.modbus_server"):
        for _ in range(5):  # a host retrying in a loop: counted each time, logged once per 10 s
            s = raw_connect(refusing)
            s.sendall(mbap(1, struct.pack(">BHH", 4, 0, 1)))
            assert closed_by_server(s)
            s.close()
    said = [r.getMessage() for r in caplog.records if "allowed_clients" in r.getMessage()]
    assert len(said) == 1 and "127.0.0.1" in said[0], said
    assert refusing.stats.rejected_connections == 5 and refusing.stats.requests == 0
    accepting = make_export({"allowed_clients": ["10.0.0.0/8", "127.0.0.1"]})
    with raw_connect(accepting) as s2:
        read_ok(s2)
    assert accepting.stats.rejected_connections == 0
    assert accepting.client_allowed("::ffff:127.0.0.1") and not accepting.client_allowed("127.0.0.3")


# ---- tests: hostile frames --------------------------------------------------------------

EXCEPTION_CASES = [
    ("unknown function 0x2B (MEI)", bytes((0x2B, 0x0E, 0x01, 0x00)), 0xAB, 1),
    ("unknown function 0x63", bytes((0x63, 1, 2, 3)), 0xE3, 1),
    ("coils are not implemented", struct.pack(">BHH", 1, 0, 1), 0x81, 1),
    ("quantity 0", struct.pack(">BHH", 4, 0, 0), 0x84, 3),
    ("quantity 126", struct.pack(">BHH", 3, 0, 126), 0x83, 3),
    ("PDU longer than the function", struct.pack(">BHHB", 4, 0, 1, 0), 0x84, 3),
    ("PDU shorter than the function", struct.pack(">BH", 4, 0), 0x84, 3),
    ("input address past the map", struct.pack(">BHH", 4, INPUT_REGISTER_COUNT - 1, 2), 0x84, 2),
    ("discrete input past the map", struct.pack(">BHH", 2, DISCRETE_INPUT_COUNT, 1), 0x82, 2),
    ("holding address 65535", struct.pack(">BHH", 3, 0xFFFF, 1), 0x83, 2),
    ("write while read-only", struct.pack(">BHH", 6, 0, 1), 0x86, 1),
]


@pytest.mark.parametrize("name,pdu,fc,code", EXCEPTION_CASES, ids=[c[0] for c in EXCEPTION_CASES])
def test_bad_requests_get_the_right_exception_and_the_connection_goes_on(make_export, name, pdu, fc, code):
    ex = make_export()
    with raw_connect(ex) as s:
        tid, unit, resp = transact(s, mbap(0x1234, pdu, unit=17))
        assert (tid, unit, resp) == (0x1234, 17, bytes((fc, code)))
        read_ok(s)


@pytest.mark.parametrize("frame", [
    struct.pack(">HHHB", 1, 0, 0, 1) + b"\x04",            # length 0
    struct.pack(">HHHB", 1, 0, 300, 1) + b"\x04" * 8,      # length beyond a Modbus ADU
    struct.pack(">HHHB", 1, 7, 6, 1) + struct.pack(">BHH", 4, 0, 1),   # protocol id 7
], ids=["length-0", "length-300", "protocol-id-7"])
def test_impossible_mbap_header_closes_only_that_connection(make_export, frame):
    ex = make_export()
    with raw_connect(ex) as other:
        with raw_connect(ex) as s:
            s.sendall(frame)
            assert closed_by_server(s)
        read_ok(other)
    assert ex.stats.dropped_frames == 1


def test_truncated_mbap_and_random_garbage_never_stop_the_server(make_export):
    ex = make_export()
    with raw_connect(ex) as s:
        s.sendall(b"\x00\x01\x00")                          # truncated MBAP, then hang up
    rng = random.Random(20261214)
    for _ in range(40):
        with raw_connect(ex) as s:
            s.sendall(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40))))
    with raw_connect(ex) as s:
        read_ok(s)
        # Every frame with a sane MBAP header gets exactly one answer, whatever its PDU.
        for tid in range(1, 301):
            pdu = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 12)))
            if rng.random() < 0.5:
                pdu = bytes((rng.choice((2, 3, 4, 6, 16)),)) + pdu[1:]
            rtid, _, resp = transact(s, mbap(tid, pdu))
            assert rtid == tid
            assert resp[0] in (pdu[0], pdu[0] | 0x80)
            if resp[0] & 0x80:
                assert resp[1] == check_request_pdu(pdu, writes_enabled=False) or resp[1] in (2, 3)
        read_ok(s)


# ---- tests: RTU on a pseudo-terminal pair ----------------------------------------------

@pytest.fixture
def pty_pair(tmp_path):
    a, b = tmp_path / "server-tty", tmp_path / "client-tty"
    proc = subprocess.Popen([SOCAT, f"pty,raw,echo=0,link={a}", f"pty,raw,echo=0,link={b}"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 5
    while not (a.exists() and b.exists()):
        if time.monotonic() > deadline or proc.poll() is not None:
            proc.kill()
            pytest.fail("socat did not create the pty pair")
        time.sleep(0.02)
    yield str(a), str(b)
    proc.terminate()
    proc.wait(5)


# The pty driver here refuses PARENB (tcsetattr EINVAL), so the serial tests use no parity.
RTU = {"baudrate": 19200, "parity": "N", "unit_id": 7}


@pytest.fixture
def rtu_export(make_export, pty_pair):
    server_tty, client_tty = pty_pair
    ex = make_export({"tcp": {"enabled": False}, "rtu": {"enabled": True, "port": server_tty, **RTU}})
    return ex, client_tty


def rtu(unit: int, pdu: bytes) -> bytes:
    f = bytes((unit,)) + pdu
    return f + FramerRTU.compute_CRC(f).to_bytes(2, "big")


@needs_socat
@needs_mbpoll
def test_mbpoll_over_rtu(rtu_export):
    ex, tty = rtu_export
    snap = sample_snapshot()
    base = ["-m", "rtu", "-b", 19200, "-P", "none"]
    rc, v, err = mbpoll(*base, "-a", 7, "-t", "3:float", "-B", "-r", ref("height_m"), "-c", 2, tty)
    assert rc == 0, err
    assert float(v[ref("height_m")]) == pytest.approx(snap.height_m, rel=1e-5)
    assert float(v[ref("dynamic_m")]) == pytest.approx(snap.dynamic_m, rel=1e-5)
    rc, v, err = mbpoll(*base, "-a", 8, "-t", "3", "-r", 1, tty, timeout_s=0.3)      # another unit: silence
    assert rc != 0 and "timed out" in err
    rc, v, err = mbpoll(*base, "-a", 7, "-t", "3", "-r", INPUT_REGISTER_COUNT + 1, tty)
    assert rc != 0 and "Illegal data address" in err
    rc, v, err = mbpoll(*base, "-a", 7, "-t", "0", "-r", 1, tty)
    assert rc != 0 and "Illegal function" in err
    rc, v, err = mbpoll(*base, "-a", 7, "-t", "1", "-r", 1, "-c", 4, tty)
    assert rc == 0 and v[2] == "1" and v[4] == "1"
    assert ex.stats.other_unit_frames >= 1


@needs_socat
def test_pymodbus_serial_client_and_raw_rtu_frames(rtu_export):
    ex, tty = rtu_export
    codec = RegisterCodec()
    c = ModbusSerialClient(port=tty, baudrate=19200, parity="N", timeout=0.5, retries=0)
    assert c.connect()
    try:
        rr = c.read_input_registers(0, count=INPUT_REGISTER_COUNT, device_id=7)
        assert tuple(rr.registers) == codec.encode_snapshot(sample_snapshot()).input_registers
    finally:
        c.close()
    with serial.Serial(tty, 19200, timeout=0.3) as port:
        def ask(frame: bytes, n: int) -> bytes:
            port.reset_input_buffer()
            port.write(frame)
            return port.read(n)

        good = rtu(7, struct.pack(">BHH", 4, 0, 2))
        assert ask(good[:-1] + bytes((good[-1] ^ 0xFF,)), 9) == b""              # bad CRC: silence
        assert ask(rtu(0, struct.pack(">BHH", 4, 0, 2)), 9) == b""               # broadcast read: silence
        assert ask(rtu(9, struct.pack(">BHH", 4, 0, 2)), 9) == b""               # other unit: silence
        assert ask(rtu(9, struct.pack(">BHH", 4, 0, 200)), 5) == b""             # ... even when malformed
        assert ask(rtu(9, bytes((0x2B, 0x0E, 0x01, 0x00))), 5) == b""            # ... or unknown
        assert ask(rtu(7, struct.pack(">BHH", 4, 0, 200)), 5) == rtu(7, b"\x84\x03")
        assert ask(rtu(7, bytes((0x2B, 0x0E, 0x01, 0x00))), 5) == rtu(7, b"\xab\x01")
        assert ask(rtu(7, struct.pack(">BHH", 6, 0, 1)), 5) == rtu(7, b"\x86\x01")
        resp = ask(good, 9)
        assert resp[:3] == b"\x07\x04\x04" and FramerRTU.check_CRC(resp[:-2], int.from_bytes(resp[-2:], "big"))


# ---- tests: lifecycle and configuration -------------------------------------------------

def test_async_api_runs_on_the_callers_loop():
    live = LiveState(sample_snapshot())

    async def main():
        ex = ModbusExport({"tcp": {"bind": HOST, "port": 0}}, live)
        await ex.start_async()
        try:
            client = AsyncModbusTcpClient(ex.tcp_address[0], port=ex.tcp_address[1], timeout=2)
            await client.connect()
            rr = await client.read_input_registers(0, count=4, device_id=1)
            client.close()
            return RegisterCodec().decode_input_registers(
                list(rr.registers) + [0] * (INPUT_REGISTER_COUNT - 4))["t_gps_ns"]
        finally:
            await ex.stop_async()

    assert asyncio.run(main()) == sample_snapshot().t_gps_ns


def test_port_in_use_and_missing_serial_port_are_clear_errors(make_export, tmp_path):
    ex = make_export()
    clash = ModbusExport({"tcp": {"bind": HOST, "port": ex.tcp_address[1]}}, LiveState())
    with pytest.raises(ModbusError, match=f"cannot listen on {HOST}:{ex.tcp_address[1]}"):
        clash.start()
    missing = ModbusExport({"tcp": {"enabled": False},
                            "rtu": {"enabled": True, "port": str(tmp_path / "ttyNONE")}}, LiveState())
    with pytest.raises(ModbusError, match="ttyNONE"):
        missing.start()
    ex.stop()
    ex.stop()                                                   # idempotent


@pytest.mark.parametrize("cfg,needle", [
    ({"tcp": {"port": 70000}}, "modbus.tcp.port"),
    ({"rtu": {"parity": "X"}}, "modbus.rtu.parity"),
    ({"rtu": {"unit_id": 0}}, "modbus.rtu.unit_id"),
    ({"rtu": {"speed": 9600}}, "modbus.rtu.speed is not a known key"),
    ({"word_order": "DCBA"}, "modbus.word_order"),
    ({"allowed_clients": ["10.0.0.300"]}, "allowed_clients"),
    ({"allow_writes": "yes"}, "modbus.allow_writes"),
    ({"colour": 1}, "modbus.colour is not a known key"),
    ({"tcp": {"enabled": False}}, "neither"),
])
def test_config_errors_name_the_key(cfg, needle):
    with pytest.raises(ConfigError, match=re.escape(needle)):
        ModbusExport(cfg, LiveState())


def test_config_defaults_are_the_configurations():
    # One home for the defaults: config.KEYS (the server once had its own, 5020 and /dev/ttyAMA0).
    from firmware_host import config as appliance_config
    c = ModbusConfig.from_dict({})
    assert c == ModbusConfig.from_config(appliance_config.default())
    d = appliance_config.KEY_BY_NAME
    assert (c.tcp.bind, c.tcp.port, c.rtu.port) == (d["modbus.tcp.bind"].default, d["modbus.tcp.port"].default,
                                                    d["modbus.rtu.port"].default)
    assert not c.allow_writes and not c.rtu.enabled                     # safe: read-only, no serial line
    assert ModbusConfig.from_dict({"thresholds_file": ""}).thresholds_file is None   # "" = not persisted


def test_config_from_the_appliance_toml_schema():
    from firmware_host import config as appliance_config
    defaults = {k.name: k.default for k in appliance_config.KEYS}
    modbus = {}
    for name, value in defaults.items():
        if name.startswith("modbus."):
            d = modbus
            *parents, leaf = name.split(".")[1:]
            for p in parents:
                d = d.setdefault(p, {})
            d[leaf] = value
    modbus["thresholds"] = {k.split(".", 1)[1]: v for k, v in defaults.items() if k.startswith("alarms.")}
    modbus["thresholds_file"] = ""      # the default under /var/lib is not this machine's business
    c = ModbusConfig.from_dict(modbus)
    assert c.tcp.port == defaults["modbus.tcp.port"] and c.rtu.parity == defaults["modbus.rtu.parity"]
    assert ModbusExport(c, LiveState()).thresholds.current().dynamic_limit_m == defaults["alarms.dynamic_limit_m"]


def test_pipelined_requests_in_one_segment_are_all_answered_in_order(make_export):
    ex = make_export()
    with raw_connect(ex) as s:
        frames = [mbap(tid, struct.pack(">BHH", fc, 0, n))
                  for tid, (fc, n) in enumerate([(4, 4), (2, 4), (3, 2), (4, 200), (4, INPUT_REGISTER_COUNT)], 1)]
        s.sendall(b"".join(frames))
        answers = []
        for _ in frames:
            tid, _pid, length, _unit = struct.unpack(">HHHB", recv_exact(s, 7))
            answers.append((tid, recv_exact(s, length - 1)[:2]))
    assert [a[0] for a in answers] == [1, 2, 3, 4, 5]
    assert [a[1][0] for a in answers] == [4, 2, 3, 0x84, 4] and answers[3][1] == b"\x84\x03"


@pytest.mark.parametrize("pdu,code", [
    (struct.pack(">BHHB", 16, 0, 2, 4) + b"\x00" * 4, None),
    (struct.pack(">BHHB", 16, 0, 2, 3) + b"\x00" * 3, 3),      # byte count != 2 * quantity
    (struct.pack(">BHHB", 16, 0, 2, 4) + b"\x00" * 3, 3),      # fewer bytes than announced
    (struct.pack(">BHHB", 16, 0, 124, 248) + b"\x00" * 248, 3),
    (struct.pack(">BHHB", 16, HOLDING_REGISTER_COUNT - 2, 4, 8) + b"\x00" * 8, 2),  # past the end
    (struct.pack(">BHH", 6, HOLDING_REGISTER_COUNT, 1), 2),
    (struct.pack(">BHH", 2, 0, 2001), 3),
    (b"", 1),
])
def test_write_request_checks_when_writes_are_enabled(pdu, code):
    assert check_request_pdu(pdu, writes_enabled=True) == code


def test_rate_limit_spaces_answers_in_call_order():
    now = [100.0]
    lim = RateLimit(1000.0, clock=lambda: now[0])
    assert [lim.reserve() for _ in range(100)] == [0.0] * 100          # the burst: a tenth of a second
    waits = [lim.reserve() for _ in range(3)]
    assert waits == pytest.approx([0.001, 0.002, 0.003])
    now[0] += 1.0                                                        # idle time refills, up to the burst
    assert lim.reserve() == 0.0 and lim.tokens == pytest.approx(99.0)
    assert RateLimit(0).reserve() == 0.0                                 # 0 = unlimited


def test_rate_limit_is_applied_by_the_server(make_export):
    ex = make_export({"max_requests_per_s": 200})
    with raw_connect(ex) as s:
        t0 = time.monotonic()
        for tid in range(60):                                            # 20 burst + 40 at 200/s = 0.2 s
            read_ok(s, tid)
        assert time.monotonic() - t0 >= 0.18
    with pytest.raises(ConfigError, match="max_requests_per_s"):
        ModbusConfig.from_dict({"max_requests_per_s": -1})


def test_the_datum_is_read_and_written_in_its_holding_register(make_export, tmp_path, caplog):
    from firmware_host.datum import Datum, DatumStore
    from firmware_host.modbus_map import DATUM_HOLDING

    p = POINT_BY_NAME[DATUM_HOLDING]
    datum = DatumStore(tmp_path / "datum.json")
    ex = make_export({"allow_writes": True}, datum=datum, utc_clock=lambda: 1_797_000_000 * 10**9)
    codec = RegisterCodec()
    f32 = lambda x: list(struct.unpack(">HH", struct.pack(">f", x)))  # noqa: E731
    with tcp_client(ex) as c:
        hr = c.read_holding_registers(0, count=HOLDING_REGISTER_COUNT, device_id=1)
        assert math.isnan(codec.decode_holding_registers(hr.registers)[DATUM_HOLDING])  # none yet
        with caplog.at_level("INFO", logger="firmware_host.modbus_server"):
            assert not c.write_registers(p.address, f32(100.0421), device_id=1).isError()
        d = datum.current()
        assert d.source == "modbus" and d.height_m == pytest.approx(100.0421, abs=1e-5)
        assert d.set_utc_ns == 1_797_000_000 * 10**9 and "datum set over modbus" in caplog.text
        assert DatumStore(tmp_path / "datum.json").current() == d  # persisted: a restart keeps it
        hr = c.read_holding_registers(p.address, count=2, device_id=1)
        assert codec.decode_holding_registers(
            list(codec.encode_holding(AlarmThresholds()))[:p.address] + list(hr.registers)
        )[DATUM_HOLDING] == pytest.approx(100.0421, abs=1e-5)
        for bad in (12000.0, math.nan, -600.0):  # outside -500..9000 m: refused, nothing changed
            r = c.write_registers(p.address, f32(bad), device_id=1)
            assert r.isError() and r.exception_code == 3
        # a write over a threshold and the datum is checked whole: a bad threshold keeps both
        h = POINT_BY_NAME["hysteresis_frac"].address
        assert h + 2 == p.address
        r = c.write_registers(h, f32(0.95) + f32(45.0), device_id=1)
        assert r.isError() and r.exception_code == 3 and datum.current() == d
    assert ex.stats.datum_writes == 1
    ro = make_export(datum=datum)
    with tcp_client(ro) as c:  # writes disabled: the datum cannot be changed over Modbus
        r = c.write_registers(p.address, f32(50.0), device_id=1)
        assert r.isError() and r.exception_code == 1 and datum.current() == d


def test_a_client_that_pipelines_without_reading_neither_starves_others_nor_fills_memory(make_export):
    """One client writing read requests flat out and never reading its answers: the server reads
    no further than a few requests ahead of its answers (TCP pushes back on the client), so
    another client is still answered at once and nothing piles up; the flooding client is
    still answered, in order, when it reads."""
    ex = make_export()
    flood = raw_connect(ex)
    flood.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    flood.setblocking(False)
    frames = b"".join(mbap(tid, struct.pack(">BHH", 4, 0, INPUT_REGISTER_COUNT)) for tid in range(1, 10_001))
    sent, t_end = 0, time.monotonic() + 1.5
    while time.monotonic() < t_end:
        try:
            sent += flood.send(frames)
        except BlockingIOError:
            time.sleep(0.01)
    assert sent > 20_000  # more requests sent than the server may hold
    waiting = [t for t in asyncio.all_tasks(ex._loop) if "_serve" in repr(t) or "_send_exception" in repr(t)]
    # measured 15-17: the requests allowed to wait, with the one being served and one being answered
    assert len(waiting) <= MAX_PENDING_PER_CONNECTION + 2, f"{len(waiting)} requests of one client held by the server"
    with raw_connect(ex) as other:
        t0 = time.monotonic()
        read_ok(other)
        assert time.monotonic() - t0 < 0.5
    flood.setblocking(True)
    flood.settimeout(2.0)
    for tid in (1, 2, 3):  # what it sent first is answered first
        rtid, _pid, length, _unit = struct.unpack(">HHHB", recv_exact(flood, 7))
        assert rtid == tid and recv_exact(flood, length - 1)[0] == 4
    flood.close()


def test_connections_past_the_cap_are_closed_so_idle_clients_cannot_take_every_file_descriptor(make_export):
    """Idle connections each hold a descriptor of the box's process (a service's soft limit is
    1024): past MAX_TCP_CONNECTIONS a new one is closed at once, so the recorder can still open
    its next file and the clients already connected are still served."""
    from firmware_host.modbus_server import MAX_TCP_CONNECTIONS

    ex = make_export()
    held = [raw_connect(ex) for _ in range(MAX_TCP_CONNECTIONS)]
    try:
        read_ok(held[0])
        extra = [raw_connect(ex) for _ in range(5)]
        for s in extra:
            s.sendall(mbap(1, struct.pack(">BHH", 4, 0, 1)))
            assert closed_by_server(s)
            s.close()
        assert ex.stats.rejected_connections == 5
        read_ok(held[-1])
        held.pop().close()
        deadline = time.monotonic() + 2
        while True:  # the freed place is taken by the next client
            with raw_connect(ex) as s:
                try:
                    read_ok(s)
                    break
                except (ConnectionError, OSError):
                    assert time.monotonic() < deadline
                    time.sleep(0.05)
    finally:
        for s in held:
            s.close()
