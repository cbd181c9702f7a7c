"""``midspan datum``: set from recordings or a number, show, clear; what a box then reads."""
from __future__ import annotations

import json

import numpy as np
import pytest

from firmware_host import schemas
from firmware_host.cli import main
from firmware_host.datum import DatumStore
from firmware_host.recorder import Recorder

NS = 1_000_000_000
T0 = 1_418_000_000 * NS


def _recording(folder, minutes=15, rest_m=100.0, loaded_m=100.25, rate_hz=10.0):
    """A recording of fused height: the deck loaded until 10 min before its end, then at rest."""
    t_end = T0 + minutes * 60 * NS
    with Recorder(folder, fsync=False, min_free_bytes=0) as rec:
        for t_s in range(0, minutes * 60):
            t = T0 + t_s * NS + np.arange(int(rate_hz)) * int(NS / rate_hz)
            h = np.where(t < t_end - 600 * NS, loaded_m, rest_m) + 0.003 * np.sin(2 * np.pi * 2.0 * (t - T0) / NS)
            z = np.zeros(len(t))
            rec.write("/fusion/state", int(t[0]), schemas.fusion_state(t, h, z + 0.004, h - h.mean(), z, z, z + 1.0))
            rec.write("/gnss/fix", int(t[0]), {"t_gps_ns": int(t[0]), "fix_type": "rtk_fixed",
                                               "height_m": float(h[0]), "sigma_v_m": 0.01})
    return folder


def test_set_from_recordings_takes_the_last_ten_minutes(tmp_path, capsys):
    rec = _recording(tmp_path / "rec")
    path = tmp_path / "state" / "datum.json"
    assert main(["datum", "set", "--from", str(rec), "--file", str(path)]) == 0
    out = capsys.readouterr().out
    assert "datum set: 100.0000 m" in out and "command" in out and str(path) in out
    d = DatumStore(path).current()
    assert d.source == "command" and d.height_m == pytest.approx(100.0, abs=1e-4)
    assert d.sigma_m == pytest.approx(0.003 / np.sqrt(2), rel=0.05) and "mean of 6000 fused heights" in d.note
    # the last 15 minutes hold the loaded deck too: a different datum, and a spread it reports
    assert main(["datum", "set", "--from", str(rec), "--last-s", "900", "--file", str(path)]) == 0
    assert DatumStore(path).current().height_m == pytest.approx(100.0 + 0.25 * 300 / 900, abs=1e-3)


def test_set_show_and_clear_a_given_height(tmp_path, capsys):
    path = tmp_path / "datum.json"
    conf = tmp_path / "box.toml"
    conf.write_text(f'[datum]\nheight_m = 45.5\nfile = "{path}"\n')
    assert main(["datum", "show", "--config", str(conf)]) == 0
    assert "45.5000 m" in capsys.readouterr().out  # the configuration's, nothing stored
    assert main(["datum", "set", "--height-m", "45.7321", "--sigma-m", "0.002", "--config", str(conf)]) == 0
    capsys.readouterr()
    assert main(["datum", "show", "--json", "--config", str(conf)]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["stored"] and shown["datum"]["height_m"] == 45.7321 and shown["datum"]["sigma_m"] == 0.002
    assert main(["datum", "clear", "--config", str(conf)]) == 0
    assert "in force now: 45.5000 m" in capsys.readouterr().out and not path.exists()


def test_bad_input_is_refused_with_what_and_where(tmp_path, capsys):
    path = tmp_path / "datum.json"
    assert main(["datum", "set", "--height-m", "12000", "--file", str(path)]) == 2
    assert "-500..9000" in capsys.readouterr().err
    rec = tmp_path / "empty"
    with Recorder(rec, fsync=False, min_free_bytes=0) as r:
        r.write("/gnss/fix", T0, {"t_gps_ns": T0, "fix_type": "rtk_fixed", "height_m": 1.0, "sigma_v_m": 0.01})
    assert main(["datum", "set", "--from", str(rec), "--file", str(path)]) == 2
    assert "no /fusion/state" in capsys.readouterr().err and not path.exists()
    conf = tmp_path / "box.toml"
    conf.write_text('[datum]\nfile = ""\n')
    assert main(["datum", "show", "--config", str(conf)]) == 2
    assert "datum.file is empty" in capsys.readouterr().err


def test_a_datum_file_that_cannot_be_written_is_one_line(tmp_path, capsys):
    conf = tmp_path / "box.toml"
    conf.write_text('[datum]\nfile = "/proc/midspan-test/datum.json"\n')  # nobody can create it
    assert main(["datum", "set", "--height-m", "45.0", "--config", str(conf)]) == 2
    err = capsys.readouterr().err
    assert "cannot change the datum in /proc/midspan-test/datum.json" in err and "Traceback" not in err


@pytest.mark.parametrize("last_s", ["1e300", "1e12", "0.001"])
def test_a_last_s_no_recording_can_hold_or_too_short_to_average_is_one_line(tmp_path, capsys, last_s):
    rec = _recording(tmp_path / "rec", minutes=1)
    path = tmp_path / "datum.json"
    assert main(["datum", "set", "--from", str(rec), "--last-s", last_s, "--file", str(path)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--last-s" in err and "a number in 1..31536000 s" in err, err
    assert not path.exists()


@pytest.mark.parametrize("action", [["clear"], ["set", "--height-m", "45.0"]])
def test_an_unreadable_datum_file_can_be_cleared_or_set_as_the_box_asks(tmp_path, capsys, action):
    # a box started on such a file records without a datum and says "mend it or clear it"
    path = tmp_path / "datum.json"
    path.write_text("{half a file")
    assert main(["datum", "show", "--file", str(path)]) == 2  # shown, it is refused naming it
    assert str(path) in capsys.readouterr().err
    assert main(["datum", *action, "--file", str(path)]) == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    if action[0] == "clear":
        assert not path.exists() and "in force now: none" in out
    else:
        assert DatumStore(path).current().height_m == 45.0 and f"was: unreadable: {path}" in out
