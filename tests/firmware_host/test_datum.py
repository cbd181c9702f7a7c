"""The datum: its values, its store (persisted, shared with another process), the learning."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from firmware_host.datum import (
    DATUM_SOURCES, Datum, DatumError, DatumLearner, DatumStore, configured_datum, datum_from_heights,
    datum_health, source_code,
)
from firmware_host.config import default

NS = 1_000_000_000
T0 = 1_400_000_000 * NS


def test_a_datum_refuses_what_is_not_a_height_or_a_way_of_setting_it():
    d = Datum(100.0421, 5 * NS, "command", 0.002, "given")
    assert d.height_m == 100.0421 and source_code(d) == 2 and source_code(None) == 0
    for bad, match in [({"height_m": math.nan}, "outside"), ({"height_m": 12000.0}, "outside"),
                       ({"height_m": "100"}, "not a number"), ({"source": "guess"}, "not one of"),
                       ({"sigma_m": -1.0}, "sigma_m"), ({"set_utc_ns": -5}, "set_utc_ns")]:
        kw = {"height_m": 100.0, "set_utc_ns": 0, "source": "config", **bad}
        with pytest.raises(DatumError, match=match):
            Datum(**kw)
    assert [source_code(Datum(1.0, 0, s)) for s in DATUM_SOURCES] == [1, 2, 3, 4, 5]


def test_the_store_persists_and_a_restart_reads_it_back(tmp_path):
    path = tmp_path / "state" / "datum.json"
    store = DatumStore(path)
    assert store.current() is None and not path.exists()
    d = store.set(Datum(45.1234, 7 * NS, "modbus"))
    assert json.loads(path.read_text())["height_m"] == 45.1234
    again = DatumStore(path, initial=Datum(40.0, 1, "config"))
    assert again.current() == d  # the stored datum wins over the configuration's
    assert again.clear() == Datum(40.0, 1, "config") and not path.exists()
    assert DatumStore(path).current() is None


def test_a_corrupt_file_is_an_error_naming_it(tmp_path):
    path = tmp_path / "datum.json"
    path.write_text('{"height_m": 100.0, "source": "learned"}')
    with pytest.raises(DatumError, match=rf"{path}.*missing key\(s\) set_utc_ns"):
        DatumStore(path)
    path.write_text("not json")
    with pytest.raises(DatumError, match=f"{path}: cannot read the datum"):
        DatumStore(path)
    path.write_text(json.dumps({"height_m": 1e6, "set_utc_ns": 0, "source": "command"}))
    with pytest.raises(DatumError, match="outside"):
        DatumStore(path)


def test_a_change_by_another_process_is_picked_up(tmp_path):
    path = tmp_path / "datum.json"
    box = DatumStore(path)
    assert not box.reload_if_changed()
    DatumStore(path).set(Datum(100.5, 9 * NS, "command"))  # `midspan datum set` on a running box
    assert box.reload_if_changed() and box.current().height_m == 100.5
    assert not box.reload_if_changed()
    DatumStore(path).clear()
    assert box.reload_if_changed() and box.current() is None


def test_the_configuration_gives_a_datum_only_when_it_sets_one():
    assert configured_datum(default(), 0) is None
    d = configured_datum(default().with_(datum__height_m=47.25), 3 * NS)
    assert d.height_m == 47.25 and d.source == "config" and d.set_utc_ns == 3 * NS


def _fused(t0_s, t1_s, height_m, rate_hz=100.0):
    t = T0 + np.arange(int(t0_s * rate_hz), int(t1_s * rate_hz)) * int(NS / rate_hz)
    return t, np.full(len(t), height_m) + 0.004 * np.sin(2 * np.pi * 2.0 * (t - T0) / NS)


def test_learning_takes_the_mean_of_one_unbroken_rtk_fixed_spell():
    ln = DatumLearner(10.0)
    assert ln.push(*_fused(0, 5, 100.3), utc_ns=1) is None  # no fixed epoch yet: nothing learned
    for k in range(0, 60):
        ln.on_fix(T0 + k * NS // 5, k >= 25)               # RTK-fixed from 5 s on
    assert ln.push(*_fused(0, 8, 100.0), utc_ns=1) is None  # only 5..8 s counts
    assert ln.progress()["learned_s"] == pytest.approx(2.99, abs=0.02)
    ln.on_fix(T0 + 12 * NS, False)                            # a float epoch breaks the spell
    assert ln.progress()["samples"] == 0
    for k in range(61, 200):
        ln.on_fix(T0 + k * NS // 5, True)                     # fixed again from 12.2 s to 39.8 s
    assert ln.push(*_fused(8, 15, 99.0), utc_ns=1) is None    # 12.2..15 s
    d = ln.push(*_fused(15, 25, 100.0), utc_ns=123)
    assert d is not None and d.source == "learned" and d.set_utc_ns == 123
    # the mean of 12.2..25 s: 2.8 s at 99 m and 10 s at 100 m
    assert d.height_m == pytest.approx((2.8 * 99.0 + 10.0 * 100.0) / 12.8, abs=2e-3)
    assert 0.3 < d.sigma_m < 0.5 and "RTK-fixed" in d.note


def test_learning_starts_over_after_the_fixes_stop():
    ln = DatumLearner(4.0, max_fix_gap_s=1.0)
    for k in range(0, 16):
        ln.on_fix(T0 + k * NS // 5, True)      # 0..3 s
    assert ln.push(*_fused(0, 3, 100.0), utc_ns=1) is None
    for k in range(25, 60):
        ln.on_fix(T0 + k * NS // 5, True)      # an outage 3..5 s, fixed again from 5 s
    assert ln.progress()["samples"] == 0
    assert ln.push(*_fused(3, 5, 50.0), utc_ns=1) is None  # the outage's heights are not taken
    d = ln.push(*_fused(5, 11.8, 100.0), utc_ns=1)
    assert d is not None and d.height_m == pytest.approx(100.0, abs=1e-3)


def test_a_datum_from_recorded_heights_is_the_mean_of_the_last_seconds():
    t, h = _fused(0, 100, 100.0)
    h[t < T0 + 39 * NS] = 100.2  # the deck under load before the last minute
    d = datum_from_heights(t, h, 60.0, 5, what="rec.mcap")
    assert d.height_m == pytest.approx(100.0, abs=1e-4) and d.source == "command"
    assert d.sigma_m == pytest.approx(0.004 / math.sqrt(2), rel=0.05) and "rec.mcap" in d.note
    with pytest.raises(DatumError, match="spread over"):
        datum_from_heights(t, h + np.where(t > T0 + 70 * NS, 3.0, 0.0), 60.0, 5)
    with pytest.raises(DatumError, match="no finite fused height"):
        datum_from_heights(t, np.full(len(t), np.nan), 60.0, 5)


def test_health_says_why_there_is_no_datum():
    h = datum_health(None, {"learn_s": 60.0, "learned_s": 12.0, "samples": 10, "rtk_fixed": True})
    assert h["state"] == "none" and "long-period alarm is not evaluated" in h["reason"]
    assert h["learning"]["learned_s"] == 12.0
    s = datum_health(Datum(100.0, 1_797_000_000 * NS, "learned", 0.003))
    assert s["state"] == "set" and s["set_utc"].startswith("2026-") and s["sigma_m"] == 0.003


def test_a_running_box_keeps_its_datum_while_the_file_is_unreadable(tmp_path):
    from firmware_host.processor import Processor, ProcessorSettings

    path = tmp_path / "datum.json"
    store = DatumStore(path)
    store.set(Datum(100.0, 1, "command"))
    proc = Processor(ProcessorSettings(odr_hz=100.0), datum=store)
    path.write_text("{half a file")                     # another writer left it broken
    for _ in range(2):                                  # reported at every poll until mended
        proc.poll_datum()
        assert proc.devices["datum"].state == "degraded" and "cannot be read" in proc.devices["datum"].reason
        assert store.current().height_m == 100.0
    DatumStore(tmp_path / "other.json").set(Datum(101.0, 2, "command"))
    (tmp_path / "other.json").replace(path)
    proc.poll_datum()
    assert proc.devices["datum"].state == "ok" and store.current().height_m == 101.0


def test_a_box_started_on_an_unreadable_file_records_without_a_datum_and_learns_none_over_it(tmp_path):
    # the box had refused to start (exit 2: under systemd a restart loop, nothing recorded) on a
    # datum file it reports and rides out when the file breaks while it runs
    from firmware_host.processor import Processor, ProcessorSettings

    path = tmp_path / "datum.json"
    path.write_text("{half a file")
    with pytest.raises(DatumError, match="cannot read the datum"):  # `midspan datum` still refuses it
        DatumStore(path)
    store = DatumStore(path, Datum(50.0, 1, "config"), open_unreadable=True)
    assert store.current() is None and str(path) in store.unreadable  # not the configuration's either
    proc = Processor(ProcessorSettings(odr_hz=100.0, datum_learn_s=2.0), datum=store)
    for _ in range(2):
        proc.poll_datum()
        assert proc.devices["datum"].state == "degraded", proc.devices["datum"]
        assert proc.devices["datum"].reason.startswith("no datum in force, the file cannot be read")
    # an RTK-fixed spell long enough to learn from: nothing learned, so the operator's file is not
    # overwritten by a learned datum
    for k in range(100):
        proc.learner.on_fix(T0 + k * NS // 5, True)
    assert proc._datum_for(*_fused(0, 5, 100.0)) is None
    assert path.read_text() == "{half a file"
    # mended by another process: in force, the device ok
    DatumStore(tmp_path / "other.json").set(Datum(101.0, 2, "command"))
    (tmp_path / "other.json").replace(path)
    proc.poll_datum()
    assert proc.devices["datum"].state == "ok" and store.current().height_m == 101.0 and not store.unreadable
    # or cleared (`midspan datum clear`): the configuration's again
    path.write_text("{broken again")
    store = DatumStore(path, Datum(50.0, 1, "config"), open_unreadable=True)
    proc = Processor(ProcessorSettings(odr_hz=100.0), datum=store)
    proc.poll_datum()
    assert proc.devices["datum"].state == "degraded"
    path.unlink()
    proc.poll_datum()
    assert store.current().height_m == 50.0 and not store.unreadable and proc.devices["datum"].state == "ok"


def test_a_cleared_learned_datum_is_learned_anew_from_later_data():
    ln = DatumLearner(2.0)
    for k in range(0, 100):
        ln.on_fix(T0 + k * NS // 5, True)
    assert ln.push(*_fused(0, 5, 100.0), utc_ns=1) is not None
    ln.restart()
    assert ln.push(*_fused(5, 6, 100.5), utc_ns=1) is None  # one second of the new window
    assert ln.push(*_fused(6, 8, 100.5), utc_ns=1).height_m == pytest.approx(100.5, abs=1e-3)


@pytest.mark.parametrize("fields, match", [
    ({"sigma_m": "abc"}, "sigma_m"), ({"sigma_m": [1]}, "sigma_m"), ({"sigma_m": True}, "sigma_m"),
    ({"sigma_m": "0.1"}, "sigma_m"),
    ({"set_utc_ns": 10**30}, "set_utc_ns"),        # past what a time can be (int64 ns: year 2262)
    ({"set_utc_ns": True}, "set_utc_ns"),
    ({"note": {"a": 1}}, "note"), ({"note": 5}, "note"),
])
def test_a_file_with_a_wrong_value_is_an_error_naming_it_and_a_running_box_keeps_its_datum(
        tmp_path, fields, match):
    from firmware_host.processor import Processor, ProcessorSettings

    path = tmp_path / "datum.json"
    store = DatumStore(path)
    store.set(Datum(100.0, 1, "command"))
    proc = Processor(ProcessorSettings(odr_hz=100.0), datum=store)
    path.write_text(json.dumps({"height_m": 45.0, "set_utc_ns": 1, "source": "command", **fields}))
    with pytest.raises(DatumError, match=rf"{path}: .*{match}"):
        DatumStore(path)
    proc.poll_datum()
    assert proc.devices["datum"].state == "degraded" and store.current().height_m == 100.0


def test_a_deeply_nested_file_is_an_error_naming_it(tmp_path):
    path = tmp_path / "datum.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(DatumError, match=f"{path}: cannot read the datum"):
        DatumStore(path)
