"""Every option of every ``midspan`` subcommand refuses bad values in one line, exit 2.

The test walks ``build_parser()`` itself: a new option is tried as soon as it
exists, and an option that takes a value but has no kind (``firmware_host.cli.args``)
fails here until it gets one.
"""
import argparse
import os

import pytest

from firmware_host.cli import args as kinds
from firmware_host.cli import build_parser, main


def walk(parser: argparse.ArgumentParser, prefix=()):
    """(command words, action) for every action of every (nested) subcommand."""
    for action in parser._actions:  # argparse has no public list of a parser's actions
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from walk(sub, prefix + (name,))
        else:
            yield prefix, action


def takes_value(action) -> bool:
    return action.nargs != 0 and not isinstance(action, (argparse._HelpAction, argparse._VersionAction))


@pytest.fixture
def files(tmp_path):
    folder = tmp_path / "folder"
    folder.mkdir()
    (tmp_path / "empty").write_bytes(b"")
    (tmp_path / "text.txt").write_text("hello = = world\n")
    (tmp_path / "empty-folder").mkdir()
    return {"missing": str(tmp_path / "nope" / "missing.x"), "folder": str(folder),
            "empty": str(tmp_path / "empty"), "text": str(tmp_path / "text.txt"),
            "empty_folder": str(tmp_path / "empty-folder")}


NUMBERS = ["abc", "", "nan", "inf", "-inf", "1e999"]


def bad_values(action, f) -> list[str]:
    """The bad values of the option's kind."""
    if action.choices is not None:
        return ["nonsense", ""]
    kind = getattr(action.type, "kind", None)
    table = {
        "positive_float": NUMBERS + ["-5", "0", "-0"],
        "non_negative_float": NUMBERS + ["-5", "-1e-9"],
        "int": ["abc", "1.5", ""],
        "non_negative_int": ["abc", "1.5", "-1", ""],
        "positive_int": ["abc", "1.5", "0", "-1"],
        "port": ["abc", "-1", "65536", "1.5"],
        "ip_address": ["not-an-ip", "999.1.1.1", ""],
        "ip_network": ["not-an-ip", "10.0.0.0/33", ""],
        "host_port": ["nonsense", "127.0.0.1", "127.0.0.1:65536", "999.1.1.1:80", ":80", "127.0.0.1:x"],
        "config_key": lambda: ["nonsense", "1.5e400"]
        + ([str(int(action.type.key.min) - 1)] if action.type.key.min is not None else [])
        + ([str(int(action.type.key.max) + 1)] if action.type.key.max is not None else [])
        + (["7"] if action.type.key.choices is not None else []),
        "float_in": lambda: NUMBERS + [str(action.type.lo - 0.5), str(action.type.hi + 1)],
        "csv_file": [f["missing"], f["folder"], ""],
        "input_file": [f["missing"], f["folder"], f["empty"]],
        "device": [f["missing"], f["folder"], ""],
        "toml_file": [f["missing"], f["folder"], f["empty"], f["text"]],
        "mcap_input": [f["missing"], f["empty"], f["text"], f["empty_folder"]],
        "output_dir": ["/proc/midspan-test/dir", f["text"], ""],
        "output_file": ["/proc/midspan-test/out.x", f["folder"], ""],
        "archive_input": [f["missing"], f["empty"], f["text"], f["empty_folder"], "nosuch://bucket/x", ""],
        "scheduler": ["nonsense", "tcp://10.0.0.5", "tcp://10.0.0.5:99999", "http://10.0.0.5:8786", ""],
        "options_file": [f["missing"], f["folder"], f["text"]],
        "input_dir": [f["missing"], f["text"], ""],
        "mqtt_url": ["", "http://broker:80", "mqtts://", "mqtts://h:99999", "mqtts://u:p@h", "mqtts://h/path"],
        "fault": ["nonsense:5", "accel_unplug:x", "accel_unplug:5:2", "i2c_errors:1:2:p"],
    }
    values = table[kind]
    return values() if callable(values) else values


CASES = [(words, a) for words, a in walk(build_parser()) if takes_value(a)]


def case_id(case):
    words, a = case
    return " ".join(words + (a.option_strings[0] if a.option_strings else a.metavar or a.dest,))


def test_the_walk_finds_every_command():
    commands = {words for words, _ in walk(build_parser())}
    for expected in [("simulate",), ("run",), ("inspect",), ("replay",), ("fuse",), ("modbus-map",),
                     ("modbus-serve",), ("config", "check"), ("config", "example"), ("doctor",)]:
        assert expected in commands
    assert len(CASES) > 40


@pytest.mark.parametrize("case", CASES, ids=[case_id(c) for c in CASES])
def test_every_option_has_a_kind(case):
    _words, action = case
    assert action.choices is not None or getattr(action.type, "kind", None), (
        f"{case_id(case)} takes a value of no checked kind: give it a type= from firmware_host.cli.args")


@pytest.mark.parametrize("case", CASES, ids=[case_id(c) for c in CASES])
def test_bad_values_get_one_line_and_exit_2(case, files, capsys):
    words, action = case
    if action.choices is None and not getattr(action.type, "kind", None):
        pytest.fail(f"{case_id(case)} has no kind")
    name = action.option_strings[0] if action.option_strings else action.metavar or action.dest
    for value in bad_values(action, files):
        argv = [*words, f"{name}={value}"] if action.option_strings else [*words, value]
        rc = main(argv)
        err = capsys.readouterr().err
        assert rc == 2, (argv, err)
        lines = err.strip("\n").split("\n")
        assert len(lines) == 1, (argv, err)
        assert "Traceback" not in err
        assert name in lines[0], (argv, lines[0])
        assert repr(value) in lines[0] or (value and value in lines[0]), (argv, lines[0])
    assert not os.path.exists("/proc/midspan-test")


def test_an_output_folder_is_created_when_missing(tmp_path, capsys):
    out = tmp_path / "new" / "plots"
    assert kinds.output_dir(str(out)) == str(out) and out.is_dir()
    target = tmp_path / "deeper" / "x.mcap"
    assert kinds.output_file(str(target)) == str(target) and target.parent.is_dir() and not target.exists()


def test_a_good_value_of_each_kind_passes(tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text("[accel]\nodr_hz = 125.0\n")
    assert kinds.toml_file(str(toml)) == str(toml)
    assert kinds.positive_float("2.5") == 2.5 and kinds.non_negative_float("0") == 0.0
    assert kinds.tcp_port("0") == 0 and kinds.tcp_port("65535") == 65535
    assert kinds.ip_address("127.0.0.1") == "127.0.0.1"
    assert kinds.ip_network("10.0.0.0/24") == "10.0.0.0/24" and kinds.ip_network("10.0.0.5") == "10.0.0.5"
    assert kinds.config_key("modbus.rtu.unit_id")("247") == 247
    assert kinds.config_key("modbus.rtu.baudrate")("115200") == 115200
    assert kinds.fault_spec("i2c_errors:10:20:p=0.3") == "i2c_errors:10:20:p=0.3"
    assert kinds.mqtt_url("mqtts://broker.example:8883") == "mqtts://broker.example:8883"
    assert kinds.mqtt_url("mqtt://127.0.0.1") == "mqtt://127.0.0.1"  # plain: the configuration decides
    rec = tmp_path / "r.mcap"
    rec.write_bytes(kinds.MCAP_MAGIC + b"\0" * 16)
    assert kinds.mcap_input(str(rec)) == str(rec) and kinds.mcap_input(str(tmp_path)) == str(tmp_path)


@pytest.mark.parametrize("argv, words", [
    (["simulate", "--duration", "-5"], ["--duration", "'-5'", "> 0"]),
    (["simulate", "--fault", "nonsense:5"], ["--fault", "unknown fault 'nonsense'"]),
    (["simulate", "--out", "/proc/foo"], ["--out", "/proc/foo"]),
    (["inspect", "GARBAGE", "--plot", "/tmp"], ["FILE", "not an MCAP recording"]),
    (["inspect", "GOOD"], ["good.mcap", "no message could be read"]),
    (["fuse", "--export-trial", "/proc/trial"], ["--export-trial", "/proc/trial"]),
    (["replay", "GOOD", "--out", "/proc/x/y.mcap"], ["--out", "/proc/x"]),
])
def test_the_cases_of_issue_17(argv, words, tmp_path, capsys):
    garbage = tmp_path / "garbage.mcap"
    garbage.write_text("not a recording\n")
    good = tmp_path / "good.mcap"
    good.write_bytes(kinds.MCAP_MAGIC + b"\0" * 16)
    argv = [{"GARBAGE": str(garbage), "GOOD": str(good)}.get(a, a) for a in argv]
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err
    for w in words:
        assert w in err, err


def test_a_box_that_cannot_record_does_not_start(tmp_path, capsys):
    from firmware_host.recorder import RecorderError, check_can_record

    check_can_record(tmp_path / "rec", 0)
    assert (tmp_path / "rec").is_dir()
    with pytest.raises(RecorderError, match="cannot create folder '/proc/x'"):
        check_can_record("/proc/x", 0)
    (tmp_path / "file").write_text("x")
    with pytest.raises(RecorderError, match="is a file"):
        check_can_record(tmp_path / "file", 0)

    class Usage:
        free = 1000
    old = tmp_path / "rec" / "midspan-old.mcap"
    old.write_bytes(b"x" * 500)
    check_can_record(tmp_path / "rec", 1500, disk_usage=lambda _p: Usage)  # the old file would go
    with pytest.raises(RecorderError, match="below recorder.min_free_bytes=1501"):
        check_can_record(tmp_path / "rec", 1501, disk_usage=lambda _p: Usage)
    # and the command says so in one line before it runs anything
    rc = main(["simulate", "--out", str(tmp_path / "sim"), "--min-free-mb", "1e12", "--duration", "1",
               "--no-modbus", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "recorder.min_free_bytes" in err, err
    assert not list((tmp_path / "sim").glob("*.mcap"))
