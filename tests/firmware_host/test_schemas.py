"""Payload builders of the per-sample topics (``/fusion/state``, ``/sim/truth``):
one run of samples as equal-length arrays, rounded to the steps sample_schemas
states, NaN as null, readable back row by row."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from firmware_host import sample_schemas, schemas
from firmware_host.mcap_read import rows


def _step(x, k):
    """x to the nearest multiple of 2**-k (what the builders do)."""
    return round(x * 2**k) / 2**k


def test_values_are_rounded_as_documented():
    # each float to the power-of-two step of its line in sample_schemas.STREAMS (the one
    # home of these resolutions; they were decimals while the streams were JSON)
    p = schemas.fusion_state(5, 45.1234567891, math.nan, 1e-9, 0.12345678, 0.123456789, 1.0000000004)
    # sigma_m, bias_mps2 and scale are slow states: one value per message (storage2)
    assert p == {"t_gps_ns": [5], "height_m": [_step(45.1234567891, 17)], "sigma_m": None,
                 "dynamic_m": [0.0], "vel_mps": [_step(0.12345678, 17)],
                 "bias_mps2": _step(0.123456789, 20), "scale": 1.0000000004}
    assert abs(p["height_m"][0] - 45.1234567891) <= 2**-18  # 3.8 um at most
    assert p["scale"] == 1.0000000004  # no step: float32's own on disk
    steps = sample_schemas.steps_per_unit("/fusion/state")
    assert steps["height_m"] == 2**17 and "scale" not in steps
    assert json.loads(schemas.encode(p)) == p


def test_a_run_of_samples_is_equal_length_arrays():
    t = 1_400_000_000 * 10**9 + np.arange(5) * 10**7
    h = 51.0 + np.array([1e-3, 2e-3, math.inf, 4e-3, -math.nan])
    p = schemas.fusion_state(t, h, 0.003, np.zeros(5), np.arange(5) * 0.1, 1e-3, 1.0 + np.zeros(5),
                             long_period_m=np.full(5, 0.0123456789), lag_s=1.95, note="text")
    assert p["t_gps_ns"] == t.tolist() and all(type(v) is int for v in p["t_gps_ns"])
    assert p["height_m"] == [_step(51.001, 17), _step(51.002, 17), None, _step(51.004, 17), None]
    assert p["sigma_m"] == _step(0.003, 20)  # a slow state: one value per message
    assert p["long_period_m"] == [_step(0.0123456789, 17)] * 5  # an extra field: its line's step
    assert p["lag_s"] == [1.95] * 5 and p["note"] == "text"
    back = json.loads(schemas.encode(p))
    assert back == p
    r = rows(back)
    assert len(r) == 5 and r[2]["height_m"] is None and r[4]["vel_mps"] == pytest.approx(0.4, abs=2**-18)
    assert r[3] == {"t_gps_ns": int(t[3]), "height_m": _step(51.004, 17), "sigma_m": _step(0.003, 20),
                    "dynamic_m": 0.0, "vel_mps": _step(0.3, 17), "bias_mps2": _step(1e-3, 20),
                    "scale": 1.0, "long_period_m": _step(0.0123456789, 17),
                    "lag_s": 1.95, "note": "text"}  # a field not in the table is kept as given


def test_the_slow_states_are_the_runs_last_sample_once_per_message():
    # sigma_m, bias_mps2 and scale: the value at t_gps_ns[-1], the one Modbus serves (storage2);
    # rows() repeats it on every sample of its message
    t = np.arange(4) * 10**7
    sigma = np.array([0.004, 0.0041, 0.0042, 0.0043])
    p = schemas.fusion_state(t, np.zeros(4), sigma, np.zeros(4), np.zeros(4), [1e-3, 2e-3, 3e-3, math.nan],
                             1.0 + np.array([0.0, 0.0, 0.0, 1e-4]))
    assert p["sigma_m"] == _step(0.0043, 20) and p["bias_mps2"] is None and p["scale"] == 1.0001
    assert [r["sigma_m"] for r in rows(p)] == [_step(0.0043, 20)] * 4
    with pytest.raises(ValueError, match="sigma_m: 3 values for 4 sample times"):
        schemas.fusion_state(t, np.zeros(4), sigma[:3], np.zeros(4), np.zeros(4), 0.0, 1.0)


def test_sim_truth_is_a_run_too():
    p = schemas.sim_truth([10, 20, 30], [1.00000049, 2.0, 3.0], dynamic_m=[0.1, 0.2, 0.3])
    assert p == {"t_gps_ns": [10, 20, 30], "height_m": [1.0, 2.0, 3.0],
                 "dynamic_m": [_step(0.1, 17), _step(0.2, 17), _step(0.3, 17)]}
    assert [r["t_gps_ns"] for r in rows(p)] == [10, 20, 30]


def test_lengths_that_disagree_are_refused():
    with pytest.raises(ValueError, match=r"height_m: 2 values for 3 sample times"):
        schemas.fusion_state([1, 2, 3], [1.0, 2.0], 0.0, 0.0, 0.0, 0.0, 1.0)
    with pytest.raises(ValueError, match=r"dynamic_m: 4 values for 3 sample times"):
        schemas.sim_truth([1, 2, 3], 0.0, dynamic_m=np.zeros(4))


def test_rows_of_a_scalar_payload_is_the_payload():
    d = {"t_gps_ns": 5, "state": "ok"}
    assert rows(d) == [d]


class _Kind(__import__("enum").Enum):
    A = "a"


@pytest.mark.parametrize("value, expected", [
    (1.5, 1.5), (math.nan, None), (-math.inf, None), (9e-05, 9e-05), (5e-324, 5e-324),
    (1.7976931348623157e308, 1.7976931348623157e308), (-0.0, -0.0), (2**63 - 1, 2**63 - 1),
    (2**70, 2**70),  # past 64 bits: the standard path
    (np.float64(0.37), 0.37), (np.float32(1.25), 1.25), (np.int64(-3), -3), (np.bool_(True), True),
    (np.array([1.0, math.nan, 2.5]), [1.0, None, 2.5]), (np.array([[1, 2], [3, 4]]), [[1, 2], [3, 4]]),
    (b"\x00\xb5b", "ALVi"),  # bytes as base64 (the standard path)
    (_Kind.A, "a"), ({"n": {"x": [math.inf, 1]}}, {"n": {"x": [None, 1]}}), (None, None), ("t\u00e9", "t\u00e9"),
])
def test_encode_writes_plain_json_of_every_kind_of_value(value, expected):
    out = schemas.encode({"v": value})
    assert json.loads(out) == {"v": expected}
    assert b" " not in out.replace(b"t\xc3\xa9", b"")  # compact


def test_encode_non_string_keys_take_the_standard_path():
    assert json.loads(schemas.encode({1: 2.0, "k": {3: None}})) == {"1": 2.0, "k": {"3": None}}


def test_run_payloads_are_what_as_run_makes_of_them():
    """The builders mark a payload RunPayload when sample_schemas.as_run would give it back
    unchanged (the recorder then skips as_run): held for every builder of a sample stream,
    with NaN, whole-LSB and non-whole accelerations, a datum and clipped samples."""
    t = np.arange(5, dtype=np.int64) * 8_000_000 + 10**18
    h = np.array([100.0, 100.1, math.nan, 100.3, 100.4])
    d = np.array([0.001, -0.002, 0.0, 0.003, math.inf])
    lp = h - d
    built = [
        ("/fusion/state", schemas.fusion_state(t, h, np.full(5, 0.01), d, np.zeros(5), np.zeros(5), np.ones(5),
                                               long_period_m=lp, long_period_deflection_m=lp - 99.0)),
        ("/fusion/state", schemas.fusion_state(t, h, 0.01, d, 0.0, 0.0, 1.0)),
        ("/imu/accel", schemas.imu_accel(t, np.arange(15.0).reshape(5, 3) * schemas.ACCEL_LSB_MPS2,
                                         clipped=np.array([0, 1, 0, 0, 1], bool))),
        ("/imu/accel", schemas.imu_accel(t, np.full((5, 3), 0.1234567))),
        ("/sim/truth", schemas.sim_truth(t, h)),
    ]
    for topic, p in built:
        assert type(p) is schemas.RunPayload, topic
        assert sample_schemas.as_run(topic, p) == p, topic
    # a field kept as given (None, a string, a flag) may be a per-sample one: then not marked
    assert type(schemas.sim_truth(t, h, note=None)) is dict


def _signed(d: dict) -> dict:
    """A payload with each float paired with its sign (-0.0 and 0.0 differ on disk)."""
    def one(x):
        return (x, math.copysign(1.0, x)) if isinstance(x, float) else x
    return {k: [one(x) for x in v] if isinstance(v, list) else one(v) for k, v in d.items()}


def test_short_runs_are_rounded_on_python_floats_as_numpy_rounds_them(monkeypatch):
    """A short run's fields are rounded, and the datum and the complementary split tested, on
    Python floats; a long one with numpy; the processor's run (float64 arrays) in one compiled
    loop (payload_kernels). The three paths must give the same payload, its keys in the same
    order, sign of zero included, on halfway values, NaN, infinities and products past float
    range."""
    rng = np.random.default_rng(7)
    special = [0.0, -0.0, -1e-9, 1e-9, math.nan, math.inf, -math.inf, 1e305, -3.0e-6, 2.0 ** 60]
    for _ in range(300):
        n = int(rng.integers(1, 30))
        cols = [rng.normal(0, 1e-3, n), rng.normal(100, 1, n), (rng.integers(-5, 5, n) + 0.5) / 2 ** 17,
                rng.choice(special, n), rng.normal(0, 1e-3, n), rng.normal(1, 1e-3, n)]
        rng.shuffle(cols[:4])
        h, d = rng.normal(100, 1, n), rng.normal(0, 1e-3, n)
        lp = h - d + rng.choice([0.0, 0.0, 1e-10, 3e-9], n)
        datum = float(rng.choice([math.nan, 99.5]))
        args = (np.arange(n, dtype=np.int64) + 10 ** 18, cols[0], cols[4], cols[1], cols[2], cols[5], cols[3])
        extra = {"long_period_m": lp, "long_period_deflection_m": lp - datum + rng.choice([0.0, 0.0, 3e-9], n)}
        got = []
        for limit in (10 ** 9, -1):  # every run short, then every run long
            monkeypatch.setattr(schemas, "_PY_ROUND_MAX", limit)
            generic = (args[0].tolist(), *args[1:])  # (times as a list: not the processor's run)
            assert schemas._fusion_state_run(*generic, extra) is None
            got.append((_signed(dict(schemas.fusion_state(*generic, **extra))), schemas._complementary(h, d, lp),
                        schemas._datum_of(extra)))
        compiled = schemas._fusion_state_run(*args, extra)
        assert compiled is not None and type(compiled) is schemas.RunPayload
        got.append((_signed(dict(compiled)), schemas._complementary(h, d, lp), schemas._datum_of(extra)))
        assert repr(got[0]) == repr(got[1]) == repr(got[2])


def test_whole_lsbs_are_found_as_numpy_finds_them():
    """/imu/accel's test for whole LSBs, compiled (payload_kernels), against its numpy form:
    whole counts, counts off by more or less than 1e-6, NaN, infinities, 2**31 counts."""
    def numpy_form(a):
        if not a.size or not np.isfinite(a).all():
            return None
        q = a / schemas.ACCEL_LSB_MPS2
        r = np.rint(q)
        return r.astype(np.int64) if np.abs(q - r).max() <= 1e-6 and np.abs(r).max() < 2 ** 31 else None
    rng = np.random.default_rng(3)
    off = [0.0, 0.0, 0.0, 5e-7, 2e-6, 0.5, math.nan, math.inf]
    for _ in range(300):
        n = int(rng.integers(1, 20))
        counts = rng.integers(-2 ** 31 + 1, 2 ** 31, (n, 3)) if rng.random() < 0.1 else rng.integers(-300_000, 300_000, (n, 3))
        q = counts + (rng.choice(off, (n, 3)) if rng.random() < 0.5 else 0.0)
        a = q * schemas.ACCEL_LSB_MPS2
        want = numpy_form(a)
        t = np.arange(n, dtype=np.int64) + 10 ** 18
        p = schemas.imu_accel(t, a)
        if want is None:
            assert "accel_x_lsb" not in p and "accel_x_mps2" in p
        else:
            assert [p["accel_x_lsb"], p["accel_y_lsb"], p["accel_z_lsb"]] == want.T.tolist()
            assert all(type(x) is int for x in p["accel_z_lsb"])


def _bits(x) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    return np.where(np.isnan(x), 0x7FF8000000000000, x.view(np.int64))  # every NaN alike


@pytest.mark.parametrize("digits", [3, 6, 10])
def test_round_decimal_is_pythons_round_bit_for_bit(digits):
    rng = np.random.default_rng(digits)
    x = np.concatenate([rng.uniform(-500, 500, 20000), rng.uniform(-1, 1, 20000), rng.normal(0, 1e-4, 5000)])
    # the hard cases: a half of the last digit kept, and its neighbours a bit or two away
    half = (np.floor(x * 10**digits) + 0.5) / 10**digits
    near = [half, np.nextafter(half, np.inf), np.nextafter(half, -np.inf),
            np.nextafter(np.nextafter(half, np.inf), np.inf)]
    x = np.concatenate([x, *near, [0.0, -0.0, 2.5, 0.5, -1.5, 1e300, -3e17, np.nan, np.inf, -np.inf]])
    want = [round(v, digits) if math.isfinite(v) else math.nan for v in x.tolist()]
    assert (_bits(schemas.round_decimal(x, digits)) == _bits(want)).all()
    assert np.isnan(schemas.round_decimal([None, 1.0], digits)[0])


def test_fix_columns_are_each_fixs_payload():
    from drivers.types import FixType, GnssFix

    rng = np.random.default_rng(7)
    fixes = []
    for k in range(200):
        ft = list(FixType)[k % len(FixType)]
        fixes.append(GnssFix(
            t_gps_ns=1_418_000_000_000_000_000 + k * 10**8, t_mono_ns=k * 10**6, fix_type=ft,
            height_m=float(rng.uniform(40, 60)) if k != 3 else math.nan,
            sigma_v_m=None if k % 7 == 0 else float(rng.uniform(0.005, 2)),
            height_msl_m=float(rng.uniform(0, 10)), lat_deg=float(rng.uniform(-90, 90)),
            lon_deg=None if k == 5 else float(rng.uniform(-180, 180)), sigma_h_m=math.inf if k == 9 else 0.01,
            num_sats=None if k == 11 else 12 + k % 9, correction_age_s=None if k % 3 else 1.0 + k / 7,
            source="NAV-PVT+NAV-HPPOSLLH" if k % 5 else "GGA+GST"))
    cols = schemas.gnss_fix_columns(fixes)
    for i, f in enumerate(fixes):
        want = sample_schemas.as_run("/gnss/fix", schemas.gnss_fix(f))  # what the recorder keeps of one
        assert set(cols) == set(want)
        for k, v in want.items():
            got = cols[k][i]
            if isinstance(v, list):
                (v,) = v
                assert _bits(got) == _bits(v) if isinstance(v, float) else got == v, (i, k)
            else:
                assert got == v, (i, k)
    with pytest.raises(ValueError, match="fix_type 'bogus'"):
        schemas.gnss_fix_columns([GnssFix(1, 1, "bogus", 1.0)])
