"""``--fault`` syntax of ``midspan simulate``: NAME:START[:END[:key=value,...]]."""
import errno
import re
import math

import pytest

from firmware_host.sim_rig import parse_faults
from firmware_host.errors import ConfigError


def test_fault_with_params():
    (f,) = parse_faults(["i2c_errors:10:16.5:p=0.7,errno=EIO,partial_p=0,label=x"])
    assert (f.name, f.start_s, f.end_s) == ("i2c_errors", 10.0, 16.5)
    assert f.params == {"p": 0.7, "errno": errno.EIO, "partial_p": 0, "label": "x"}


def test_fault_without_end_or_params():
    a, b = parse_faults(["gnss_outage:5", "pps_loss:1:"])
    assert a.end_s == math.inf and a.params == {} and b.end_s == math.inf


@pytest.mark.parametrize("spec, words", [("accel_unplug:x", "NAME:START"),
                                         ("i2c_errors:1:2:p", "'p' is not key=value"),
                                         ("i2c_errors:1:2:=3", "is not key=value")])
def test_bad_fault_specs_say_what(spec, words):
    with pytest.raises(ConfigError, match=words):
        parse_faults([spec])


@pytest.mark.parametrize("words, says", [
    (["--duration", "1e308"], "--duration 1e+308 s is longer than the world's clock can run"),
    (["--duration", "0.01"], "--duration 0.01 s is shorter than one acquisition period (100 ms"),
    (["--duration", "5", "--tick-ms", "9000"], "--duration 5 s is shorter than one acquisition period (9000 ms"),
    (["--tick-ms", "1e-9"], "--tick-ms: '1e-9' is not allowed: a number in 1..60000 ms"),
    (["--tick-ms", "1e9"], "--tick-ms: '1e9' is not allowed: a number in 1..60000 ms"),
    (["--seed", "99999999999999999999999"], "--seed: '99999999999999999999999' is not allowed: an integer in "
                                            "0..2147483647"),
    (["--odr-hz", "1e9"], "--odr-hz: '1e9' is not allowed: a number in 0.1..4000 Hz"),
    (["--gnss-hz", "0.001"], "--gnss-hz: '0.001' is not allowed: a number in 0.1..20 Hz"),
])
def test_a_run_that_would_simulate_nothing_or_never_end_is_refused_in_one_line(tmp_path, capsys, words, says):
    from firmware_host.cli import main

    rc = main(["simulate", "--out", str(tmp_path / "rec"), "--no-web", "--no-modbus", "--quiet", *words])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and says in err, err
    assert not list((tmp_path / "rec").glob("*.mcap"))


@pytest.mark.parametrize("rows", [2, 3])
def test_a_motion_table_too_short_for_its_spline_names_the_file(tmp_path, capsys, rows):
    from firmware_host.cli import main

    table = tmp_path / "motion.csv"
    table.write_text("time_s,height_m\n" + "".join(f"{k * 0.01:.2f},0.0\n" for k in range(rows)))
    rc = main(["simulate", "--motion", str(table), "--duration", "1", "--out", str(tmp_path / "rec"),
               "--no-web", "--no-modbus", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert f"{table}: {rows} rows" in err and "at least 4" in err


@pytest.mark.parametrize("given", ["--config", "--motion", "--gnss-replay"])
def test_a_summary_json_that_would_overwrite_an_input_is_refused(tmp_path, capsys, given):
    from firmware_host.cli import main

    path = tmp_path / "input.x"
    content = {"--config": "[sim]\nseed = 3\n",
               "--motion": "time_s,height_m\n" + "".join(f"{k * 0.01:.2f},0.0\n" for k in range(200)),
               "--gnss-replay": "$GPGGA,not much*00\r\n"}[given]
    path.write_bytes(content.encode())
    rc = main(["simulate", given, str(path), "--summary-json", str(path), "--duration", "1",
               "--out", str(tmp_path / "rec"), "--no-web", "--no-modbus", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "would overwrite" in err and given in err, err
    assert path.read_bytes() == content.encode()


@pytest.mark.parametrize("spec, words", [
    ("i2c_errors:1:2:p=-1", "p = '-1' is not allowed: a probability in 0..1"),
    ("i2c_errors:1:2:p=nan", "p = 'nan' is not allowed: a probability in 0..1"),
    ("i2c_errors:1:2:partial_p=1e308", "partial_p = '1e308' is not allowed: a probability in 0..1"),
    ("gnss_corrupt:1:2:p_byte=2", "p_byte = '2' is not allowed: a probability in 0..1"),
    # the text as given: 1e3 shown as "1000" had read "1000 is not allowed: a whole number"
    ("base_garbage:1:2:n_bytes=1e3", "n_bytes = '1e3' is not allowed: a whole number of bytes >= 0"),
    ("i2c_errors:1:2:errno=EBOGUS", "errno = 'EBOGUS' is not allowed: an errno name such as EIO, or its number"),
    ("accel_unplug:1:2:address=abc", "address = 'abc' is not allowed: a 7-bit I2C address, e.g. 0x1D"),
    ("base_garbage:1:2:n_bytes=-3", "n_bytes = '-3' is not allowed: a whole number of bytes >= 0"),
])
def test_a_fault_parameter_out_of_its_range_is_refused_before_the_run(spec, words):
    """A probability of -1 or NaN never fires (the fault silently absent); an errno or an
    address a twin cannot use ended the run with a traceback when the fault came."""
    with pytest.raises(ConfigError, match=re.escape(words)):
        parse_faults([spec])


def test_an_address_in_hex_is_a_number():
    (f,) = parse_faults(["accel_unplug:1:2:address=0x1D"])
    assert f.params == {"address": 0x1D}


def test_a_box_whose_datum_file_cannot_be_read_records_and_says_why(tmp_path, capsys):
    # it had exited 2 at the start (under systemd a restart loop with nothing recorded)
    from firmware_host.cli import main
    from firmware_host.mcap_read import iter_rows

    datum = tmp_path / "datum.json"
    datum.write_text("{half a file")
    cfg = tmp_path / "box.toml"
    cfg.write_text(f'[datum]\nfile = "{datum}"\n')
    out = tmp_path / "rec"
    rc = main(["simulate", "--config", str(cfg), "--duration", "8", "--out", str(out),
               "--no-web", "--no-modbus", "--quiet"])
    assert rc == 0, capsys.readouterr().err
    files = sorted(out.glob("*.mcap"))
    assert files and datum.read_text() == "{half a file"
    health = [r for r in iter_rows([str(f) for f in files], "/health")]
    reasons = {d.get("reason", "") for r in health for name, d in (r.get("devices") or {}).items() if name == "datum"}
    assert any(str(datum) in why and "no datum in force" in why for why in reasons), reasons
