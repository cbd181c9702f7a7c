"""One composition: `run` on a sim-backend configuration is `simulate`; the doctor on the twins."""
from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from firmware_host.backends import RealBackend, SimBackend, make_backend
from firmware_host.cli import main
from firmware_host.compose import build_box
from firmware_host.config import ConfigError, default, loads
from firmware_host.mcap_read import read_metadata, summarize

REPO = Path(__file__).resolve().parents[2]


def _sim_cfg(tmp_path, **extra):
    changes = {"box.backend": "sim", "recorder.out_dir": str(tmp_path / "rec"), "recorder.fsync": False,
               "modbus.tcp.enabled": False, "modbus.thresholds_file": "", "accel.drdy_line": 23, **extra}
    return default().with_(**{k.replace(".", "__"): v for k, v in changes.items()})


def test_backend_is_chosen_by_the_configuration(tmp_path):
    assert isinstance(make_backend(default()), RealBackend)
    b = make_backend(_sim_cfg(tmp_path), duration_s=5.0)
    try:
        assert isinstance(b, SimBackend) and b.stepped
        # the box's settings come from the configuration, the world from the scenario
        assert b.sc.odr_hz == 125.0 and b.sc.part == "adxl355" and b.sc.gnss_rate_hz == 10.0
    finally:
        b.close()


def test_simulated_box_built_once_runs_and_records(tmp_path):
    cfg = _sim_cfg(tmp_path)
    backend = make_backend(cfg, duration_s=6.0)
    box = build_box(cfg, backend)
    import threading

    box.run(threading.Event(), 6.0)
    box.close()
    box.close()  # idempotent
    assert box.proc.samples_in > 6 * 125 * 0.9
    assert box.proc.dropped_samples == 0
    files = sorted((tmp_path / "rec").glob("*.mcap"))
    assert files and files[0].name.startswith("sim-wilford")
    meta = read_metadata(str(files[0]))
    # the recording holds the flat configuration `replay` rebuilds the settings from
    assert meta["config"]["box.backend"] == '"sim"' and meta["simulation"]["scenario"] == "wilford"


def test_run_with_a_sim_backend_config_is_the_simulated_appliance(tmp_path):
    conf = tmp_path / "box.toml"
    conf.write_text(textwrap.dedent(f"""
        [box]
        backend = "sim"
        [accel]
        drdy_line = 23
        [recorder]
        out_dir = "{tmp_path / 'rec'}"
        fsync = false
        [modbus]
        thresholds_file = ""
        [modbus.tcp]
        bind = "127.0.0.1"
        port = 0
        [web]
        port = 0
        """))  # free ports (0): two tests at once (pytest -n) never meet on 5020 or 8080
    r = subprocess.run([sys.executable, "-m", "firmware_host.cli", "run", "--config", str(conf), "--duration", "4"],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "running (sim devices)" in r.stderr
    (f,) = sorted((tmp_path / "rec").glob("*.mcap"))
    s = summarize(str(f))
    assert s.topics["/imu/raw"].count > 0 and s.topics["/gnss/raw"].count > 0


def test_example_sim_config_checks_clean():
    assert main(["config", "check", str(REPO / "examples" / "simulated-box.toml")]) == 0


@pytest.mark.parametrize("text,needle", [
    ('[gnss]\nnav_rate_hz = 25.0', "gnss.nav_rate_hz = 25"),
    ('[gnss]\nnav_rate_hz = 3.0', "whole number of ms"),
    ('[pps]\nevent_clock = "realtime"', "pps.event_clock"),
    ('[sim]\nfaults = ["nonsense:5"]', "unknown fault 'nonsense'"),
    ('[sim]\nfaults = ["gnss_outage:x"]', "NAME:START"),
    ('[box]\nid = "a b"', "box.id"),
    ('[box]\nbackend = "qemu"', "box.backend"),
    ('[accel]\npart = "adxl345"\naddress = 0x53\nodr_hz = 100.0\nrange_g = 16\ndrdy_line = 23', "DATA_READY is a level"),
    ('[sim]\ni2c_adapter = "i801"', "sim.i2c_adapter"),
])
def test_config_refuses_what_the_code_cannot_do(text, needle):
    with pytest.raises(ConfigError) as e:
        loads(text)
    assert needle in str(e.value)


@pytest.mark.parametrize("adapter", ["bcm2835", "designware", "smbus-only"])
def test_the_simulated_box_runs_on_every_adapter_model(tmp_path, adapter):
    import threading

    # smbus-only (i2c-stub) reads at most 32 bytes (3 FIFO sets) at once: drained often
    tick_s = 0.03 if adapter == "smbus-only" else None
    extra = {"accel.odr_hz": 62.5} if adapter == "smbus-only" else {}
    cfg = _sim_cfg(tmp_path, **{"sim.i2c_adapter": adapter, **extra})
    backend = make_backend(cfg, duration_s=4.0)
    assert backend.rig.bus.adapter.name == adapter
    box = build_box(cfg, backend)
    box.run(threading.Event(), 4.0, tick_s=tick_s)
    box.close()
    assert backend.rig.bus.refused == 0  # the driver never sent a transfer the adapter refuses
    assert box.proc.samples_in > 0 and box.proc.dropped_samples == 0


def test_doctor_on_the_twins(capsys):
    assert main(["doctor"]) == 0
    out = capsys.readouterr().out
    for name in ("I2C bus", "accelerometer", "GNSS receiver", "PPS", "DRDY", "disk", "datum", "host clock"):
        assert f"ok   {name}:" in out, out
    assert "adxl355 at 0x1d" in out and "1 Hz" in out


def test_doctor_names_the_fix_for_a_missing_accelerometer(tmp_path, capsys):
    conf = tmp_path / "box.toml"
    conf.write_text('[box]\nbackend = "sim"\n[accel]\naddress = 0x53\n')  # nothing answers there
    assert main(["doctor", "--config", str(conf)]) == 1
    out = capsys.readouterr().out
    assert "FAIL accelerometer:" in out and "0x53" in out


def test_corrections_reach_the_receiver_and_their_age_reaches_modbus(tmp_path):
    import threading

    from firmware_host.live_state import NO_CORRECTION_AGE

    cfg = _sim_cfg(tmp_path, **{"sim.rtk_converged": True, "sim.scenario_faults": False, "gnss.rtcm_source": "ntrip",
                                "gnss.ntrip.host": "127.0.0.1", "gnss.ntrip.mountpoint": "MIDSPAN"})
    backend = make_backend(cfg, duration_s=15.0)
    box = build_box(cfg, backend)
    box.run(threading.Event(), 15.0)
    box.close()
    rx = backend.rig.receiver
    assert rx.rtcm_frames_in > 10  # the base station's frames, through the caster, the link and the UART
    snap = box.live.latest()
    assert snap.fix_type.value == "rtk_fixed"
    assert snap.correction_age_ms != NO_CORRECTION_AGE and snap.correction_age_ms < 3000
    c = box.app.corrections.counters()
    assert c["connects"] == 1 and c["frames_forwarded"] >= rx.rtcm_frames_in


def test_doctor_says_a_receiver_device_that_is_a_regular_file_is_not_a_serial_port(tmp_path, capsys):
    not_a_port = tmp_path / "ttyGNSS"
    not_a_port.write_bytes(b"\x00" * 100)  # a mistyped path that a file took, or a capture
    conf = tmp_path / "box.toml"
    conf.write_text(f'[gnss]\ndevice = "{not_a_port}"\n[recorder]\nout_dir = "{tmp_path / "rec"}"\n')
    assert main(["doctor", "--config", str(conf)]) == 1
    line = next(x for x in capsys.readouterr().out.splitlines() if "GNSS receiver" in x)
    assert f"{not_a_port} is not a serial port (a regular file)" in line and "fix gnss.device" in line, line
    assert "TX/RX" not in line


def test_doctor_says_a_datum_file_that_cannot_be_read_and_how_to_mend_it(tmp_path, capsys):
    # the box starts on such a file without a datum (a degraded device in /health): commissioning
    # should catch it before the box is left at mid-span
    datum = tmp_path / "datum.json"
    datum.write_text("{half a file")
    conf = tmp_path / "box.toml"
    conf.write_text(f'[box]\nbackend = "sim"\n[datum]\nfile = "{datum}"\n[recorder]\nout_dir = "{tmp_path / "rec"}"\n')
    assert main(["doctor", "--config", str(conf)]) == 1
    out = capsys.readouterr().out
    assert [x.split(":")[0].strip() for x in out.splitlines() if "FAIL" in x] == ["FAIL datum"], out
    line = next(x for x in out.splitlines() if " datum:" in x)
    assert line.strip().startswith("FAIL datum:") and str(datum) in line and "midspan datum clear" in line, line
    datum.write_text('{"height_m": 45.0, "set_utc_ns": 1, "source": "command"}')
    assert main(["doctor", "--config", str(conf)]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if " datum:" in x)
    assert line.strip() == f"ok   datum: {datum}: 45.0000 m (command)", line
