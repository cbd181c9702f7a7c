"""Fuzzing the accelerometer FIFO decoders (drivers/accel/adxl355.py
``decode_fifo``, drivers/accel/adxl345.py ``decode_sets``) and the drivers'
``read_fifo`` over the simulated bus with hostile register contents."""
from __future__ import annotations

import errno

import numpy as np
from hypothesis import assume, given
from hypothesis import strategies as st

from drivers.accel.adxl355 import decode_fifo
from tests.fuzz.strategies import ci
from tests.fuzz.targets import (check_adxl345_decode, check_adxl355_decode, check_driver_hostile,
                                encode_adxl355)

COUNTS = st.lists(st.tuples(*[st.integers(-(1 << 19), (1 << 19) - 1)] * 3), max_size=40)
# FIFO words: clean ones (X, Y, Z with the marker where it belongs) mixed with
# arbitrary 3-byte words (a marker in the wrong place, the empty bit).
CLEAN = COUNTS.map(lambda c: encode_adxl355(np.array(c, dtype=np.int64).reshape(-1, 3)))
WORDS = st.lists(st.one_of(CLEAN, st.binary(min_size=3, max_size=3),
                           st.sampled_from([b"\x00\x00\x02", b"\xff\xff\xff", b"\x00\x00\x01", b"\x80\x00\x00"])),
                 max_size=20).map(b"".join)


@ci(300)
@given(WORDS, st.sampled_from([b"", b"\x00\x00\x01", b"\x12\x34\x51\x00\x00\x00"]) | st.binary(max_size=7))
def test_adxl355_decode_fifo_accounts_for_every_word(raw, carry):
    check_adxl355_decode(raw, carry)


@ci(100)
@given(st.binary(max_size=300), st.binary(max_size=7))
def test_adxl355_decode_fifo_random_bytes(raw, carry):
    check_adxl355_decode(raw, carry)


@ci(150)
@given(COUNTS)
def test_adxl355_clean_fifo_round_trips(counts):
    d = decode_fifo(encode_adxl355(np.array(counts, dtype=np.int64).reshape(-1, 3)))
    assert d.counts.tolist() == [list(c) for c in counts] and not d.resyncs and not d.tail


@ci(100)
@given(WORDS, st.integers(0, 1000))
def test_adxl355_a_read_split_anywhere_gives_the_same_samples(raw, cut):
    # two reads joined through the carried tail == one read of the same words
    # (the part writes sets word by word; a read may end inside one)
    # an empty word ends a read: not a stream one can split
    assume(not any(raw[i + 2] & 0x02 for i in range(0, len(raw), 3)))
    k = 3 * (cut % (len(raw) // 3 + 1))
    whole = decode_fifo(raw)
    a = decode_fifo(raw[:k])
    b = decode_fifo(raw[k:], a.tail)
    assert np.concatenate([a.counts, b.counts]).tolist() == whole.counts.tolist()
    assert b.tail == whole.tail


@ci(150)
@given(st.binary(max_size=400))
def test_adxl345_decode_sets(raw):
    check_adxl345_decode(raw)


ERRNOS = st.sampled_from([errno.EREMOTEIO, errno.EIO, errno.ETIMEDOUT, errno.EAGAIN, errno.ENXIO, errno.EBUSY])


# what the hostile registers give: clean FIFO words and arbitrary bytes, cycled
POOL = st.lists(CLEAN | st.binary(min_size=1, max_size=40), min_size=1, max_size=8).map(b"".join).filter(bool)


@ci(60)
@given(st.sampled_from(["adxl355", "adxl345"]), POOL,
       st.dictionaries(st.integers(1, 40), ERRNOS, max_size=6), st.integers(1, 12), st.booleans())
def test_read_fifo_with_hostile_registers(part, pool, fail_at, reads, data_only):
    check_driver_hostile(part, pool, fail_at, reads, data_only)
