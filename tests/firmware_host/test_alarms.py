"""Alarm hysteresis, mode-shift metric, threshold ranges and their persistence."""
from __future__ import annotations

import json
import math

import pytest

from firmware_host.alarms import (
    THRESHOLD_SPECS, AlarmEvaluator, AlarmState, AlarmThresholds, ThresholdError, ThresholdStore,
    check_threshold, hysteresis, nearest_mode_shift_pct,
)


def test_hysteresis_sets_above_holds_in_band_clears_below():
    limit, h = 1.0, 0.2
    assert hysteresis(False, 1.01, limit, h) is True
    assert hysteresis(False, 1.0, limit, h) is False      # equal is not above
    assert hysteresis(True, 0.9, limit, h) is True        # inside the band: hold
    assert hysteresis(False, 0.9, limit, h) is False
    assert hysteresis(True, 0.81, limit, h) is True
    assert hysteresis(True, 0.79, limit, h) is False
    assert hysteresis(True, math.nan, limit, h) is True   # no data: hold
    assert hysteresis(False, math.inf, limit, h) is False


def test_dynamic_alarm_sequence_reports_transitions_only():
    ev = AlarmEvaluator(AlarmThresholds(dynamic_limit_m=0.05, hysteresis_frac=0.2))
    peaks = [0.01, 0.049, 0.051, 0.045, 0.041, 0.039, 0.06]
    states = [ev.evaluate(peak_m=p, long_period_deflection_m=0.0) for p in peaks]
    assert [s.dynamic for s in states] == [False, False, True, True, True, False, True]
    assert [s.changed for s in states] == [(), (), ("dynamic",), (), (), ("dynamic",), ("dynamic",)]
    assert states[2].any and states[2].bits == 0b001
    assert states[3].dynamic_peak_m == pytest.approx(0.045)


def test_long_period_alarm_uses_absolute_value():
    ev = AlarmEvaluator(AlarmThresholds(long_period_limit_m=0.1))
    s = ev.evaluate(peak_m=0.0, long_period_deflection_m=-0.15)
    assert s.long_period and s.bits == 0b010 and s.long_period_abs_m == pytest.approx(0.15)


def test_nearest_mode_is_compared_with_the_baseline():
    f, shift = nearest_mode_shift_pct([5.3, 1.9, math.nan, 0.0], baseline_hz=2.0)
    assert f == 1.9 and shift == pytest.approx(5.0)
    assert all(math.isnan(x) for x in nearest_mode_shift_pct([], 2.0))
    assert all(math.isnan(x) for x in nearest_mode_shift_pct([math.nan, -1.0], 2.0))


def test_frequency_shift_alarm_and_missing_modes_hold_state():
    ev = AlarmEvaluator(AlarmThresholds(freq_baseline_hz=2.0, freq_shift_limit_pct=5.0, hysteresis_frac=0.2))
    assert not ev.evaluate(peak_m=0, long_period_deflection_m=0, mode_freqs_hz=[2.08, 6.0]).freq_shift  # 4 %
    s = ev.evaluate(peak_m=0, long_period_deflection_m=0, mode_freqs_hz=[6.0, 1.85])                   # 7.5 %
    assert s.freq_shift and s.mode_freq_hz == 1.85 and s.bits == 0b100
    assert ev.evaluate(peak_m=0, long_period_deflection_m=0, mode_freqs_hz=[]).freq_shift              # no mode: hold
    assert ev.evaluate(peak_m=0, long_period_deflection_m=0, mode_freqs_hz=[1.91]).freq_shift          # 4.5 %: in band
    assert not ev.evaluate(peak_m=0, long_period_deflection_m=0, mode_freqs_hz=[1.93]).freq_shift      # 3.5 % < 4 %: clear


def test_evaluator_rereads_thresholds_from_the_store(tmp_path):
    store = ThresholdStore(tmp_path / "th.json")
    ev = AlarmEvaluator(store)
    assert not ev.evaluate(peak_m=0.03, long_period_deflection_m=0).dynamic
    store.update({"dynamic_limit_m": 0.02})
    assert ev.evaluate(peak_m=0.03, long_period_deflection_m=0).dynamic


@pytest.mark.parametrize("name,value,needle", [
    ("dynamic_limit_m", 0.0, "outside"), ("dynamic_limit_m", 6.0, "outside"),
    ("hysteresis_frac", math.nan, "outside"), ("freq_baseline_hz", "2", "not a number"),
    ("freq_baseline_hz", True, "not a number"), ("colour", 1.0, "unknown alarm threshold"),
])
def test_threshold_errors_name_key_and_range(name, value, needle):
    with pytest.raises(ThresholdError, match=needle) as err:
        check_threshold(name, value)
    assert name in str(err.value)


def test_every_default_is_inside_its_range():
    for spec in THRESHOLD_SPECS:
        assert spec.minimum <= spec.default <= spec.maximum
        assert check_threshold(spec.name, spec.minimum) == spec.minimum
        assert check_threshold(spec.name, spec.maximum) == spec.maximum


def test_store_persists_atomically_and_reloads(tmp_path):
    path = tmp_path / "state" / "thresholds.json"
    store = ThresholdStore(path, initial={"dynamic_limit_m": 0.07})
    assert not path.exists()                                   # nothing written until a change
    store.update({"long_period_limit_m": 0.25, "hysteresis_frac": 0.1})
    assert json.loads(path.read_text())["long_period_limit_m"] == 0.25
    assert [p.name for p in path.parent.iterdir()] == ["thresholds.json"]   # no temp file left
    again = ThresholdStore(path, initial={"dynamic_limit_m": 0.5})
    assert again.current() == AlarmThresholds(dynamic_limit_m=0.07, long_period_limit_m=0.25, hysteresis_frac=0.1)


def test_rejected_update_changes_nothing(tmp_path):
    path = tmp_path / "th.json"
    store = ThresholdStore(path)
    store.update({"dynamic_limit_m": 0.2})
    before = path.read_bytes()
    with pytest.raises(ThresholdError):
        store.update({"long_period_limit_m": 0.3, "dynamic_limit_m": 99.0})
    assert path.read_bytes() == before
    assert store.current().long_period_limit_m == AlarmThresholds().long_period_limit_m


@pytest.mark.parametrize("content,needle", [
    ("{not json", "cannot read"), ("[1, 2]", "JSON object"), ('{"dynamic_limit_m": 50}', "outside"),
    ("[" * 100_000 + "]" * 100_000, "cannot read"),  # nested past what the JSON parser recurses
])
def test_corrupt_threshold_file_is_an_error_naming_the_file(tmp_path, content, needle):
    path = tmp_path / "th.json"
    path.write_text(content)
    with pytest.raises(ThresholdError, match=needle) as err:
        ThresholdStore(path)
    assert str(path) in str(err.value)


def test_health_dict_is_strict_json():
    th = AlarmThresholds()
    s = AlarmEvaluator(th).evaluate(peak_m=0.2, long_period_deflection_m=math.nan, mode_freqs_hz=[])
    h = s.to_health(th)
    text = json.dumps(h, allow_nan=False)
    assert h["dynamic"]["active"] and h["any"] and h["changed"] == ["dynamic"]
    assert h["long_period"]["abs_m"] is None and h["dynamic"]["limit_m"] == th.dynamic_limit_m
    assert json.loads(text)["freq_shift"]["shift_pct"] is None
    assert AlarmState().to_health()["any"] is False
