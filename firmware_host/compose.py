"""The one composition of the appliance: a validated configuration and a
device backend in, a running box out.

``midspan run`` and ``midspan simulate`` both call :func:`build_box`; they
differ only in the backend (``box.backend``: real devices or the simulated
twins) and, for ``simulate``, in the configuration it starts from (the
scenario's defaults, see :func:`firmware_host.sim_rig.scenario_settings`).
The same supervised devices, processor, recorder, alarms, Modbus export and
receiver bring-up are built here for both.
"""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field

from . import __version__
from .appliance import Appliance
from .devices import AccelDevice, CorrectionDevice, EdgeDevice, GnssDevice
from .live_state import LiveState
from .processor import Processor, ProcessorSettings
from .recorder import Recorder, log_error
from .sim_score import SimScore

log = logging.getLogger("midspan")
# pygnssutils logs each failed NTRIP request as a warning; the correction link
# reports the same failure with its reason and back-off in /health and the log
logging.getLogger("pygnssutils").setLevel(logging.ERROR)


def default_tick_s(odr_hz: float, fifo_sets: int = 32, share: float = 0.5) -> float:
    """Drain the FIFO when ``share`` of it is full: at one half, 10 samples a read at
    100 Hz and 16 at 1 kHz; the threaded schedule uses a quarter, for margin."""
    return min(0.1, max(0.002, share * fifo_sets / odr_hz))


def box_tick_s(cfg, realtime: bool) -> float:
    """The acquisition period of a box of configuration ``cfg``, s (:func:`default_tick_s` at its rate)."""
    return default_tick_s(float(cfg["accel.odr_hz"]), share=0.25 if realtime else 0.5)


@dataclass
class Box:
    """One appliance: its backend, devices, processor, recorder and exports."""

    cfg: object
    backend: object
    rec: Recorder
    live: LiveState | None
    proc: Processor
    app: Appliance
    export: object = None
    web: object = None  # firmware_host.web.server.StatusServer, or None
    archive: object = None  # firmware_host.archive.uploader.Uploader, or None (archive.enabled = false)
    mqtt: object = None  # firmware_host.mqtt.publisher.Publisher, or None
    closed: bool = field(default=False, init=False)

    def start_web(self) -> bool:
        """Serve the status page if the configuration asks for it; False (logged) when it cannot
        listen: the box acquires and records without it."""
        return self.web is not None and self.web.start()

    def start_mqtt(self) -> None:
        """Start the telemetry publisher's thread, if the configuration asks for MQTT (it connects,
        and reconnects, on its own: the box acquires and records whatever the link does)."""
        if self.mqtt is not None:
            self.mqtt.start()

    def tick_s(self, realtime: bool) -> float:
        return box_tick_s(self.cfg, realtime)

    def run(self, stop: threading.Event, duration_s: float | None, *, tick_s: float | None = None,
            progress=None) -> None:
        """Run until ``stop``, or for ``duration_s`` (data seconds stepped, wall seconds threaded)."""
        b = self.backend
        if self.archive is not None:  # its own thread: acquisition never waits on the link
            self.archive.start()
        if b.stepped:
            if duration_s is None:
                raise ValueError("a stepped (simulated-time) run needs a duration")
            self.app.run_stepped(b.rig, duration_s, tick_s or self.tick_s(False), stop, progress=progress)
            return
        self.app.run_threaded(stop, tick_s or self.tick_s(True), duration_s=duration_s,
                              before_poll=self._pace_world() if b.kind == "sim" else None)

    def _pace_world(self):
        """Before each poll of a real-time simulated run: the world to the wall clock's now."""
        b, t_start = self.backend, time.monotonic()
        g0 = b.rig.world.t_gps_ns
        return lambda: b.advance(g0 + int((time.monotonic() - t_start) * 1e9))

    def close(self) -> None:
        """Close devices, files, servers and the backend; idempotent."""
        if self.closed:
            return
        self.closed = True
        try:
            self.app.close()
        finally:
            self.rec.close()  # the last file goes to the archive's queue (shipped at the next start)
            if self.archive is not None:
                self.archive.stop(timeout_s=5.0)
            if self.export is not None:
                self.export.stop(timeout_s=2.0)
            if self.web is not None:
                self.web.stop(timeout_s=2.0)
            if self.mqtt is not None:
                self.mqtt.stop(timeout_s=2.0)
            self.backend.close()


def make_archive(cfg, backend):
    """The archive uploader ``[archive]`` asks for, or None; built before the recorder opens a file,
    so every recording already in ``recorder.out_dir`` is one it has to ship. A credentials file
    that others may read, or a wrong target, stops the box here (``ArchiveError``)."""
    if not cfg["archive.enabled"]:
        return None
    from .archive.settings import ArchiveSettings
    from .archive.uploader import Uploader

    return Uploader(ArchiveSettings.from_config(cfg), cfg["recorder.out_dir"], prefix=backend.file_prefix,
                    utc_clock=backend.utc_clock or time.time_ns)


def make_recorder(cfg, backend, datum=None, archive=None) -> Recorder:
    """The recorder the configuration asks for; ``datum`` (the datum in force) goes into every file's
    metadata; with an ``archive`` each finished file is handed to it and retention deletes verified
    recordings first."""
    from .datum import datum_metadata
    from .mcap_writer import zstd_level_for

    r = cfg.section("recorder")
    return Recorder(r["out_dir"], max_file_bytes=r["max_file_bytes"], max_file_s=r["max_file_s"],
                    min_free_bytes=r["min_free_bytes"], flush_s=r["flush_s"], fsync=r["fsync"],
                    health_every_s=r["health_every_s"],
                    zstd_level=zstd_level_for(r["zstd_level"], cfg["accel.odr_hz"]),
                    leap_s=cfg["timesync.leap_s"], on_error=log_error,
                    clock=backend.recorder_clock_ns, utc_clock=backend.utc_clock,
                    prefix=backend.file_prefix,
                    on_finished=None if archive is None else archive.finished, retention=archive,
                    metadata={"config": cfg.to_metadata(), "devices": backend.describe(),
                              "software": {"midspan": __version__}, "datum": datum_metadata(datum),
                              **backend.metadata()})


def receiver_bringup(cfg, port):
    """The receiver's bring-up as the configuration asks (``gnss.*``), on ``port``."""
    from drivers.gnss.bringup import ReceiverBringup
    from drivers.gnss.bringup_types import BringupPlan
    from drivers.gnss.ubx_config import LAYER_BBR, LAYER_FLASH, LAYER_RAM, F9PConfig

    save = {"none": 0, "bbr": LAYER_BBR, "flash": LAYER_FLASH, "bbr+flash": LAYER_BBR | LAYER_FLASH}
    rx = F9PConfig(rate_hz=float(cfg["gnss.nav_rate_hz"]), rtcm_in=cfg["gnss.rtcm_source"] != "none",
                   layers=LAYER_RAM | save[cfg["gnss.save_config"]])
    return ReceiverBringup(port, BringupPlan(rx, baud=int(cfg["gnss.baud"]), configure=bool(cfg["gnss.configure"])))


def make_telemetry(cfg, datum, thresholds, utc_clock, mqtt_url: str | None = None):
    """(publisher, telemetry) of the ``[mqtt]`` the configuration asks for (``mqtt_url``: ``--mqtt``, which
    switches it on), or (None, None); a ConfigError for a URL, a password file or a certificate it refuses."""
    if not (cfg["mqtt.enabled"] or mqtt_url):
        return None, None
    from .mqtt.commands import CommandHandler
    from .mqtt.link import MqttSettings
    from .mqtt.publisher import Publisher
    from .mqtt.telemetry import Telemetry

    settings = MqttSettings.from_config(cfg, mqtt_url)
    holder: list = []  # the telemetry, made after the publisher that reads its GPS now

    def datum_now():
        d = datum.current()
        return None if d is None else (d.height_m, d.source)

    def gps_now() -> int:
        return holder[0].last_t_gps_ns if holder else 0

    commands = None
    if settings.commands_enabled:  # off by default; the allow-list and the Modbus writes' checks
        commands = CommandHandler(settings.box_id, settings.commands, thresholds, datum, utc_clock, gps_now)
    pub = Publisher(settings, gps_now_ns=gps_now, datum=datum_now, on_command=commands)
    holder.append(Telemetry(pub, settings.box_id, settings.summary_every_s))
    return pub, holder[0]


def build_box(cfg, backend, *, live: bool = True, modbus: bool = True, web: bool = True, on_delivered=None,
              recorder: Recorder | None = None, mqtt_url: str | None = None) -> Box:
    """Everything the configuration asks for, on the backend's devices.

    ``modbus=False`` (``web=False``) leaves the Modbus server (the status
    page) out whatever the configuration says (benchmarks); ``on_delivered``
    replaces the simulation's truth hook. The page is built here and served
    from :meth:`Box.start_web`.
    """
    from .alarms import AlarmEvaluator, ThresholdStore
    from .datum import store_from_config
    from .modbus_server import ModbusConfig, ModbusExport

    clock = backend.clock_ns
    utc_clock = backend.utc_clock or time.time_ns  # the real backend: the system's UTC
    # a datum file that cannot be read does not stop the box: it records, with no datum in force
    # (the datum device says why in /health) until the file is mended or cleared
    datum = store_from_config(cfg, utc_clock(), open_unreadable=True)
    if datum.unreadable:
        log.warning("%s; recording without a datum until it is mended or cleared (midspan datum clear)",
                    datum.unreadable)
    archive = make_archive(cfg, backend) if recorder is None else None
    rec = recorder if recorder is not None else make_recorder(cfg, backend, datum.current(), archive)
    state = LiveState() if live else None
    mcfg = ModbusConfig.from_config(cfg)
    store = ThresholdStore(mcfg.thresholds_file, mcfg.thresholds)
    settings = ProcessorSettings.from_config(cfg)
    feed = None
    if web and state is not None and cfg["web.enabled"]:
        from .web.feed import WebFeed

        feed = WebFeed(float(cfg["web.history_s"]))
    publisher, telemetry = make_telemetry(cfg, datum, store, utc_clock, mqtt_url)
    proc = Processor(settings, rec, state, alarms=AlarmEvaluator(store), start_mono_ns=clock(), datum=datum,
                     feed=feed, archive=archive, telemetry=telemetry)
    if backend.kind == "sim":  # simulation: scoring against the truth, outside the pipeline
        SimScore(proc, backend.truth, rec)
    accel = AccelDevice(backend.make_accel, range_g=cfg["accel.range_g"], odr_hz=cfg["accel.odr_hz"],
                        hpf_hz=cfg["accel.hpf_hz"] or None, clock_ns=clock,
                        on_delivered=on_delivered or backend.on_delivered)
    # (the bring-up logs its own steps)
    gnss = GnssDevice(port := backend.make_gnss_port(), clock_ns=clock,
                      bringup=receiver_bringup(cfg, port) if backend.receiver_configurable else None)
    pps = EdgeDevice("pps", backend.make_pps, clock_ns=clock) if backend.has_pps else None
    drdy = EdgeDevice("drdy", backend.make_drdy, clock_ns=clock, times_only=True) if backend.has_drdy else None
    corrections = None
    settings_rtcm = backend.correction_settings()
    if settings_rtcm is not None:
        from drivers.gnss.correction_link import CorrectionLink

        corrections = CorrectionDevice(CorrectionLink(settings_rtcm, gnss.reader.write, clock_ns=clock),
                                       clock_ns=clock, settle=backend.settle_corrections,
                                       ready=lambda: gnss.ready)
    truth_times = backend.rig.true_sample_times if backend.kind == "sim" else None
    app = Appliance(proc, accel, gnss, pps, drdy, clock_ns=clock, truth_times=truth_times,
                    corrections=corrections)
    export = None
    if modbus and state is not None and (mcfg.tcp.enabled or mcfg.rtu.enabled):
        export = ModbusExport(mcfg, state, thresholds=store, datum=datum, utc_clock=utc_clock)
    page = None
    if feed is not None:
        from .web.server import StatusServer

        page = StatusServer(cfg["web.host"], int(cfg["web.port"]), state, feed, cfg["recorder.out_dir"],
                            box_id=cfg["box.id"])
    return Box(cfg, backend, rec, state, proc, app, export, page, archive, publisher)
