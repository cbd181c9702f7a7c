"""The checks that run INSIDE the HIL VM (real kernel, gpio-sim, i2c-stub).

``python -m tests.hil.guest RESULTS.json`` runs every check once, in one
process (a Python start and the numpy import cost seconds under TCG), and
writes what each measured - or its traceback - as JSON. The assertions are
on the host, in ``tests/hil/test_guest.py``: a check here collects facts and
never decides, so a failure there shows the measured values.

The devices:

- gpio-sim: a chip made through configfs with a line named ``pps``, driven by
  writing ``pull-up``/``pull-down`` to the line's sysfs ``pull`` attribute;
  the kernel stamps each edge (CLOCK_MONOTONIC) in the simulated interrupt.
  Two rising pulls closer than the interrupt is serviced merge into one
  event, so pulls are paced and each is confirmed before the next where it
  matters.
- i2c-stub with chips at 0x1d and 0x53: a plain register file (256 bytes
  plus a separate 16-bit word per register for SMBus word transfers), no
  FIFO, no auto-clearing bits, SMBus-only (no I2C_RDWR). The checks load the
  ID and data registers through smbus2, as ``i2cset`` would, then run the
  drivers on it.
"""
from __future__ import annotations

import contextlib
import gc
import json
import os
import sys
import time
import traceback
from pathlib import Path

CONFIGFS = Path("/sys/kernel/config/gpio-sim")
G0_S = 1_400_000_000  # the GPS second of the first simulated pulse (an arbitrary date in 2024)


# ------------------------------------------------------------------ gpio-sim
class GpioSim:
    """A gpio-sim chip with named lines, made live through configfs; removed on close."""

    def __init__(self, name: str = "midspan", lines: tuple[str, ...] = ("pps", "drdy")):
        self.dir = CONFIGFS / name
        self.bank = self.dir / "bank0"
        self.lines = lines
        self.bank.mkdir(parents=True)
        (self.bank / "num_lines").write_text(str(len(lines)))
        for i, n in enumerate(lines):
            (self.bank / f"line{i}").mkdir()
            (self.bank / f"line{i}" / "name").write_text(n)
        (self.dir / "live").write_text("1")
        self.chip_name = (self.bank / "chip_name").read_text().strip()
        self.dev_name = (self.dir / "dev_name").read_text().strip()
        self.chip_path = f"/dev/{self.chip_name}"
        for _ in range(200):  # devtmpfs makes the node asynchronously
            if os.path.exists(self.chip_path):
                break
            time.sleep(0.01)
        self._pull = {}
        for i in range(len(lines)):
            self.pull(i, False)  # open the attribute now: the first write is not a pulse's

    def pull_path(self, offset: int) -> Path:
        return Path(f"/sys/devices/platform/{self.dev_name}/{self.chip_name}/sim_gpio{offset}/pull")

    def pull(self, offset: int, up: bool) -> None:
        fd = self._pull.get(offset)
        if fd is None:
            fd = self._pull[offset] = os.open(self.pull_path(offset), os.O_WRONLY)
        os.pwrite(fd, b"pull-up" if up else b"pull-down", 0)

    def close(self) -> None:
        for fd in self._pull.values():
            os.close(fd)
        self._pull.clear()
        (self.dir / "live").write_text("0")
        for i in range(len(self.lines)):
            (self.bank / f"line{i}").rmdir()
        self.bank.rmdir()
        self.dir.rmdir()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@contextlib.contextmanager
def quiet_gc():
    """No cyclic garbage collection while pulses are paced: a full collection of
    everything numpy and the drivers imported takes ~0.4 s under TCG."""
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()
        gc.unfreeze()


def _sleep_until(t_ns: int) -> None:
    """Sleep, then spin the last 5 ms (sleeps under TCG wake late by milliseconds):
    a pulse's pacing is the writer's jitter."""
    while True:
        left = t_ns - time.monotonic_ns()
        if left <= 0:
            return
        if left > 5_000_000:
            time.sleep((left - 5_000_000) / 1e9)


def warm_clock_code() -> None:
    """Run a throwaway PpsClock through lock on made-up edges: the first pass
    through its numpy paths costs a few hundred ms under TCG, which inside
    the paced loop would put the next pulses late."""
    from timesync.clock import PpsClock

    c = PpsClock()
    for i in range(12):
        c.add_edge(10**12 + i * 10**9)
        c.add_epoch(10**12 + i * 10**9 + 10**8, (G0_S + i) * 10**9)
        c.status(10**12 + i * 10**9 + 10**8)
    c.to_gps_ns(10**12 + 12 * 10**9)


def check_gpio_sim_pps() -> dict:
    """Edges through the real GpiodEdgeSource into the real PpsClock, at a sped-up rate.

    The pulses come every ``period`` of VM time; the clock models a 1 pulse
    per second line, so every timestamp handed to it is dilated by
    ``k = 1 s / period`` about the first pulse, and every time constant the
    clock is given (jitter prior, gates) is ``k`` times what is asked of the
    VM in real time. One pulse is left out (a missed pulse), labels come as
    a receiver's epoch messages would, 80 ms (dilated) after each pulse.

    A pulse the writer cannot start within ``late_ns`` of its deadline (the
    vCPU was descheduled: the host is shared) is not written at all, and an
    edge the kernel stamped more than ``late_ns`` after its deadline (the
    write itself was held up) is checked as an edge but not given to the
    clock: a pulse in the wrong place is the generator's failure, not a PPS.
    Either becomes one more missed pulse, which the clock must count.
    """
    from drivers.pps import GpiodEdgeSource
    from timesync.clock import PpsClock

    # k = 5 (a pulse every 200 ms): the writer's pacing jitter (~0.1 ms of VM
    # time) times k must stay below the 1 ms the clock trusts receiver
    # messages to, or it rightly prefers them to the PPS.
    k = 5
    period_ns = 1_000_000_000 // k
    # Pulse until 10 have gone to the clock on time (or 30 were due: 6 s).
    want_fed, max_pulses, skip = 10, 30, 8
    # Real-time tolerances for the writer's pacing under TCG: sleep wake-up
    # and vCPU scheduling put the pull writes ~0.1-2 ms off their deadline.
    clock = PpsClock(pps_sigma_ns=k * 100_000, min_gate_ns=k * 3_000_000,
                     startup_gate_ns=k * 6_000_000, max_holdover_sigma_ns=k * 1_000_000)
    late_ns = 2_000_000
    rows, states, late = [], [], []
    with GpioSim() as sim, GpiodEdgeSource(sim.chip_path, "pps", event_clock="monotonic",
                                           edge="rising") as src, quiet_gc():
        # One pulse before the clock starts, read and not fed to it: the first
        # trip through the pull attribute, the interrupt and the read is cold.
        sim.pull(0, True)
        warmup = [e.line_seqno for e in src.read_edges(timeout_s=0.5)]
        sim.pull(0, False)
        warm_clock_code()
        t0 = time.monotonic_ns() + 50_000_000
        dil = lambda t: t0 + (t - t0) * k  # noqa: E731
        i = 0
        while sum(r["fed"] for r in rows) < want_fed and i < max_pulses:
            deadline = t0 + i * period_ns
            _sleep_until(deadline)
            if i == skip:
                i += 1
                continue
            t_before = time.monotonic_ns()
            if t_before - deadline > late_ns:
                late.append({"pulse": i, "late_ns": t_before - deadline, "written": False})
                i += 1
                continue
            sim.pull(0, True)
            t_after = time.monotonic_ns()
            edges = src.read_edges(timeout_s=0.5)
            t_read = time.monotonic_ns()
            sim.pull(0, False)
            for e in edges:
                row = {"pulse": i, "deadline_ns": deadline, "t_before_ns": t_before,
                       "t_after_ns": t_after, "t_read_ns": t_read, "t_edge_ns": e.t_mono_ns,
                       "line_seqno": e.line_seqno, "line_offset": e.line_offset,
                       "rising": e.rising, "fed": e.t_mono_ns - deadline <= late_ns, "accepted": None}
                rows.append(row)
                if not row["fed"]:  # stamped late: the write itself was held up
                    late.append({"pulse": i, "late_ns": e.t_mono_ns - deadline, "written": True})
                    continue
                row["accepted"] = clock.add_edge(dil(e.t_mono_ns))
                # a receiver's epoch message, read 50-110 ms (dilated) after its pulse
                read_dil = dil(e.t_mono_ns) + 50_000_000 + (i * 37_000_000) % 60_000_000
                clock.add_epoch(read_dil, (G0_S + i) * 1_000_000_000, source="NAV-PVT")
                states.append(clock.status(read_dil).state.value)
            i += 1
        n_pulses = i
        fed = [r for r in rows if r["fed"]]
        last = fed[-1]["t_edge_ns"]
        residual_ns = []
        for r in fed:
            g = clock.to_gps_ns(dil(r["t_edge_ns"]))
            residual_ns.append(g.t_gps_ns - (G0_S + r["pulse"]) * 1_000_000_000)
        st = clock.status(dil(last) + 100_000_000)
        hold = clock.status(dil(last) + 3_000_000_000)
        counters = vars(src.counters).copy()
        line = src.line_offset
    return {"k": k, "period_ns": period_ns, "skipped_pulse": skip, "late_skipped": late,
            "late_limit_ns": late_ns, "n_pulses": n_pulses, "chip": sim.chip_path,
            "warmup_seqnos": warmup,
            "line_offset": line, "rows": rows, "states": states,
            "final": {"state": st.state.value, "freq_ppm": st.freq_ppm, "jitter_ns": st.jitter_ns,
                      "edges_accepted": st.edges_accepted, "edges_rejected": st.edges_rejected,
                      "pulses_missed": st.pulses_missed, "source": st.source.value,
                      "sigma_ns": st.sigma_ns},
            "after_3s_dilated": {"state": hold.state.value, "sigma_ns": hold.sigma_ns},
            "residual_dilated_ns": residual_ns, "counters": counters}


def check_gpio_sim_missed() -> dict:
    """Edges the kernel dropped (its event buffer full) counted from line_seqno gaps.

    A buffer of 4 events; 2 edges read, then 10 more while nobody reads: the
    kernel keeps the newest 4 and the driver must count the 6 in between.
    Each pull is paced 20 ms so the simulated interrupt has run (pulls
    closer than that may merge, which would be a different loss)."""
    from drivers.pps import GpiodEdgeSource

    def pulse(sim):
        sim.pull(0, True)
        time.sleep(0.02)
        sim.pull(0, False)
        time.sleep(0.02)

    with GpioSim() as sim, GpiodEdgeSource(sim.chip_path, "pps", event_buffer_size=4) as src, quiet_gc():
        first = []
        for _ in range(2):
            pulse(sim)
            first += src.read_edges(timeout_s=0.5)
        for _ in range(10):
            pulse(sim)
        later = src.read_edges(timeout_s=0.5)
        more = src.read_edges(timeout_s=0.1)
        return {"first_seqnos": [e.line_seqno for e in first],
                "later_seqnos": [e.line_seqno for e in later + more],
                "counters": vars(src.counters).copy()}


def check_gpio_sim_clocks_and_edges() -> dict:
    """The DRDY-style use: both edges with their types, realtime stamps, and
    what the kernel does with pulls faster than its simulated interrupt."""
    from drivers.pps import GpiodEdgeSource

    out: dict = {}
    with GpioSim() as sim:
        with GpiodEdgeSource(sim.chip_path, "drdy", edge="both", consumer="midspan-drdy") as src, quiet_gc():
            events = []
            for up in (True, False) * 4:
                sim.pull(1, up)
                events += src.read_edges(timeout_s=0.5)
            out["both"] = [{"rising": e.rising, "line_offset": e.line_offset, "line_seqno": e.line_seqno,
                            "t_mono_ns": e.t_mono_ns} for e in events]
        with GpiodEdgeSource(sim.chip_path, "pps", event_clock="realtime") as src:
            t_before = time.time_ns()
            sim.pull(0, True)
            events = src.read_edges(timeout_s=0.5)
            t_after = time.time_ns()
            sim.pull(0, False)
            out["realtime"] = {"t_before_ns": t_before, "t_after_ns": t_after,
                               "t_edge_ns": [e.t_mono_ns for e in events]}
        with GpiodEdgeSource(sim.chip_path, "pps") as src, quiet_gc():
            # up-down-up-down with no pause: the second rising pull may come
            # before the first has been serviced, and then they are one event
            n_written = 0
            for _ in range(20):
                sim.pull(0, True)
                sim.pull(0, False)
                n_written += 1
            got = []
            while True:
                batch = src.read_edges(timeout_s=0.2)
                if not batch:
                    break
                got += batch
            out["unpaced"] = {"written": n_written, "events": len(got), "missed": src.counters.missed}
        out["hte"] = _err(lambda: GpiodEdgeSource(sim.chip_path, "pps", event_clock="hte").close())
    return out


def check_gpio_errors() -> dict:
    """The real driver's messages for a missing chip, a missing line and a busy line."""
    from drivers.pps import GpiodEdgeSource

    out = {}
    with GpioSim() as sim:
        for name, chip, line in (("no_chip", "/dev/gpiochip9", 0), ("no_line", sim.chip_path, "nope"),
                                 ("bad_offset", sim.chip_path, 7)):
            out[name] = _err(lambda: GpiodEdgeSource(chip, line).close())
        with GpiodEdgeSource(sim.chip_path, "pps", consumer="pps-gpio-overlay"):
            out["busy"] = _err(lambda: GpiodEdgeSource(sim.chip_path, "pps").close())
    return out


# ------------------------------------------------------------------ i2c-stub
def stub_bus() -> int:
    """The number of the i2c-stub adapter."""
    for p in sorted(Path("/sys/bus/i2c/devices").glob("i2c-*")):
        if (p / "name").read_text().strip() == "SMBus stub driver":
            return int(p.name.split("-")[1])
    raise RuntimeError("no i2c-stub adapter in /sys/bus/i2c/devices")


def load_regs(bus, address: int, regs: dict[int, int], words: dict[int, int] | None = None) -> None:
    """Write registers as i2cset would (SMBus byte / word writes through the ioctl)."""
    for r in range(256):  # i2c-stub keeps its contents across opens: start from zeros
        bus.write_word_data(address, r, 0)
    for r, v in regs.items():
        bus.write_byte_data(address, r, v)
    for r, v in (words or {}).items():
        bus.write_word_data(address, r, v & 0xFFFF)


def s20l(value: int) -> list[int]:
    """A 20-bit count as the ADXL355's three data bytes (left-aligned, MSB first)."""
    u = value & 0xFFFFF
    return [u >> 12, (u >> 4) & 0xFF, (u & 0xF) << 4]


def from_s20l(b: list[int]) -> int:
    v = (b[0] << 12) | (b[1] << 4) | (b[2] >> 4)
    return v - (1 << 20) if v & 0x80000 else v


def _err(fn) -> dict | None:
    """What ``fn`` raised (any exception: the host checks it is the driver's own), or None."""
    try:
        fn()
    except Exception as e:  # noqa: BLE001  recorded, judged on the host
        return {"type": type(e).__name__, "message": str(e), "bases": [c.__name__ for c in type(e).__mro__]}
    return None


def check_adxl355_stub() -> dict:
    import smbus2

    from drivers.accel import open_accelerometer
    from drivers.accel import regmap as rm

    n = stub_bus()
    R = rm.ADXL355
    xyz = (123_456, -54_321, 256_000)
    x_fifo = s20l(xyz[0])
    x_fifo[2] |= rm.ADXL355_FIFO_X_MARKER
    regs = {0x00: 0xAD, 0x01: 0x1D, 0x02: 0xED, 0x03: 0x01, R.addr("RANGE"): 0x81,
            R.addr("POWER_CTL"): 0x01, R.addr("FIFO_SAMPLES"): 0x60,
            R.addr("STATUS"): 0x01, R.addr("FIFO_ENTRIES"): 3,
            0x06: 1795 >> 8, 0x07: 1795 & 0xFF}
    for i, b in enumerate(s20l(xyz[0]) + s20l(xyz[1]) + s20l(xyz[2])):
        regs[R.addr("XDATA") + i] = b
    for i, b in enumerate(x_fifo + s20l(xyz[1]) + s20l(xyz[2])):
        regs[R.addr("FIFO_DATA") + i] = b
    out: dict = {"bus": n, "xyz": xyz}
    with smbus2.SMBus(n) as raw:
        out["funcs"] = raw.funcs
        load_regs(raw, 0x1D, regs)
        acc = open_accelerometer("adxl355@0x1d", bus=n)
        try:
            info = acc.probe()
            out["probe"] = {"part": info.part, "bus_name": info.bus_name, "address": info.address,
                            "ids": list(info.ids), "revision": info.revision}
            out["reset_reg"] = raw.read_byte_data(0x1D, R.addr("RESET"))
            cfg = acc.configure(range_g=4, odr_hz=1000)
            out["config"] = {"range_g": cfg.range_g, "odr_hz": cfg.odr_hz, "hpf_hz": cfg.hpf_hz}
            out["regs_after_configure"] = {name: raw.read_byte_data(0x1D, R.addr(name))
                                           for name in ("FILTER", "RANGE", "INT_MAP", "POWER_CTL")}
            # The data registers: byte reads and one block read, through the ioctls.
            out["xyz_bytes"] = [from_s20l([raw.read_byte_data(0x1D, R.addr(a) + i) for i in range(3)])
                                for a in ("XDATA", "YDATA", "ZDATA")]
            blk = list(acc.dev.read_regs(R.addr("XDATA"), 9))
            out["xyz_block"] = [from_s20l(blk[i:i + 3]) for i in (0, 3, 6)]
            b = acc.read_fifo()
            out["batch"] = {"n": len(b), "counts": b.counts.tolist(), "accel_mps2": b.accel_mps2.tolist(),
                            "overrun": b.overrun, "temperature_c": b.temperature_c,
                            "t_mono_start_ns": b.t_mono_start_ns, "t_mono_ns": b.t_mono_ns}
            raw.write_byte_data(0x1D, R.addr("STATUS"), 0x05)  # DATA_RDY | FIFO_OVR
            b = acc.read_fifo()
            out["overrun_batch"] = {"n": len(b), "overrun": b.overrun, "overruns": acc.counters.overruns}
            raw.write_byte_data(0x1D, R.addr("STATUS"), 0x01)
            raw.write_byte_data(0x1D, R.addr("FIFO_ENTRIES"), 96)  # a full FIFO: 288 bytes in one read
            out["full_fifo_error"] = _err(acc.read_fifo)
            raw.write_byte_data(0x1D, R.addr("FIFO_ENTRIES"), 0)
            b = acc.read_fifo()  # re-probes and re-configures after the failed read
            out["after_error"] = {"n": len(b), "reconnects": acc.counters.reconnects,
                                  "reconfigures": acc.counters.reconfigures}
            out["counters"] = {k: getattr(acc.counters, k) for k in ("reads", "samples", "transfers",
                                                                    "retries", "io_errors")}
        finally:
            acc.close()
        out["power_ctl_after_close"] = raw.read_byte_data(0x1D, R.addr("POWER_CTL"))
    return out


def check_adxl345_stub() -> dict:
    import smbus2

    from drivers.accel import open_accelerometer
    from drivers.accel import regmap as rm

    n = stub_bus()
    R = rm.ADXL345
    xyz = (-300, 150, 256)
    regs = {0x00: 0xE5, R.addr("BW_RATE"): 0x0A, R.addr("INT_SOURCE"): 0x82, R.addr("FIFO_STATUS"): 2}
    words = {}
    for i, v in enumerate(xyz):
        lo, hi = v & 0xFF, (v >> 8) & 0xFF
        regs[R.addr("DATAX") + 2 * i], regs[R.addr("DATAX") + 2 * i + 1] = lo, hi
        words[R.addr("DATAX") + 2 * i] = (hi << 8) | lo  # what an SMBus word read of the part returns
    out: dict = {"bus": n, "xyz": xyz}
    with smbus2.SMBus(n) as raw:
        load_regs(raw, 0x53, regs)
        for r, w in words.items():  # after the bytes: i2c-stub keeps words apart from bytes' high halves
            raw.write_word_data(0x53, r, w)
        acc = open_accelerometer("adxl345@0x53", bus=n)
        try:
            info = acc.probe()
            out["probe"] = {"part": info.part, "bus_name": info.bus_name, "address": info.address,
                            "ids": list(info.ids)}
            cfg = acc.configure(range_g=16, odr_hz=800)
            out["config"] = {"range_g": cfg.range_g, "odr_hz": cfg.odr_hz}
            out["regs_after_configure"] = {name: raw.read_byte_data(0x53, R.addr(name)) for name in
                                           ("DATA_FORMAT", "BW_RATE", "FIFO_CTL", "INT_MAP", "INT_ENABLE",
                                            "POWER_CTL")}

            def s16(w):
                return w - 0x10000 if w & 0x8000 else w
            out["xyz_words"] = [s16(raw.read_word_data(0x53, R.addr(a))) for a in ("DATAX", "DATAY", "DATAZ")]
            b = acc.read_fifo()
            out["batch"] = {"n": len(b), "counts": b.counts.tolist(), "accel_mps2": b.accel_mps2.tolist(),
                            "overrun": b.overrun, "temperature_c": b.temperature_c}
            raw.write_byte_data(0x53, R.addr("INT_SOURCE"), 0x83)  # + Overrun
            b = acc.read_fifo()
            out["overrun_batch"] = {"n": len(b), "overrun": b.overrun, "overruns": acc.counters.overruns}
        finally:
            acc.close()
        out["power_ctl_after_close"] = raw.read_byte_data(0x53, R.addr("POWER_CTL"))
    return out


def check_accel_errors() -> dict:
    """Probe errors: nothing at the address, and the wrong part (or none) at a stub address."""
    import smbus2

    from drivers.accel import open_accelerometer

    n = stub_bus()
    out: dict = {"bus": n}

    def probe(spec):
        def f():
            with open_accelerometer(spec, bus=n) as acc:
                acc.probe()
        return _err(f)

    with smbus2.SMBus(n) as raw:
        load_regs(raw, 0x1D, {0x00: 0xAD, 0x01: 0x1D, 0x02: 0xED, 0x03: 0x01})
        load_regs(raw, 0x53, {0x00: 0xE5})
        out["empty_355"] = probe("adxl355@0x1e")
        out["empty_345"] = probe("adxl345@0x1e")
        out["355_at_345"] = probe("adxl355@0x53")  # the ADXL345's IDs
        out["345_at_355"] = probe("adxl345@0x1d")  # the ADXL355's IDs
        load_regs(raw, 0x1D, {0x00: 0x12, 0x01: 0x34, 0x02: 0x56})
        out["355_wrong"] = probe("adxl355@0x1d")
        load_regs(raw, 0x1D, {})
        out["355_zeros"] = probe("adxl355@0x1d")
        out["no_bus"] = probe_bus_missing()
    return out


def probe_bus_missing() -> dict | None:
    from drivers.accel import open_accelerometer
    return _err(lambda: open_accelerometer("adxl355@0x1d", bus=7))


CHECKS = (check_gpio_sim_pps, check_gpio_sim_missed, check_gpio_sim_clocks_and_edges, check_gpio_errors,
          check_adxl355_stub, check_adxl345_stub, check_accel_errors)


def main(argv: list[str]) -> int:
    out_path = Path(argv[1])
    t_start = time.monotonic()
    results = {"kernel": os.uname().release, "import_s": None, "checks": {},
               "python_start_s": _process_age_s()}
    t = time.monotonic()
    import numpy  # noqa: F401  the drivers' one heavy import, timed on its own
    import drivers.accel  # noqa: F401
    import drivers.pps  # noqa: F401
    import timesync.clock  # noqa: F401
    results["import_s"] = time.monotonic() - t
    for fn in CHECKS:
        name = fn.__name__.removeprefix("check_")
        t = time.monotonic()
        try:
            results["checks"][name] = {"ok": True, "data": fn()}
        except Exception:  # a check that breaks reports how, for the host's assertion
            results["checks"][name] = {"ok": False, "error": traceback.format_exc()}
        results["checks"][name]["s"] = time.monotonic() - t
    results["total_s"] = time.monotonic() - t_start
    tmp = out_path.with_suffix(".part")
    tmp.write_text(json.dumps(results, indent=1))
    tmp.rename(out_path)
    return 0


def _process_age_s() -> float | None:
    """Seconds since this process started (the interpreter's own start-up, under TCG)."""
    try:
        start_ticks = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
        uptime_s = float(Path("/proc/uptime").read_text().split()[0])
        return uptime_s - start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


if __name__ == "__main__":
    rc = main(sys.argv)
    sys.stdout.flush()
    sys.stderr.flush()
    # The results are written and renamed; tearing the interpreter down (freeing
    # numpy and the rest) only costs seconds under TCG.
    os._exit(rc)
