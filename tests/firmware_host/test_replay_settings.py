"""A recording's configuration metadata, read back for replay: a damaged value is one clear
ConfigError naming the key, never a JSON traceback; with a configuration given, its value stands
in for a damaged one, said."""
from __future__ import annotations

import json

import pytest

from firmware_host.cli.replay import recorded_flush, settings_from_metadata
from firmware_host.errors import ConfigError


def test_a_recorded_configuration_reads_back():
    s = settings_from_metadata({"config": {"accel.odr_hz": json.dumps(125.0)}})
    assert s.odr_hz == 125.0


def test_an_unreadable_recorded_value_names_its_key():
    with pytest.raises(ConfigError, match=r"'accel.range_g'.*--config FILE"):
        settings_from_metadata({"config": {"accel.odr_hz": "125.0", "accel.range_g": "{not json"}})


# --- the one reader (firmware_host.recorded_config) and what stands in for a damaged value

def test_the_reader_takes_the_flat_form_then_the_short_one_and_none_when_absent():
    from firmware_host.recorded_config import NUMBER, TEXT, recorded

    flat = {"config": {"accel.part": json.dumps("adxl345"), "accel.range_g": json.dumps(16)}}
    assert recorded(flat, "accel.part", TEXT) == "adxl345"
    assert recorded(flat, "accel.range_g", NUMBER) == 16.0
    assert recorded(flat, "accel.odr_hz", NUMBER) is None
    short = {"config": {"part": "adxl355", "odr_hz": "125", "range_g": "4"}}
    assert recorded(short, "accel.part", TEXT) == "adxl355"
    assert recorded(short, "accel.odr_hz", NUMBER) == 125.0 and recorded(short, "accel.range_g", NUMBER) == 4.0
    assert recorded({}, "box.id", TEXT) is None


@pytest.mark.parametrize("cfg, key, kind, needle", [
    ({"accel.part": "adxl3"}, "accel.part", "TEXT", "not a JSON value"),
    ({"accel.part": "355"}, "accel.part", "TEXT", "text, not int"),
    ({"accel.range_g": '"two"'}, "accel.range_g", "NUMBER", "a number, not str"),
    ({"accel.odr_hz": "true"}, "accel.odr_hz", "NUMBER", "a number, not bool"),
    ({"odr_hz": "fast"}, "accel.odr_hz", "NUMBER", "not a number"),
])
def test_a_damaged_value_is_refused_naming_the_key_and_its_text(cfg, key, kind, needle):
    from firmware_host import recorded_config as rc

    with pytest.raises(rc.DamagedRecord, match=needle) as info:
        rc.recorded({"config": cfg}, key, getattr(rc, kind))
    text = str(info.value)
    assert next(iter(cfg)) in text and repr(next(iter(cfg.values()))) in text, text


def test_a_damaged_part_with_no_configuration_is_refused_and_with_one_the_configurations_is_used_and_said():
    from firmware_host.processor import ProcessorSettings
    from firmware_host.reprocess.run import _scale, hold_to_recording

    meta = {"config": {"part": "adxl3{", "odr_hz": "100", "range_g": "16"}}
    with pytest.raises(ConfigError, match=r"'part'.*--config FILE"):
        settings_from_metadata(meta)
    mine = ProcessorSettings(odr_hz=100.0, part="adxl345")
    said = hold_to_recording(mine, {"config": {"accel.part": "adxl3{", "accel.odr_hz": "100"}})
    assert len(said) == 1 and "unreadable 'accel.part'" in said[0] and "'adxl345' is used" in said[0], said
    assert mine.part == "adxl345"
    # a recorded range the part does not have is refused, not scaled by a guess
    with pytest.raises(ConfigError, match="range 3 g is not one of the adxl355's"):
        _scale({"config": {"accel.range_g": "3"}}, ProcessorSettings(odr_hz=125.0))
    with pytest.raises(ConfigError, match="part 'adxl999' is not one the drivers read"):
        _scale({}, ProcessorSettings(odr_hz=125.0, part="adxl999"))


def test_the_recorded_range_holds_the_clipping_test_and_a_damaged_one_gives_way_to_the_configurations():
    from firmware_host.processor import ProcessorSettings
    from firmware_host.reprocess.run import _scale, hold_to_recording
    from fusion.config import FusionConfig
    from fusion.model import G0_MPS2

    mine = ProcessorSettings(odr_hz=125.0, fusion=FusionConfig(accel_range_mps2=8 * G0_MPS2))
    said = hold_to_recording(mine, {"config": {"accel.range_g": "2"}})
    assert said == ["the configuration's accel.range_g 8.0 is not the recording's 2.0: the recording's is used "
                    "(its samples were read so)"]
    assert mine.fusion.accel_range_mps2 == pytest.approx(2 * G0_MPS2)
    damaged = {"config": {"accel.range_g": "2g"}}
    mine = ProcessorSettings(odr_hz=125.0, fusion=FusionConfig(accel_range_mps2=4 * G0_MPS2))
    assert "'accel.range_g'" in hold_to_recording(mine, damaged)[0]
    assert _scale(damaged, mine) == pytest.approx(G0_MPS2 / 128_000)  # the configuration's 4 g
    with pytest.raises(ConfigError, match="unreadable 'accel.range_g'"):
        _scale(damaged, ProcessorSettings(odr_hz=125.0))  # nothing to stand in


def test_a_damaged_box_id_or_leap_second_gives_way_and_is_said(monkeypatch):
    from firmware_host.fleet import tables

    monkeypatch.setattr(tables, "read_metadata", lambda path: {
        "config": {"box.id": '"north'}, "midspan": {"leap_s": "eighteen"}})
    info = tables.recording_info("x.mcap", fallback_box="north-folder")
    assert info.box_id == "north-folder" and info.leap_s == 18
    assert len(info.warnings) == 2 and "unreadable 'box.id'" in info.warnings[0], info.warnings
    assert "'north-folder'" in info.warnings[0] and "'eighteen'" in info.warnings[1]
    monkeypatch.setattr(tables, "read_metadata", lambda path: {"config": {"box.id": json.dumps("south")}})
    assert tables.recording_info("x.mcap", "folder") == tables.RecordingInfo("south", 18, ())


def test_the_replay_is_chunked_at_the_recorded_flush_period():
    assert recorded_flush({"midspan": {"flush_s": "2.0"}}) == {"flush_s": 2.0}
    # a recording that does not say (or says nonsense): the recorder's own default
    for meta in ({}, {"midspan": {}}, {"midspan": {"flush_s": "soon"}}, {"midspan": {"flush_s": "0"}},
                 {"midspan": {"flush_s": "nan"}}, {"midspan": {"flush_s": "inf"}}):
        assert recorded_flush(meta) == {}, meta


def test_the_recorders_own_record_is_read_by_the_same_reader():
    from firmware_host.cli.replay import recorded_flush
    from firmware_host.recorded_config import INTEGER, DamagedRecord, recorded_own

    own = {"midspan": {"leap_s": "18", "flush_s": "2.0"}}
    assert recorded_own(own, "leap_s", INTEGER) == 18 and recorded_own(own, "flush_s") == 2.0
    assert recorded_own({}, "leap_s", INTEGER) is None
    with pytest.raises(DamagedRecord, match=r"recorder's own metadata has an unreadable 'midspan.leap_s' \('18.5'"):
        recorded_own({"midspan": {"leap_s": "18.5"}}, "leap_s", INTEGER)
    assert recorded_flush({"midspan": {"flush_s": "two"}}) == {}  # the recorder's default


@pytest.mark.parametrize("text", ["inf", "-inf", "1e999", "nan"])
def test_a_recorded_value_that_is_not_finite_is_damaged_naming_its_key(text, monkeypatch):
    # an infinite leap second count had escaped as int()'s OverflowError, a NaN rate held a replay to it
    from firmware_host.fleet import tables
    from firmware_host.recorded_config import INTEGER, NUMBER, DamagedRecord, recorded, recorded_own

    with pytest.raises(DamagedRecord, match=r"'midspan.leap_s'.*not a finite number"):
        recorded_own({"midspan": {"leap_s": text}}, "leap_s", INTEGER)
    as_json = {"inf": "Infinity", "-inf": "-Infinity", "nan": "NaN"}.get(text, text)
    with pytest.raises(DamagedRecord, match=r"'accel.odr_hz'.*not a finite number"):
        recorded({"config": {"accel.odr_hz": as_json}}, "accel.odr_hz", NUMBER)
    with pytest.raises(DamagedRecord, match=r"'range_g'.*not a finite number"):
        recorded({"config": {"range_g": text}}, "accel.range_g", NUMBER)
    monkeypatch.setattr(tables, "read_metadata", lambda path: {"midspan": {"leap_s": text}})
    info = tables.recording_info("x.mcap", "north")
    assert info.leap_s == tables.DEFAULT_LEAP_S and "'midspan.leap_s'" in info.warnings[0], info


def test_the_older_short_keys_are_read_by_the_one_reader_each_named_when_damaged():
    s = settings_from_metadata({"config": {"odr_hz": "100", "part": "adxl345", "merge_delay_s": "0.25",
                                           "leap_s": "17", "i2c_clock_hz": "1e5", "fusion_profile": "crossbow-imu400cc"}})
    assert (s.odr_hz, s.part, s.merge_delay_s, s.leap_s, s.i2c_clock_hz) == (100.0, "adxl345", 0.25, 17, 1e5)
    for key, bad in (("merge_delay_s", "soon"), ("leap_s", "17.5"), ("i2c_clock_hz", "fast")):
        with pytest.raises(ConfigError, match=rf"unreadable '{key}'.*--config FILE"):
            settings_from_metadata({"config": {"odr_hz": "100", key: bad}})
    with pytest.raises(ConfigError, match=r"fusion profile 'nope' is not one of .*--config FILE"):
        settings_from_metadata({"config": {"odr_hz": "100", "fusion_profile": "nope"}})
