"""Payload builders of the per-sample topics: the JSON they carry is exactly
what the encoder writes for the same dict, for every kind of value."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from firmware_host import schemas

AWKWARD = [0.0, -0.0, 1.0, -1.5, 45.123456789, 1e-7, -3.3e-5, 1e-4, 123456789.123456789, 1e17,
           0.1 + 0.2, 5e-324, 1.7976931348623157e308, math.nan, math.inf, -math.inf, None,
           np.float64(0.37000123), np.float32(1.25), 7, np.int64(-3)]


def _reference(payload: dict) -> bytes:
    return schemas.encode(dict(payload))  # a plain dict: the encoder, no cached JSON


def _values(rng, n):
    return [AWKWARD[i] for i in rng.integers(0, len(AWKWARD), n)]


@pytest.mark.parametrize("seed", range(40))
def test_fusion_state_json_is_the_encoders(seed):
    rng = np.random.default_rng(seed)
    t = int(rng.integers(0, 2**62))
    extra = {}
    if seed % 3:
        extra["long_period_m"] = _values(rng, 1)[0]
    if seed % 5 == 0:
        extra["lag_s"] = 0.5
        extra["note"] = "text"
    if seed % 7 == 0:
        extra["h\u00f6he_\"q"] = 1.0  # a key the encoder escapes
    p = schemas.fusion_state(t, *_values(rng, 6), **extra)
    assert schemas.encode(p) == _reference(p)
    json.loads(schemas.encode(p))


@pytest.mark.parametrize("seed", range(20))
def test_sim_truth_json_is_the_encoders(seed):
    rng = np.random.default_rng(100 + seed)
    extra = {"dynamic_m": _values(rng, 1)[0]} if seed % 2 else {}
    p = schemas.sim_truth(int(rng.integers(0, 2**62)), _values(rng, 1)[0], **extra)
    assert schemas.encode(p) == _reference(p)


def test_values_are_rounded_as_documented():
    p = schemas.fusion_state(5, 45.1234567891, math.nan, 1e-9, 0.12345678, 0.123456789, 1.0000000004)
    assert p == {"t_gps_ns": 5, "height_m": 45.123457, "sigma_m": None, "dynamic_m": 0.0,
                 "vel_mps": 0.1234568, "bias_mps2": 0.12345679, "scale": 1.0}
    assert json.loads(schemas.encode(p)) == p


@pytest.mark.parametrize("change", [
    lambda p: p.__setitem__("height_m", 2.0), lambda p: p.update(extra=1),
    lambda p: p.pop("scale"), lambda p: p.setdefault("new", 3), lambda p: p.__delitem__("vel_mps"),
    lambda p: p.popitem(), lambda p: p.__ior__({"x": 1}), lambda p: p.clear()])
def test_a_changed_payload_is_encoded_as_changed(change):
    p = schemas.fusion_state(10, 1.0, 0.003, 0.0, 0.0, 0.0, 1.0)
    change(p)
    assert schemas.encode(p) == _reference(p)
    assert json.loads(schemas.encode(p)) == dict(p)
