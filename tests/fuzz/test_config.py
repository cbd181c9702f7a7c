"""Fuzzing the configuration loader (firmware_host/config.py ``loads``): any
text gives a Config or a ConfigError whose message names the source, never
another exception."""
from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from firmware_host.config import KEYS
from tests.fuzz.seeds import config_seeds
from tests.fuzz.strategies import ci, mutated
from tests.fuzz.targets import check_config_text, toml_value

MUTATED_TEXT = mutated([s.encode() for s in config_seeds() if s], max_ops=10).map(
    lambda b: b.decode("utf-8", "replace"))

SCALARS = (st.integers(-(1 << 70), 1 << 70) | st.floats(allow_nan=True, allow_infinity=True)
           | st.booleans() | st.text(max_size=20) | st.sampled_from(["", "0x1d", "adxl355", "E", "ABCD", "-1"]))
VALUES = st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=4)
                      | st.dictionaries(st.text(max_size=8), inner, max_size=3), max_leaves=8)


def key_values(key):
    """The key's default, its edges and choices, and anything else."""
    near = [key.default]
    for lim in (key.min, key.max):
        if lim is not None:
            near += [lim, lim - 1, lim + 1, lim * 1.0000001, -lim, int(lim) if lim == int(lim) else lim]
    if key.choices:
        near += list(key.choices)
    return st.sampled_from(near) | VALUES


@st.composite
def generated_toml(draw) -> str:
    keys = draw(st.lists(st.sampled_from(KEYS), max_size=12, unique_by=lambda k: k.name))
    # TOML literals that have no plain Python counterpart (datetimes, hex, huge exponents)
    raw = st.sampled_from(["1979-05-27T07:32:00Z", "07:32:00", "1979-05-27", "1979-05-27T07:32:00",
                           "0x1D", "0o17", "0b101", "1_000", "+inf", "-0.0", "1e999", "[[1, 2], [3]]",
                           "{}", "[]", '"""multi\nline"""', "'literal\\'"])
    lines = [f"{k.name} = {draw(raw) if draw(st.integers(0, 5)) == 0 else toml_value(draw(key_values(k)))}"
             for k in keys]
    if draw(st.booleans()):  # an unknown key or section, maybe a near-miss spelling
        name = draw(st.sampled_from(["accel.odr", "acel.odr_hz", "modbus.tcp.prot", "x", "gnss.ntrip.pasword"]))
        lines.append(f"{name} = {toml_value(draw(SCALARS))}")
    return "\n".join(draw(st.permutations(lines)))


@ci(200)
@given(generated_toml())
def test_generated_configurations(text):
    check_config_text(text)


@ci(150)
@given(MUTATED_TEXT)
def test_mutated_example_configuration(text):
    check_config_text(text)


@ci(60)
@given(st.text(max_size=200))
def test_arbitrary_text(text):
    check_config_text(text)
