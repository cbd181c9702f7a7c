"""Hypothesis settings and input generators shared by the fuzz tests and
``benchmarks/fuzz_long.py``.

Random bytes alone rarely get past a checksum or a header, so most inputs
are *mutations of real inputs* (captures, recordings, the example
configuration): bit flips, interesting byte values, deletions, insertions,
duplicated spans, truncations and splices, as mutation fuzzers (AFL,
libFuzzer) make them. Positions can be biased towards the places a format's
structure lives (record headers of an MCAP file), where a flip is most
likely to reach new code instead of only failing a CRC.
"""
from __future__ import annotations

import os
from typing import Sequence

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

# CI: the same inputs on every run (derandomize), no example database left
# behind, no per-example deadline (the CI machine is shared and slow). Each
# test sets its own max_examples so the folder stays well under 60 s;
# MIDSPAN_FUZZ_SCALE multiplies them for a deeper local run.
settings.register_profile(
    "midspan-fuzz-ci", derandomize=True, database=None, deadline=None, print_blob=True,
    suppress_health_check=(HealthCheck.too_slow, HealthCheck.data_too_large,
                           HealthCheck.function_scoped_fixture))
CI = settings.get_profile("midspan-fuzz-ci")
SCALE = float(os.environ.get("MIDSPAN_FUZZ_SCALE", "1"))


def ci(max_examples: int) -> settings:
    """The CI profile with this many examples (times MIDSPAN_FUZZ_SCALE)."""
    return settings(CI, max_examples=max(1, int(max_examples * SCALE)))


INTERESTING_BYTES = (0x00, 0x01, 0x02, 0x7F, 0x80, 0xFE, 0xFF, 0x0A, 0x0D, 0x24, 0x2C, 0xB5, 0x62, 0xD3)
_OPS = ("flip", "set", "delete", "insert", "truncate", "duplicate", "splice")


@st.composite
def mutated(draw, seeds: Sequence[bytes], max_ops: int = 6,
            hot: Sequence[int] | None = None) -> bytes:
    """One of ``seeds`` with 0..max_ops mutations; ``hot`` positions are hit half the time."""
    data = bytearray(draw(st.sampled_from(list(seeds))))

    def pos(n: int) -> int:
        if hot and draw(st.booleans()):
            p = draw(st.sampled_from(list(hot))) + draw(st.integers(-2, 12))
            return min(max(p, 0), n)
        return draw(st.integers(0, n))

    for _ in range(draw(st.integers(0, max_ops))):
        op = draw(st.sampled_from(_OPS))
        n = len(data)
        if op == "flip" and n:
            i = min(pos(n), n - 1)
            data[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "set" and n:
            i = min(pos(n), n - 1)
            data[i] = draw(st.sampled_from(INTERESTING_BYTES) | st.integers(0, 255))
        elif op == "delete" and n:
            i = pos(n)
            del data[i:i + draw(st.integers(1, 64))]
        elif op == "insert":
            data[pos(n):pos(n)] = draw(st.binary(min_size=1, max_size=32))
        elif op == "truncate":
            del data[pos(n):]
        elif op == "duplicate" and n:
            i = pos(n)
            span = bytes(data[i:i + draw(st.integers(1, 256))])
            j = pos(n)
            data[j:j] = span
        elif op == "splice":
            other = draw(st.sampled_from(list(seeds)))
            data[pos(n):] = other[draw(st.integers(0, len(other))):]
    return bytes(data)


def byte_inputs(seeds: Sequence[bytes], max_ops: int = 6, hot: Sequence[int] | None = None,
                max_random: int = 512):
    """Mostly mutated seeds, sometimes plain random bytes."""
    return st.one_of(mutated(seeds, max_ops, hot), st.binary(max_size=max_random))


@st.composite
def chunking(draw, data: bytes) -> list[bytes]:
    """``data`` cut into the arbitrary pieces a serial port delivers."""
    cuts = sorted(set(draw(st.lists(st.integers(0, len(data)), max_size=12))))
    bounds = [0, *cuts, len(data)]
    return [data[a:b] for a, b in zip(bounds, bounds[1:])]


def mcap_record_offsets(data: bytes) -> list[int]:
    """Offsets of the top-level records of an MCAP file (opcode u8, length u64 LE, body)."""
    return _walk(data, 8)  # after the 8-byte magic


def _walk(data: bytes, start: int) -> list[int]:
    """Offsets of the records (opcode u8, length u64 LE, body) from ``start`` on."""
    out, i = [], start
    while i + 9 <= len(data):
        out.append(i)
        n = int.from_bytes(data[i + 1:i + 9], "little")
        if n > len(data):
            break
        i += 9 + n
    return out


def chunk_records(data: bytes, at: int) -> bytes:
    """The (decompressed) records inside the chunk record at offset ``at``."""
    import struct

    import zstandard

    body = data[at + 9:at + 9 + int.from_bytes(data[at + 1:at + 9], "little")]
    clen = struct.unpack_from("<I", body, 28)[0]
    compression = body[32:32 + clen]
    rlen = struct.unpack_from("<Q", body, 32 + clen)[0]
    records = body[40 + clen:40 + clen + rlen]
    return zstandard.decompress(records) if compression == b"zstd" else records


def rechunk(data: bytes, at: int, inner: bytes) -> bytes:
    """``data`` with the chunk at ``at`` holding ``inner`` instead, re-compressed,
    with its sizes and CRC made right (so the reader gets past the checks)."""
    import struct
    import zlib

    import zstandard

    body = data[at + 9:at + 9 + int.from_bytes(data[at + 1:at + 9], "little")]
    start, end = struct.unpack_from("<QQ", body, 0)
    clen = struct.unpack_from("<I", body, 28)[0]
    compression = body[32:32 + clen]
    packed = zstandard.compress(inner) if compression == b"zstd" else inner
    nbody = (struct.pack("<QQQI", start, end, len(inner), zlib.crc32(inner)) + struct.pack("<I", clen)
             + compression + struct.pack("<Q", len(packed)) + packed)
    return data[:at] + b"\x06" + struct.pack("<Q", len(nbody)) + nbody + data[at + 9 + len(body):]


@st.composite
def mcap_chunk_mutated(draw, data: bytes, max_ops: int = 4) -> bytes:
    """A recording with the records *inside* one chunk mutated and the chunk
    re-compressed with a correct CRC: what a writer bug or a crafted file
    gives, past the CRC and zstd checks that stop plain byte mutations."""
    at = draw(st.sampled_from([o for o in mcap_record_offsets(data) if data[o] == 0x06]))
    inner = chunk_records(data, at)
    return rechunk(data, at, draw(mutated([inner], max_ops=max_ops, hot=_walk(inner, 0))))
