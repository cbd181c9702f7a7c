"""The simulated rig of ``midspan simulate``: one seeded world, the twins of
every device, and the real drivers on top of them.

The appliance gets the same driver objects it would get on a box (an
``ADXL355`` on an smbus2-like bus, a ``SerialReader`` on a pseudo-terminal,
edge sources with ``read_edges``); only the backends differ. The rig also
knows the truth, for the run's summary.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from drivers.accel.adxl345 import ADXL345
from drivers.accel.adxl355 import ADXL355
from drivers.gnss.decode import StreamDecoder
from drivers.gnss.framer import strip_gpsd_header
from drivers.gnss.serial_port import SerialReader
from drivers.sim.adxl import SimADXL345, SimADXL355
from drivers.sim.base_station import BaseStation
from drivers.sim.drdy_source import SimDrdySource
from drivers.sim.i2c_adapters import ADAPTERS
from drivers.sim.i2c_bus import SimI2CBus
from drivers.sim.ntrip_caster import NtripCaster
from drivers.sim.motion import TABLE_MIN_ROWS, Motion, Sine, SineSum, TabulatedMotion
from drivers.sim.pps_source import SimPpsSource
from drivers.sim.profiles import ADXL355 as ADXL355_PROFILE
from drivers.sim.profiles import CROSSBOW_IMU400CC, AccelProfile
from drivers.sim.receiver import SimReadClock, SimReceiver
from drivers.sim.rtk import RtkEngine
from drivers.sim.trials import wilford_motion
from drivers.sim.world import FAULT_NAMES, FAULT_PARAMS, Fault, World
from drivers.types import GnssFix
from timesync.gpstime import NS_PER_S as NS

from .errors import ConfigError


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    duration_s: float
    motion: Motion
    part: str = "adxl355"
    odr_hz: float = 125.0
    range_g: int = 2
    accel_profile: AccelProfile = ADXL355_PROFILE
    fusion_profile: str = "adxl355"  # the filter's sensor model
    bias_mps2: tuple[float, float, float] | None = None
    scale: tuple[float, float, float] | None = None
    gnss_rate_hz: float = 10.0
    base_height_m: float = 100.0
    multipath_amp_m: float = 0.004
    multipath_period_s: float = 420.0
    host_ppm: float = 50.0
    odr_error: float = 0.02
    tilt_rad: tuple[float, float] = (0.0, 0.0)
    faults: tuple[Fault, ...] = ()
    truth_modes_hz: tuple[float, ...] = ()
    drdy: bool = True
    # the receiver was RTK-fixed on corrections before the run (the paper's trial); False:
    # it converges during the run, once the corrections arrive
    rtk_converged: bool = False
    # the mode frequency the shift alarm is commissioned on (alarms.freq_baseline_hz): a
    # deck's own, so a healthy deck raises no shift alarm
    baseline_mode_hz: float = 2.0


def _paper() -> Scenario:
    motion = SineSum((Sine(2.0, 0.010), Sine(5.0, 0.008, math.pi / 4), Sine(0.8, 0.005, math.pi / 3)))
    # Section 5 / Table 1: 100 Hz accelerometer (the ADXL345 has that rate) with
    # the Crossbow IMU400CC errors, GNSS at 5 Hz with 10 mm noise, blocked 30-33 s.
    return Scenario(
        "paper", "Meng, Wang & Han (2014) section 5 with Table 1: 0.8/2/5 Hz, 60 s, GNSS blocked 30-33 s",
        60.0, motion, part="adxl345", odr_hz=100.0, range_g=16, accel_profile=CROSSBOW_IMU400CC,
        fusion_profile="crossbow-imu400cc", bias_mps2=(0.0, 0.0, CROSSBOW_IMU400CC.bias0_mps2),
        scale=(0.0, 0.0, CROSSBOW_IMU400CC.scale0), gnss_rate_hz=5.0, multipath_amp_m=0.0,
        faults=(Fault("gnss_outage", 30.0 + 1e-6, 33.0 - 1e-6),), truth_modes_hz=(0.8, 2.0, 5.0),
        rtk_converged=True)


def _wilford(duration_s: float = 180.0) -> Scenario:
    motion = wilford_motion(duration_s)
    return Scenario(
        "wilford", "a Wilford-like suspension deck (section 6, Table 2): five modes, 15 people jumping, "
        "multipath, a 10 s outage, 20 s of float fixes, gravity and a 0.37 m/s^2 bias",
        duration_s, motion, part="adxl355", odr_hz=125.0, range_g=2,
        bias_mps2=(0.02, -0.015, 0.37), scale=(0.0, 0.0, 1100e-6), gnss_rate_hz=10.0,
        base_height_m=45.0, multipath_amp_m=0.008, multipath_period_s=60.0, tilt_rad=(0.01, -0.02),
        faults=(Fault("gnss_outage", 0.30 * duration_s, 0.30 * duration_s + 10.0),
                Fault("gnss_float", 0.55 * duration_s, 0.55 * duration_s + 20.0)),
        truth_modes_hz=tuple(motion.modes_hz), baseline_mode_hz=2.104)  # Table 2's mode 3: GNSS and accelerometer


def scenario(name: str, duration_s: float | None = None) -> Scenario:
    if name == "paper":
        sc = _paper()
        return sc if duration_s is None else replace(sc, duration_s=duration_s)
    if name == "wilford":
        return _wilford(duration_s or 180.0)
    raise ConfigError(f"unknown scenario {name!r}; choose one of: {', '.join(SCENARIO_NAMES)}")


SCENARIO_NAMES = ("wilford", "paper")
# The kernel I2C adapters the simulated bus can follow, bcm2835 (the Pi 0-4's) first.
I2C_ADAPTERS = tuple(ADAPTERS)
SIM_DRDY_LINE = 23
SIM_MOUNT, SIM_NTRIP_USER, SIM_NTRIP_PASSWORD = "MIDSPAN", "midspan", "simulated"


def scenario_settings(name: str) -> dict[str, object]:
    """The box settings a scenario is meant to be run with, as configuration keys:
    what ``midspan simulate --scenario NAME`` starts from."""
    sc = scenario(name)
    # the twins sit at the part's address with its address pin low (ADXL355 ASEL, ADXL345 ALT ADDRESS)
    return {"sim.scenario": sc.name, "accel.part": sc.part, "accel.address": 0x1D if sc.part == "adxl355" else 0x53,
            "accel.odr_hz": sc.odr_hz,
            "accel.range_g": sc.range_g, "fusion.sensor_profile": sc.fusion_profile,
            "gnss.nav_rate_hz": sc.gnss_rate_hz,
            # the simulated box has the ADXL355's DRDY pin wired (GPIO 23 on a Pi header);
            # the ADXL345 has no per-sample edge in FIFO mode
            "accel.drdy_line": SIM_DRDY_LINE if sc.drdy and sc.part == "adxl355" else -1,
            # RTK corrections from the simulated base station through the simulated caster
            "sim.rtk_converged": sc.rtk_converged,
            # a simulated world lasts minutes: learn the datum over 10 s of RTK-fixed data
            # (a box's default is a minute), so the deflection and its alarm work in the run
            "datum.learn_s": 10.0,
            "alarms.freq_baseline_hz": sc.baseline_mode_hz,
            "gnss.rtcm_source": "ntrip", "gnss.ntrip.host": "127.0.0.1", "gnss.ntrip.mountpoint": SIM_MOUNT,
            "gnss.ntrip.user": SIM_NTRIP_USER, "gnss.ntrip.password": SIM_NTRIP_PASSWORD}


def parse_faults(specs) -> tuple[Fault, ...]:
    """``NAME:START[:END[:key=value,...]]``; a value is an int, a float, an errno name or text."""
    out = []
    for spec in specs:
        parts = spec.split(":", 3)
        try:
            name, start = parts[0], float(parts[1])
            end = float(parts[2]) if len(parts) > 2 and parts[2] else float("inf")
        except (IndexError, ValueError):
            raise ConfigError(f"fault {spec!r}: expected NAME:START[:END[:key=value,...]] in seconds") from None
        if name not in FAULT_NAMES:
            raise ConfigError(f"fault {spec!r}: unknown fault {name!r}; known: {', '.join(FAULT_NAMES)}")
        if not (math.isfinite(start) and start >= 0) or not end > start:
            raise ConfigError(f"fault {spec!r}: START must be >= 0 s and END after it")
        params, given = {}, {}
        for item in (parts[3].split(",") if len(parts) > 3 and parts[3] else []):
            key, eq, text = item.partition("=")
            if not eq or not key.strip():
                raise ConfigError(f"fault {spec!r}: parameter {item!r} is not key=value")
            params[key.strip()] = _fault_value(text.strip())
            given[key.strip()] = text.strip()
        for key, value in params.items():
            kind = FAULT_PARAMS.get(key)
            if kind is not None and not _fault_param_ok(kind, value):
                # the text as given (1e3 shown as 1000 read "1000 is not a whole number")
                raise ConfigError(f"fault {spec!r}: {key} = {given[key]!r} is not allowed: {_FAULT_PARAM_ALLOWED[kind]}")
        out.append(Fault(name, start, end, params))
    return tuple(out)


_FAULT_PARAM_ALLOWED = {"probability": "a probability in 0..1", "count": "a whole number of bytes >= 0",
                        "errno": "an errno name such as EIO, or its number",
                        "address": "a 7-bit I2C address, e.g. 0x1D"}


def _fault_param_ok(kind: str, value) -> bool:
    if isinstance(value, str) or isinstance(value, bool):
        return False
    if kind == "probability":
        return math.isfinite(value) and 0.0 <= value <= 1.0
    if not isinstance(value, int):
        return False
    return {"count": value >= 0, "errno": 1 <= value <= 4095, "address": 0 <= value <= 0x7F}[kind]


def _fault_value(text: str):
    import errno

    for conv in (int, float, lambda t: int(t, 0)):  # (the last: 0x1D, as addresses are written)
        try:
            return conv(text)
        except ValueError:
            pass
    # errno=EIO: the twins raise OSError with an integer errno
    return getattr(errno, text) if text.startswith("E") and isinstance(getattr(errno, text, None), int) else text


def load_motion(path: str) -> TabulatedMotion:
    """``--motion MOTION.csv`` (time_s,height_m at >= 50 Hz), via the fuse CSV reader."""
    from fusion.errors import InputError

    from .fuse_io import check_times, read_table

    t = read_table(path, ["time_s", "height_m"])
    rate = check_times(t)
    rows = len(t.columns["time_s"])
    if rows < TABLE_MIN_ROWS:  # (the spline's own refusal would be a traceback without the file)
        raise InputError(path, None, f"{rows} rows: a motion table needs at least {TABLE_MIN_ROWS}")
    if rate < 50.0:
        raise InputError(path, None, f"motion rate {rate:.3g} Hz is too low (at least 50 Hz)")
    time_s = t.columns["time_s"] - t.columns["time_s"][0]
    return TabulatedMotion(time_s, t.columns["height_m"])


def table_modes_hz(motion: TabulatedMotion) -> list[float] | None:
    """The modes of a motion table: the peaks of its height's spectrum, found as the
    pipeline finds modes (above the fusion's multipath cutoff) but on the table itself,
    which has no sensor noise; None (unknown) when the table is too short for a spectrum
    or shows no peak.

    A peak smaller than the table's step (the least change between its rows: the
    resolution it was written with) is left out: rounding a sum of sinusoids makes
    tones of its own (a micrometre table of a deck shows one of 0.02 um at 28 Hz)."""
    from fusion.config import FusionConfig
    from fusion.errors import FusionError
    from fusion.spectrum import find_modes

    h, fs = motion.uniform()
    steps = np.abs(np.diff(motion.table_height_m))
    step_m = float(steps[steps > 0].min()) if (steps > 0).any() else 0.0
    try:
        modes = find_modes(h, fs, fmin_hz=FusionConfig().multipath_cutoff_hz)
    except FusionError:
        return None
    return sorted(m.freq_hz for m in modes if m.amplitude > step_m) or None


class CaptureFeeder:
    """A recorded receiver capture written into the pty at the world's pace.

    Each epoch's bytes go out when the world reaches the epoch's GPS time (the
    capture is decoded once to find where each epoch ends).
    """

    def __init__(self, path: str):
        data = Path(path).read_bytes()
        self.data = strip_gpsd_header(data)
        dec = StreamDecoder(emit_raw=False)
        self.marks: list[tuple[int, int]] = []  # (t_gps_ns, end offset)
        step = 64
        for off in range(0, len(self.data), step):
            for v in dec.feed(self.data[off:off + step], off + step):
                if isinstance(v, GnssFix):
                    self.marks.append((v.t_gps_ns, min(len(self.data), v.t_mono_ns)))
        if not self.marks:
            raise ConfigError(f"--gnss-replay {path}: no navigation epoch found in the capture")
        self.sent = 0

    @property
    def t0_gps_ns(self) -> int:
        return self.marks[0][0]

    @property
    def duration_s(self) -> float:
        return (self.marks[-1][0] - self.marks[0][0]) / NS + 1.0

    def until(self, t_gps_ns: int) -> bytes:
        end = self.sent
        for t, off in self.marks:
            if t <= t_gps_ns:
                end = max(end, off)
        if t_gps_ns >= self.marks[-1][0]:
            end = len(self.data)
        out = self.data[self.sent:end]
        self.sent = end
        return out


class SimRig:
    def __init__(self, sc: Scenario, seed: int = 0, *, motion: Motion | None = None,
                 gnss_replay: str | None = None, extra_faults: tuple[Fault, ...] = (),
                 i2c_clock_hz: float = 400_000.0, i2c_adapter: str = "bcm2835",
                 caster: tuple[str, str] | None = None, receiver_baud: int = 38400):
        self.sc = sc
        self.motion_file = motion
        self._table_modes: list[float] | None | bool = False  # (not computed yet)
        self.capture = CaptureFeeder(gnss_replay) if gnss_replay else None
        kw = {}
        if self.capture is not None:
            kw["t0_gps_ns"] = (self.capture.t0_gps_ns // NS) * NS
        self.world = World(seed, motion or sc.motion, host_ppm=sc.host_ppm, tilt_rad=sc.tilt_rad,
                           faults=list(sc.faults) + list(extra_faults), **kw)
        self.bus = SimI2CBus(self.world, clock_hz=i2c_clock_hz, adapter=i2c_adapter)
        sim_cls = SimADXL355 if sc.part == "adxl355" else SimADXL345
        self.sensor = sim_cls(self.world, profile=sc.accel_profile, odr_error=sc.odr_error,
                              bias_mps2=sc.bias_mps2, scale=sc.scale)
        self.bus.attach(self.sensor)
        # the receiver reaches RTK only on the corrections its UART receives (RtkEngine)
        self.receiver = SimReceiver(self.world, base_height_m=sc.base_height_m,
                                    multipath_amp_m=sc.multipath_amp_m,
                                    multipath_period_s=sc.multipath_period_s,
                                    rtk=RtkEngine(self.world.rng("rtk")),
                                    # a receiver configured before keeps its baud in flash
                                    flash=None if receiver_baud == 38400 else {"CFG_UART1_BAUDRATE": receiver_baud})
        if sc.rtk_converged:
            self.receiver.rtk.assume_fixed(self.world.t0_gps_ns)
        self.pps = SimPpsSource(self.world)
        # corrections: a base station near the rover and an NTRIP caster serving it
        # (mount point, user, password); None: the receiver gets no corrections
        self.base = self.caster = None
        self.mount = ""
        if caster is not None:
            user, password = caster
            self.mount = SIM_MOUNT
            self.base = BaseStation(self.world)
            self.caster = NtripCaster((self.mount,), user=user, password=password)
        self._unsettled_bytes = 0  # sent by the caster since the last settle
        self.read_clock = SimReadClock(self.world)
        self.true_sample_times: list[np.ndarray] = []

    # -- what the appliance opens --------------------------------------------
    def make_accel(self, address: int | None = None):
        """The driver at ``address`` (the twin's own by default); a configured address
        where no twin sits is answered as on a real bus: not at all."""
        cls = ADXL355 if self.sc.part == "adxl355" else ADXL345
        addr = self.sensor.address if address is None else int(address)
        return cls(self.bus, addr, bus_name=self.bus.name, clock=self.bus.clock)

    def make_serial_reader(self, baud: int = 115200) -> SerialReader:
        return SerialReader(self.receiver.port_path, baud, read_timeout_s=0.0,
                            clock_ns=self.read_clock)

    def make_pps(self):
        if self.capture is not None:
            raise ConfigError("no PPS with a replayed capture: its pulses were not recorded")
        return self.pps

    def make_drdy(self):
        return SimDrdySource(self.world, self.sensor, pin="DRDY" if self.sc.part == "adxl355" else "INT1")

    def host_now_ns(self) -> int:
        return int(self.world.host_mono_ns(self.world.t_gps_ns))

    # -- driving the twins -------------------------------------------------------
    def advance(self, t_gps_ns: int) -> None:
        self.world.advance_to(t_gps_ns)
        # rig-level fault: the receiver's serial port vanishes (USB unplugged) and comes back
        if self.world.fault("gnss_unplug") is not None:
            if self.receiver.plugged:
                self.receiver.unplug()
        elif not self.receiver.plugged:
            self.receiver.plug()
        if self.capture is not None:
            data = self.capture.until(t_gps_ns)
            if data:
                self.receiver.write(data)
        else:
            self.receiver.emit_until(t_gps_ns)  # (it reads what the host wrote first)
        if self.caster is not None:
            down = self.world.fault("caster_down") is not None
            if down != self.caster.down:
                self.caster.set_down(down)
            self.caster.refuse_logins = self.world.fault("caster_refuse_login") is not None
            data = self.base.frames_until(t_gps_ns)
            if data and not down and self.caster.publish(self.mount, data):
                self._unsettled_bytes += len(data)

    def settle_corrections(self, link, now_mono_ns: int, timeout_s: float = 0.25) -> None:
        """Stepped runs: poll the correction link until its session has received what the
        caster sent since the last call (bounded in wall time), so frames reach the
        receiver at the same simulated time in every run of a seed, whatever the
        latency of the NTRIP client's reader thread."""
        pending, self._unsettled_bytes = self._unsettled_bytes, 0
        session = link.session
        if not pending or session is None or not hasattr(session, "bytes_in"):
            return
        # called before the link's own poll of this tick: what the session has is
        # older than these bytes
        want = session.bytes_in + pending
        deadline = time.monotonic() + timeout_s
        while link.session is session and session.bytes_in < want and time.monotonic() < deadline:
            time.sleep(0.0002)
            link.poll(now_mono_ns)

    def on_delivered(self, batch) -> None:
        """After each FIFO read: the true conversion times of the samples it carried."""
        d = self.sensor.take_delivered()
        self.true_sample_times.append(np.asarray(d.t_gps_ns, dtype=np.int64))

    # -- truth -----------------------------------------------------------------
    def truth_height_m(self, t_gps_ns: np.ndarray) -> np.ndarray:
        t_s = self.world.t_s(np.asarray(t_gps_ns, dtype=np.int64))
        return self.receiver.base_height_m + self.receiver.lever_m + self.world.motion.height_m(t_s)

    @property
    def truth_modes_hz(self) -> list[float] | None:
        """The true modes of the motion the world runs: an analytic motion's own, a motion
        file's from its table (:func:`table_modes_hz`), never the scenario's for a motion
        that is not the scenario's; None where nobody knows them (a replayed capture's
        real heights, a table whose spectrum shows no peak)."""
        if self.capture is not None:
            return None
        modes = getattr(self.world.motion, "modes_hz", None)
        if modes is not None:
            return list(modes)
        if self.motion_file is not None:
            if self._table_modes is False:
                self._table_modes = table_modes_hz(self.motion_file)
            return self._table_modes
        return list(self.sc.truth_modes_hz)

    def close(self) -> None:
        if self.caster is not None:
            self.caster.close()
        self.receiver.close()
        self.bus.close()
