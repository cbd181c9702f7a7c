"""Fuzzing the GNSS stream decoder (drivers/gnss/decode.py): mutated real
captures and random bytes, cut into random chunks. ``feed`` never raises, no
internal error is swallowed, the counters add up, and the frames found do not
depend on how the stream was chunked."""
from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from tests.fuzz.seeds import gnss_seeds
from tests.fuzz.strategies import byte_inputs, chunking, ci
from tests.fuzz.targets import check_gnss_stream

STREAMS = byte_inputs(gnss_seeds(), max_ops=8).flatmap(chunking)


@ci(150)
@given(STREAMS)
def test_mutated_captures_in_random_chunks(chunks):
    check_gnss_stream(chunks)


@ci(60)
@given(st.lists(st.sampled_from([b"\xb5\x62", b"$G", b"\xd3\x00", b"\r\n", b"*", b",", b"\x00", b"\xff"])
                | st.binary(max_size=8), max_size=60).map(b"".join).flatmap(chunking))
def test_sync_words_and_delimiters_densely_packed(chunks):
    check_gnss_stream(chunks)


def test_every_capture_whole_and_byte_by_byte():
    # the unmutated seeds, one byte per read: the worst chunking there is
    for seed in gnss_seeds()[::6]:
        check_gnss_stream([seed[i:i + 1] for i in range(len(seed))])


# ---- regressions: inputs the fuzzer found -------------------------------------

def nmea(body: str) -> bytes:
    ck = 0
    for ch in body.encode():
        ck ^= ch
    return f"${body}*{ck:02X}\r\n".encode()


RMC = nmea("GNRMC,132820.50,A,4134.49819100,N,09345.03363938,W,2.973,94.772,180320,11.5985,E,D")
GGA = nmea("GNGGA,132820.50,4134.49819100,N,09345.03363938,W,2,10,0.9,278.071,M,-31.442,M,7.4,0133")


def test_regression_short_gga_with_a_valid_checksum():
    # Found by test_mutated_captures_in_random_chunks: bytes deleted from a GGA
    # whose XOR was 0 left a valid checksum; pynmeagps then has no 'alt'
    # attribute and _emit_nmea raised AttributeError, caught by feed() at the
    # cost of every byte buffered behind it.
    short = nmea("GNGGA,132820.50,4134.49819100,N,09345.03363938,W,2,10133")
    check_gnss_stream([RMC + short + RMC + GGA])
    from drivers.gnss.decode import decode_bytes
    from drivers.types import GnssFix

    out, cnt = decode_bytes(RMC + short + RMC + GGA)
    assert cnt.frames_nmea == 4 and cnt.parse_errors == 1
    assert sum(isinstance(v, GnssFix) for v in out) == 1  # the good epoch after it is not lost


def test_regression_counters_do_not_depend_on_chunking():
    # Found by test_mutated_captures_in_random_chunks: '$G$' then '\x00GGA,...'
    # in two reads counted one garbage byte fewer than in one read, because
    # the sentence's cut was placed at the '\x00' when it had arrived and at
    # the inner '$' when it had not.
    check_gnss_stream([b"$G$", b"\x00" + GGA[2:] + RMC])
