"""The TOML configuration: the example file is the schema's, and every kind of
bad key or value gives a message naming the key, the value and what is allowed."""
from __future__ import annotations

import json
import os
import tomllib
from pathlib import Path

import pytest

from firmware_host import cli, config
from firmware_host.errors import ConfigError
from firmware_host.modbus_server import ModbusConfig

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "midspan.toml"


def problems(text: str) -> list[str]:
    with pytest.raises(ConfigError) as ei:
        config.loads(text, source="t.toml")
    msg = str(ei.value)
    assert msg.startswith("t.toml: ")
    return [line.strip() for line in msg.splitlines()[1:]]


def one(text: str) -> str:
    p = problems(text)
    assert len(p) == 1, p
    return p[0]


def test_example_is_generated_from_the_schema_and_documents_every_key():
    text = EXAMPLE.read_text()
    assert text == config.example_toml(), "regenerate: midspan config example > examples/midspan.toml"
    cfg = config.load(EXAMPLE)
    assert cfg.explicit == frozenset(config.KEY_BY_NAME)  # every key is in the file
    assert dict(cfg.values) == dict(config.default().values)
    data = tomllib.loads(text)
    for key in config.KEYS:
        d = data
        for part in key.name.split("."):
            d = d[part]
        # each key is preceded by its doc and its allowed values
        i = text.index(f"\n{key.leaf} = ", text.index(f"[{key.section}]"))
        before = text[:i].rsplit("\n", 4)
        assert any(line.startswith("# Allowed: ") for line in before), key.name
        assert key.doc and key.allowed()


def test_schema_is_complete_data():
    sections = set(config.SECTIONS)
    for s in ("recorder", "accel", "gnss", "gnss.ntrip", "pps", "timesync", "fusion", "modbus",
              "modbus.tcp", "modbus.rtu", "alarms"):
        assert s in sections
    for key in config.KEYS:
        ok, _v, why = config._check(key, key.default)
        assert ok, f"{key.name}: default {key.default!r} fails its own check: {why}"
        assert key.doc[-1] != ".", key.name  # the example adds the full stop
    for name in ("accel.i2c_bus", "accel.address", "accel.range_g", "accel.odr_hz", "accel.hpf_hz",
                 "accel.drdy_line", "gnss.device", "gnss.baud", "gnss.configure", "gnss.nav_rate_hz",
                 "gnss.ntrip.host", "gnss.ntrip.port", "gnss.ntrip.mountpoint", "gnss.ntrip.user",
                 "gnss.ntrip.password", "gnss.rtcm_source", "pps.chip", "pps.line", "pps.event_clock",
                 "timesync.merge_delay_s", "fusion.sensor_profile", "fusion.lag_s",
                 "fusion.multipath_cutoff_hz", "fusion.gate_chi2", "modbus.tcp.bind", "modbus.tcp.port",
                 "modbus.rtu.port", "modbus.rtu.baudrate", "modbus.rtu.parity", "modbus.rtu.unit_id",
                 "modbus.word_order", "modbus.allow_writes", "modbus.allowed_clients",
                 "recorder.out_dir", "recorder.max_file_bytes", "recorder.max_file_s",
                 "recorder.min_free_bytes", "alarms.dynamic_limit_m"):
        assert name in config.KEY_BY_NAME, name


def test_access_forms_and_partial_file():
    cfg = config.loads('[accel]\npart = "adxl345"\nodr_hz = 100\naddress = 0x53\n'
                       '[modbus.tcp]\nport = 5020\n[alarms]\ndynamic_limit_m = 0.02\n')
    assert cfg["accel.odr_hz"] == 100.0 and isinstance(cfg["accel.odr_hz"], float)
    assert cfg.accel.part == "adxl345" and cfg.accel.address == 0x53
    assert cfg.modbus.tcp.port == 5020 and cfg.gnss.ntrip.port == 2101
    assert cfg.explicit == {"accel.part", "accel.odr_hz", "accel.address", "modbus.tcp.port",
                            "alarms.dynamic_limit_m"}
    with pytest.raises(AttributeError, match=r"\[accel\] has no key 'odr'"):
        cfg.accel.odr
    with pytest.raises(AttributeError, match="read-only"):
        cfg.accel.part = "x"
    # the Modbus server's settings are built from the validated configuration
    mc = ModbusConfig.from_config(cfg)
    assert mc.tcp.port == 5020 and mc.rtu.parity == "E"
    assert mc.thresholds["dynamic_limit_m"] == 0.02
    assert cfg.section("alarms")["dynamic_limit_m"] == 0.02
    assert cfg.with_(accel__odr_hz=200.0)["accel.odr_hz"] == 200.0
    with pytest.raises(ConfigError, match="accel.odr_hz = 210 is not allowed"):
        cfg.with_(accel__odr_hz=210.0)


def test_metadata_masks_the_password():
    cfg = config.loads('[gnss]\nrtcm_source = "ntrip"\n[gnss.ntrip]\nhost = "caster.example"\n'
                       'mountpoint = "MOUNT"\npassword = "hunter2"\n')
    meta = cfg.to_metadata()
    assert json.loads(meta["gnss.ntrip.password"]) == "***" and "hunter2" not in json.dumps(meta)
    assert json.loads(meta["gnss.ntrip.host"]) == "caster.example"
    assert all(isinstance(v, str) for v in meta.values())


# --------------------------------------------------------------- bad keys

def test_unknown_key_with_did_you_mean():
    assert one("[accel]\nodr = 125\n") == \
        "accel.odr is not a known key of [accel]; did you mean accel.odr_hz?"


def test_unknown_section_with_did_you_mean():
    assert one("[acel]\npart = 'adxl355'\n") == "[acel] is not a known section; did you mean [accel]?"


def test_key_in_the_wrong_section_points_to_the_right_one():
    assert one("[gnss]\nodr_hz = 125\n") == \
        "gnss.odr_hz is not a known key of [gnss]; did you mean accel.odr_hz?"


def test_unknown_key_without_a_close_match_lists_the_known_ones():
    msg = one("[pps]\nzzz = 1\n")
    assert msg.startswith("pps.zzz is not a known key of [pps]; known keys: chip, line, edge, event_clock")


def test_top_level_key_and_section_given_as_a_value():
    assert "is not a known key (keys live in sections); did you mean [fusion]?" in one("fusio = 1\n")
    assert one("accel = 5\n") == "accel = 5 is not allowed: [accel] is a section (a table of keys), not a value"


def test_unknown_subsection():
    assert one("[gnss.ntrp]\nhost = 'x'\n") == "[gnss.ntrp] is not a known section; did you mean [gnss.ntrip]?"


# --------------------------------------------------------------- bad values

@pytest.mark.parametrize("text, expected", [
    ("[recorder]\nmax_file_s = 'one hour'\n",
     'recorder.max_file_s = "one hour" is not allowed: expected a number in 10..86400 s, got a string'),
    ("[accel]\ni2c_bus = 1.0\n",
     "accel.i2c_bus = 1.0 is not allowed: expected an integer in 0..31 (no decimal point), got a number"),
    ("[gnss]\nconfigure = 1\n", "gnss.configure = 1 is not allowed: expected true or false, got an integer"),
    ("[pps]\nline = true\n", "pps.line = true is not allowed: expected an integer in 0..511, got a boolean"),
    ("[recorder]\nmax_file_s = 5\n", "recorder.max_file_s = 5 is not allowed: expected a number in 10..86400 s"),
    ("[recorder]\nmin_free_bytes = -1\n",
     "recorder.min_free_bytes = -1 is not allowed: expected an integer >= 0 bytes"),
    ("[accel]\npart = 'adxl356'\n",
     'accel.part = "adxl356" is not allowed: expected one of adxl355, adxl345'),
    ("[accel]\naddress = 0x1E\n", "accel.address = 30 is not allowed: expected one of 0x1D, 0x53"),
    ("[modbus]\nword_order = 'BADC'\n",
     'modbus.word_order = "BADC" is not allowed: expected one of ABCD, CDAB'),
    ("[gnss]\nbaud = 115201\n", "gnss.baud = 115201 is not allowed: expected one of 9600, 19200, 38400, "
                                "57600, 115200, 230400, 460800, 921600 baud"),
    ("[fusion]\nlag_s = nan\n", "fusion.lag_s = nan is not allowed: expected a number in 0..60 s, got nan"),
    ("[fusion]\ngate_chi2 = inf\n",
     "fusion.gate_chi2 = inf is not allowed: expected a number in 1..1000, got inf"),
    ("[modbus]\nallowed_clients = '10.0.0.1'\n",
     'modbus.allowed_clients = "10.0.0.1" is not allowed: expected a list of strings'),
    ("[modbus]\nallowed_clients = ['10.0.0.1', 5]\n",
     'modbus.allowed_clients = ["10.0.0.1", 5] is not allowed: expected a list of strings'),
    ("[gnss]\ndevice = 3\n", "gnss.device = 3 is not allowed: expected a string, got an integer"),
    ("[alarms]\nfreq_baseline_hz = 500.0\n",
     "alarms.freq_baseline_hz = 500.0 is not allowed: expected a number in 0.05..100 Hz"),
    ("[modbus.rtu]\nunit_id = 0\n", "modbus.rtu.unit_id = 0 is not allowed: expected an integer in 1..247"),
    ("[recorder]\nout_dir = {a = 1}\n",
     "recorder.out_dir = {a = 1} is not allowed: expected a string, got a table"),
])
def test_bad_value_names_key_value_and_what_is_allowed(text, expected):
    assert one(text) == expected


@pytest.mark.parametrize("text, expected", [
    ("[accel]\nodr_hz = 100\n", "accel.odr_hz = 100 is not allowed: adxl355 rates are 4000, 2000, 1000, "
                                "500, 250, 125, 62.5, 31.25, 15.625, 7.813, 3.906 Hz"),
    ("[accel]\npart = 'adxl345'\nodr_hz = 125\naddress = 0x53\n",
     "accel.odr_hz = 125 is not allowed: adxl345 rates are 3200, 1600, 800, 400, 200, 100, 50, 25, 12.5, "
     "6.25, 3.13, 1.56, 0.78, 0.39, 0.2, 0.1 Hz"),
    ("[accel]\nrange_g = 16\n", "accel.range_g = 16 is not allowed: adxl355 ranges are 2, 4, 8 g"),
    ("[accel]\npart = 'adxl345'\nodr_hz = 100\nhpf_hz = 0.1\n",
     "accel.hpf_hz = 0.1 is not allowed: the adxl345 has no high-pass filter; use 0"),
    ("[gnss]\nrtcm_source = 'serial'\n",
     'gnss.rtcm_device = "" is not allowed: gnss.rtcm_source = "serial" needs a device'),
    ("[accel]\ndrdy_line = 18\n", "accel.drdy_line = 18 is not allowed: it is pps.line on the same chip"),
    ("[modbus.rtu]\nenabled = true\nport = '/dev/serial0'\n",
     'modbus.rtu.port = "/dev/serial0" is not allowed: the GNSS uses that port'),
    ("[modbus]\nallowed_clients = ['10.0.0.0/33']\n",
     'modbus.allowed_clients has "10.0.0.0/33": not an IP address or CIDR network'),
    ("[modbus.tcp]\nbind = 'localhost'\n",
     'modbus.tcp.bind = "localhost" is not allowed: expected an IP address'),
    ("[gnss]\nrtcm_source = 'tcp'\nrtcm_tcp = 'base.local:99999'\n",
     'gnss.rtcm_tcp = "base.local:99999" is not allowed: gnss.rtcm_source = "tcp" needs host:port, '
     'the port 1..65535'),
    ("[gnss]\nrtcm_source = 'tcp'\nrtcm_tcp = 'base.local:0'\n",
     'gnss.rtcm_tcp = "base.local:0" is not allowed: gnss.rtcm_source = "tcp" needs host:port, '
     'the port 1..65535'),
    ("[recorder]\nout_dir = ' '\n",
     'recorder.out_dir = " " is not allowed: the folder of the recordings (empty: whatever folder the '
     'box was started in)'),
])
def test_rules_across_keys(text, expected):
    assert one(text) == expected


def test_adxl355_high_pass_corner_must_be_a_table_value():
    msg = one("[accel]\nodr_hz = 1000\nhpf_hz = 1.0\n")
    assert msg.startswith("accel.hpf_hz = 1 is not allowed: at 1000 Hz the adxl355 corners are 0 (off), 2.47,")
    ok = config.loads("[accel]\nodr_hz = 1000\nhpf_hz = 2.47\n")
    assert ok["accel.hpf_hz"] == 2.47


def test_ntrip_needs_host_and_mountpoint():
    assert problems("[gnss]\nrtcm_source = 'ntrip'\n") == [
        'gnss.ntrip.host = "" is not allowed: gnss.rtcm_source = "ntrip" needs it',
        'gnss.ntrip.mountpoint = "" is not allowed: gnss.rtcm_source = "ntrip" needs it']


def test_every_problem_is_listed_at_once():
    p = problems("[accel]\nodr = 1\npart = 'x'\n[recorder]\nflush_s = 9\n[acel]\n")
    assert len(p) == 4
    assert "2 problems" not in p and any("accel.odr " in x for x in p) and any("[acel]" in x for x in p)


def test_file_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"cannot read configuration .*nope.toml: No such file"):
        config.load(tmp_path / "nope.toml")
    bad = tmp_path / "syntax.toml"
    bad.write_text("[accel]\npart = adxl355\n")
    with pytest.raises(ConfigError, match=r"syntax.toml: not valid TOML: .*line 2"):
        config.load(bad)
    latin = tmp_path / "latin.toml"
    latin.write_bytes(b"[gnss]\ndevice = '/dev/tty\xe9'\n")
    with pytest.raises(ConfigError, match="not UTF-8"):
        config.load(latin)
    dup = tmp_path / "dup.toml"
    dup.write_text("[accel]\npart = 'adxl355'\npart = 'adxl345'\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        config.load(dup)


# --------------------------------------------------------------- the command

def test_config_check_command(tmp_path, capsys):
    assert cli.main(["config", "check", str(EXAMPLE)]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"OK: {EXAMPLE}: {len(config.KEYS)} key(s) set")
    good = tmp_path / "good.toml"
    good.write_text("[accel]\nodr_hz = 250\n")
    assert cli.main(["config", "check", str(good)]) == 0
    assert "1 key(s) set" in capsys.readouterr().out
    bad = tmp_path / "bad.toml"
    bad.write_text("[accel]\nodr_hz = 100\n")
    assert cli.main(["config", "check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("midspan config: error: ") and "accel.odr_hz = 100 is not allowed" in err
    assert cli.main(["config", "example"]) == 0
    assert capsys.readouterr().out == config.example_toml()


def test_recorder_section_is_the_recorders_keyword_arguments(tmp_path):
    from firmware_host.recorder import Recorder
    cfg = config.loads(f'[recorder]\nout_dir = "{tmp_path}"\nmax_file_s = 60\nflush_s = 0.5\n')
    with Recorder(**cfg.section("recorder"), leap_s=cfg["timesync.leap_s"],
                  metadata={"config": cfg.to_metadata()}) as rec:
        assert rec.max_file_ns == 60 * 10**9 and rec.flush_ns == 5 * 10**8 and rec.fsync is True
        assert rec.out_dir == tmp_path


def test_the_i2c_clock_sets_when_the_fifo_count_was_latched():
    from firmware_host.processor import Processor, ProcessorSettings

    for hz, lead_ns in ((400_000.0, 25_000), (100_000.0, 100_000), (1_000_000.0, 10_000)):
        cfg = config.validate({"accel": {"i2c_clock_hz": hz}}, "test")
        proc = Processor(ProcessorSettings.from_config(cfg))
        assert proc.sample_clock.count_latch_lead_ns == lead_ns  # the count byte and the STOP


@pytest.mark.parametrize("name", config.KEY_BY_NAME["fusion.sensor_profile"].choices)
def test_every_sensor_profile_config_check_accepts_builds_a_filter_and_a_twin(name, tmp_path, capsys):
    # The profiles offered and the ones the filter and the twins know are one
    # table (fusion.model.SENSOR_PROFILES): a profile that passes `config
    # check` must not raise KeyError in `run` or `replay`.
    from drivers.sim.adxl import SimADXL355
    from drivers.sim.profiles import PROFILES
    from drivers.sim.world import World
    from firmware_host.processor import ProcessorSettings
    from fusion.online import OnlineFuser

    path = tmp_path / "profile.toml"
    path.write_text(f'[fusion]\nsensor_profile = "{name}"\n')
    assert cli.main(["config", "check", str(path)]) == 0, capsys.readouterr().err
    cfg = config.load(path)
    settings = ProcessorSettings.from_config(cfg)
    fuser = OnlineFuser(settings.fusion, causal=False)
    assert fuser.cfg.sensor == settings.fusion.sensor
    twin = SimADXL355(World(seed=3), profile=PROFILES[name])
    assert twin.profile.name == name and twin.profile.noise_sigma_mps2(1000.0) > 0.0


def test_a_configuration_that_is_a_pipe_or_endless_is_refused_not_read_twice_or_whole(tmp_path, capsys):
    """A pipe (``config check <(generate)``) is read once by the check of the command line: the
    configuration read after it would be empty and 'OK'; /dev/zero or a recording given by
    mistake would be read whole into memory."""
    import threading

    fifo = tmp_path / "conf.fifo"
    os.mkfifo(fifo)
    def feed():
        try:
            fifo.write_text("[accel]\nodr_hz = 'x'\n")
        except BrokenPipeError:  # the reader closed it first
            pass

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    assert cli.main(["config", "check", str(fifo)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "not a regular file" in err, err
    feeder.join(5)
    assert cli.main(["config", "check", "/dev/zero"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "not a regular file" in err, err
    big = tmp_path / "big.toml"
    big.write_bytes(b"# a comment\n" * (config.MAX_CONFIG_BYTES // 12 + 1))
    assert cli.main(["config", "check", str(big)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "larger than" in err, err
    with pytest.raises(ConfigError, match="larger than"):
        config.load(big)


@pytest.mark.parametrize("value", ["[" * 100_000 + "]" * 100_000, "{x=" * 3000 + "1" + "}" * 3000])
def test_a_value_nested_past_the_toml_parsers_depth_is_not_toml_in_one_line(tmp_path, capsys, value):
    deep = tmp_path / "deep.toml"
    deep.write_text(f"a = {value}\n")
    assert cli.main(["config", "check", str(deep)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "not valid TOML" in err and "nested" in err, err[-300:]
    with pytest.raises(ConfigError, match="not valid TOML: nested"):
        config.load(deep)


def test_a_file_saved_with_a_byte_order_mark_is_read(tmp_path, capsys):
    """Windows editors (Notepad) begin UTF-8 with a byte-order mark, which tomllib takes for a
    statement ('Invalid statement at line 1, column 1')."""
    f = tmp_path / "box.toml"
    f.write_bytes(b"\xef\xbb\xbf[accel]\r\nodr_hz = 250\r\n")
    assert cli.main(["config", "check", str(f)]) == 0
    assert "1 key(s) set" in capsys.readouterr().out
    assert config.load(f)["accel.odr_hz"] == 250
