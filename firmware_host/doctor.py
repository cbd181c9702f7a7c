"""The field bring-up checklist of ``midspan doctor``: one check per thing a box
needs, each ok or the fix to make.

The checks open the devices through the configured backend's makers, the
same ones the appliance opens, so with ``box.backend = "sim"`` they run
against the twins (and are tested), and on a box against the hardware. A
check never raises: what fails becomes its line. ``wait(seconds)`` lets time
pass: the wall clock on a box, the simulated world's clock with the sim
backend.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import shutil
import stat
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from drivers.errors import DriverError


@dataclass(frozen=True)
class Check:
    name: str
    ok: bool
    detail: str
    fix: str = ""

    def line(self) -> str:
        mark = "ok  " if self.ok else "FAIL"
        return f"{mark} {self.name}: {self.detail}" + ("" if self.ok or not self.fix else f" -> {self.fix}")


def _guard(name: str, fn: Callable[[], Check]) -> Check:
    try:
        return fn()
    except (DriverError, OSError, ValueError) as exc:
        return Check(name, False, f"{type(exc).__name__}: {exc}", "see the message")


# ------------------------------------------------------------------- checks

def check_i2c(cfg, backend) -> Check:
    """The bus exists and says what its adapter can do."""
    if backend.kind == "sim":
        bus = backend.rig.bus
        return _adapter_check(f"{bus.name}: simulated {bus.adapter.name} adapter", bus.funcs)
    n = int(cfg["accel.i2c_bus"])
    dev = Path(f"/dev/i2c-{n}")
    if not dev.exists():
        return Check("I2C bus", False, f"{dev} does not exist",
                     "enable I2C: raspi-config nonint do_i2c 0, or dtparam=i2c_arm=on in config.txt, then reboot")
    name_file = Path(f"/sys/class/i2c-dev/i2c-{n}/name")
    adapter = name_file.read_text().strip() if name_file.exists() else "unknown adapter"
    if not os.access(dev, os.R_OK | os.W_OK):
        return Check("I2C bus", False, f"{dev} ({adapter}): permission denied", "add the user to group i2c")
    from drivers.i2c import open_bus

    bus = open_bus(n)
    try:
        funcs = int(getattr(bus, "funcs", 0) or 0)
    finally:
        bus.close()
    return _adapter_check(f"{dev}: {adapter}", funcs)


def _adapter_check(where: str, funcs: int) -> Check:
    """What the adapter's I2C_FUNCS say it can do for the FIFO reads."""
    from drivers.i2c import I2C_FUNC_I2C

    combined = bool(funcs & I2C_FUNC_I2C)
    kind = "combined I2C transfers" if combined else "SMBus only (FIFO reads > 32 bytes impossible)"
    return Check("I2C bus", combined, f"{where}, {kind}",
                 "wire the accelerometer to an I2C adapter such as the Pi's i2c-1")


def check_accel(cfg, backend) -> Check:
    drv = backend.make_accel()
    try:
        info = drv.probe()
    finally:
        try:
            drv.close()
        except (DriverError, OSError):
            pass
    return Check("accelerometer", True,
                 f"{info.part} at 0x{info.address:02x} on {info.bus_name}, ID registers {info.ids.hex(' ')}"
                 + (f", revision {info.revision}" if info.revision is not None else ""))


def check_receiver(cfg, backend, wait: Callable[[float], None]) -> Check:
    """The serial port opens and a receiver talks on it; at which baud; its firmware.

    The bring-up's own search (``drivers.gnss.bringup`` with ``configure=False``:
    the configured baud, then the factory 38400 and the others; MON-VER), so
    the doctor finds a receiver exactly where ``run`` would, and changes nothing.
    """
    from drivers.gnss.bringup import BringupPlan, bring_up

    port = backend.make_gnss_port()
    try:
        res = bring_up(port, BringupPlan(baud=int(cfg["gnss.baud"]), configure=False),
                       clock_ns=getattr(backend, "clock_ns", time.monotonic_ns), sleep=wait, tick_s=0.02)
    finally:
        port.close()
    if res.found_baud is not None:
        found = next(s.detail for s in res.steps if s.name == "found")
        fw = res.firmware
        return Check("GNSS receiver", True,
                     f"{backend.describe()['gnss']}: {found.removeprefix('receiver ')}"
                     + (f", firmware {fw.describe()} ({fw.sw_version})" if fw
                        else ", no MON-VER answer (not a u-blox?)"),
                     "" if res.found_baud == int(cfg["gnss.baud"]) else
                     f"run switches it to gnss.baud = {cfg['gnss.baud']} (CFG-UART1-BAUDRATE)")
    if not Path(cfg["gnss.device"]).exists() and backend.kind == "real":
        return Check("GNSS receiver", False, f"{cfg['gnss.device']} does not exist",
                     "enable the UART (raspi-config nonint do_serial_hw 0, console off) or fix gnss.device")
    if backend.kind == "real" and not stat.S_ISCHR(os.stat(cfg["gnss.device"]).st_mode):
        # no wiring makes a file a port: the path is wrong
        kind = "a folder" if Path(cfg["gnss.device"]).is_dir() else "a regular file"
        return Check("GNSS receiver", False, f"{cfg['gnss.device']} is not a serial port ({kind})",
                     "fix gnss.device: the receiver's UART, e.g. /dev/serial0 or /dev/ttyACM0")
    return Check("GNSS receiver", False, res.reason,
                 "check TX/RX wiring (receiver TX to Pi RX), power and the antenna")


def check_edges(name: str, make, expect_hz: float, wait: Callable[[float], None], seconds: float) -> Check:
    """Edges arrive at ``expect_hz``; their period and its jitter."""
    src = make()
    # DRDY sources give bare instants; a PPS source gives Edge records
    read = getattr(src, "read_edge_times", None) or \
        (lambda timeout_s: [e.t_mono_ns for e in src.read_edges(timeout_s=timeout_s)])
    times: list[int] = []
    try:
        for k in range(int(round(seconds / 0.05)) + 1):
            if k:
                wait(0.05)
            times.extend(int(t) for t in read(timeout_s=0.0))
    finally:
        src.close()
    if len(times) < 3:
        return Check(name, False, f"{len(times)} edges in {seconds:g} s (expected ~{expect_hz * seconds:.0f})",
                     "check the line number, the wiring and, for PPS, that the receiver has a fix")
    d = np.diff(np.asarray(times, dtype=np.int64)) * 1e-9
    rate = 1.0 / float(np.median(d))
    jitter_us = float(np.std(d)) * 1e6
    ok = abs(rate - expect_hz) <= 0.05 * expect_hz
    return Check(name, ok, f"{len(times)} edges, {rate:.4g} Hz, period jitter {jitter_us:.1f} us RMS",
                 f"expected {expect_hz:g} Hz: check the line and the device's configuration")


def check_disk(cfg) -> Check:
    """The recorder could start (``recorder.check_can_record``, what ``run`` checks) and how much room it has."""
    from .backends import file_prefix
    from .recorder import RecorderError, check_can_record

    out, floor = Path(cfg["recorder.out_dir"]), int(cfg["recorder.min_free_bytes"])
    fix = "free space or point recorder.out_dir at a larger, writable disk"
    try:
        check_can_record(out, floor, prefix=file_prefix(cfg))
    except RecorderError as exc:
        return Check("disk", False, str(exc), fix)
    free = shutil.disk_usage(out).free
    return Check("disk", True, f"{out}: {free / 2**30:.1f} GiB free (floor {floor / 2**20:.0f} MiB)", fix)


def check_datum(cfg) -> Check:
    """The datum file reads (the box starts without a datum on one that does not: caught here
    at commissioning rather than as a degraded device in ``/health``)."""
    from .datum import DatumError, DatumStore

    path = cfg["datum.file"]
    if not path:
        return Check("datum", True, "not stored (datum.file is empty): the configuration's or a learned one each run")
    try:
        store = DatumStore(path)
    except DatumError as exc:
        return Check("datum", False, str(exc),
                     "mend the file, or midspan datum set / midspan datum clear (until then the box "
                     "records without a datum)")
    d = store.current()  # (None: no file yet; the store was given no configured datum)
    if d is None:
        return Check("datum", True, f"{path}: none stored yet (the configuration's, or one learned "
                                    f"over {cfg['datum.learn_s']:g} s of RTK-fixed data)")
    return Check("datum", True, f"{path}: {d.height_m:.4f} m ({d.source})")


# adjtimex(2): the kernel's view of the clock's synchronisation
class _Timex(ctypes.Structure):
    _fields_ = [("modes", ctypes.c_uint), ("offset", ctypes.c_long), ("freq", ctypes.c_long),
                ("maxerror", ctypes.c_long), ("esterror", ctypes.c_long), ("status", ctypes.c_int),
                ("constant", ctypes.c_long), ("precision", ctypes.c_long), ("tolerance", ctypes.c_long),
                ("time_sec", ctypes.c_long), ("time_usec", ctypes.c_long), ("tick", ctypes.c_long),
                ("ppsfreq", ctypes.c_long), ("jitter", ctypes.c_long), ("shift", ctypes.c_int),
                ("stabil", ctypes.c_long), ("jitcnt", ctypes.c_long), ("calcnt", ctypes.c_long),
                ("errcnt", ctypes.c_long), ("stbcnt", ctypes.c_long), ("tai", ctypes.c_int),
                ("_pad", ctypes.c_int * 11)]


TIME_ERROR = 5  # <linux/timex.h>: the clock is not synchronised


def check_host_clock() -> Check:
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    tx = _Timex()
    state = libc.adjtimex(ctypes.byref(tx))
    if state < 0:
        return Check("host clock", False, f"adjtimex failed (errno {ctypes.get_errno()})", "")
    if state == TIME_ERROR:
        return Check("host clock", False, "not synchronised (UTC in file names and logs may be off; "
                     "GPS time in the data is not affected)",
                     "enable NTP (timedatectl set-ntp true) or chrony with the receiver's PPS")
    return Check("host clock", True, f"synchronised, max error {tx.maxerror} us")


# ------------------------------------------------------------------- the run

def run_checks(cfg, backend, *, wait: Callable[[float], None] | None = None) -> list[Check]:
    if wait is None:
        if backend.stepped:
            def wait(seconds: float) -> None:
                w = backend.rig.world
                backend.advance(w.t_gps_ns + int(seconds * 1e9))
        else:
            wait = time.sleep
    checks = [_guard("I2C bus", lambda: check_i2c(cfg, backend)),
              _guard("accelerometer", lambda: check_accel(cfg, backend)),
              _guard("GNSS receiver", lambda: check_receiver(cfg, backend, wait))]
    if backend.has_pps:
        checks.append(_guard("PPS", lambda: check_edges("PPS", backend.make_pps, 1.0, wait, 3.5)))
    if backend.has_drdy:
        checks.append(_guard("DRDY", lambda: _drdy(cfg, backend, wait)))
    else:
        checks.append(Check("DRDY", True, "not wired (accel.drdy_line = -1): FIFO read times only"))
    checks.append(_guard("disk", lambda: check_disk(cfg)))
    checks.append(_guard("datum", lambda: check_datum(cfg)))
    if backend.kind == "sim":
        checks.append(Check("host clock", True, "simulated (the world's drifting clock; no NTP to check)"))
    else:
        checks.append(_guard("host clock", check_host_clock))
    return checks


def _drdy(cfg, backend, wait) -> Check:
    # DRDY pulses only while the part is measuring: configure it first, as the appliance does
    drv = backend.make_accel()
    drv.probe()
    drv.configure(cfg["accel.range_g"], cfg["accel.odr_hz"], cfg["accel.hpf_hz"] or None)
    try:
        return check_edges("DRDY", backend.make_drdy, float(cfg["accel.odr_hz"]), wait, 1.0)
    finally:
        drv.close()
