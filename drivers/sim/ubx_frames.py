"""UBX output frames of the simulated receiver, packed from pyubx2's own tables.

``UBXMessage(...).serialize()`` walks the message definition attribute by
attribute (type checks, scaling, bitfields, one ``setattr`` each): ~0.1 ms a
NAV-PVT, which at 10 Hz was most of what the simulated receiver cost. A
receiver sends the same few fixed-length messages every epoch, so
:class:`UbxFrame` reads the definition once from pyubx2's
``UBX_PAYLOADS_GET`` table (the protocol stays data, and pyubx2's) and
compiles it into one ``struct`` format; each frame is then one ``pack`` and
a checksum. The arithmetic is pyubx2's: a scaled field is written as
``int(value / scale)`` (truncation towards zero), an absent field as zero,
bitfield members OR-ed in at their bit offsets. The frames are
byte-identical to pyubx2's (``tests/drivers/test_sim_ubx_frames.py``).

Only fixed-length GET messages (no repeating groups, no variable strings)
are supported; asking for another is a ``ValueError`` when the frame is
built, not a wrong byte later.
"""
from __future__ import annotations

import struct
from operator import mul

from pyubx2.ubxhelpers import msgstr2bytes
from pyubx2.ubxtypes_core import UBX_HDR
from pyubx2.ubxtypes_get import UBX_PAYLOADS_GET

_INT_CODES = {("U", 1): "B", ("U", 2): "H", ("U", 4): "I", ("U", 8): "Q",
              ("I", 1): "b", ("I", 2): "h", ("I", 4): "i", ("I", 8): "q",
              ("E", 1): "B", ("E", 2): "H", ("E", 4): "I", ("L", 1): "B"}
_BITFIELD_CODES = {1: "B", 2: "H", 4: "I", 8: "Q"}

# field kinds
_PLAIN, _SCALED, _BITS, _BYTES, _WIDE = range(5)


def checksum(body: bytes) -> bytes:
    """UBX 8-bit Fletcher checksum of class, id, length and payload.

    CK_A is the byte sum, CK_B the sum of the running CK_A values, which is
    each byte weighted by how many running sums it enters (n, n-1, ..., 1);
    both modulo 256 (the same as masking at every step).
    """
    n = len(body)
    return bytes((sum(body) & 0xFF, sum(map(mul, body, range(n, 0, -1))) & 0xFF))


class UbxFrame:
    """One UBX GET message type, e.g. ``UbxFrame("NAV-PVT")``; ``frame(**fields)`` -> bytes.

    Field names are pyubx2's (``iTOW``, ``lon``, ``_HPheight``, bitfield
    members such as ``gnssFixOk``); a name the message does not have is a
    ``TypeError`` (pyubx2 would ignore it silently).
    """

    def __init__(self, identity: str):
        try:
            defs = UBX_PAYLOADS_GET[identity]
        except KeyError:
            raise ValueError(f"UbxFrame: pyubx2 has no GET message {identity!r}") from None
        cls_b, id_b = msgstr2bytes(identity.split("-")[0], identity)
        self.identity = identity
        self._fields: list[tuple] = []
        names: set[str] = set()
        fmt = "<"
        for name, d in defs.items():
            if name.endswith("_grp") or (isinstance(d, str) and d == "CH"):
                raise ValueError(f"UbxFrame: {identity} has a variable part ({name}); not supported")
            if name.endswith("_bit"):
                typ, members = d
                size = int(typ[1:4])
                subs, off = [], 0
                for sub, st in members.items():
                    scale = None
                    if isinstance(st, tuple):
                        st, scale = st
                    bits = int(st[1:4])
                    if not sub.startswith("reserved"):
                        subs.append((sub, off, scale))
                        names.add(sub)
                    off += bits
                if size not in _BITFIELD_CODES or off > 8 * size:
                    raise ValueError(f"UbxFrame: {identity}.{name}: bitfield of {size} bytes")
                fmt += _BITFIELD_CODES[size]
                self._fields.append((_BITS, name, tuple(subs)))
                continue
            scale = None
            if isinstance(d, tuple):
                d, scale = d
            kind, size = d[0], int(d[1:4])
            names.add(name)
            if kind == "X":
                fmt += f"{size}s"
                self._fields.append((_BYTES, name, bytes(size)))
            elif (kind, size) in _INT_CODES:
                fmt += _INT_CODES[(kind, size)]
                self._fields.append((_PLAIN if scale is None else _SCALED, name, scale))
            elif kind in "UIEL":  # 3, 5, 6, 7-byte integers: no struct code
                fmt += f"{size}s"
                self._fields.append((_WIDE, name, (scale, size, kind == "I")))
            else:
                raise ValueError(f"UbxFrame: {identity}.{name}: type {d} not supported")
        self._struct = struct.Struct(fmt)
        self._names = frozenset(names)
        self._prefix = cls_b + id_b + self._struct.size.to_bytes(2, "little")

    @property
    def payload_length(self) -> int:
        return self._struct.size

    def __call__(self, **fields) -> bytes:
        if not self._names.issuperset(fields):
            bad = sorted(set(fields) - self._names)
            raise TypeError(f"UbxFrame {self.identity}: no field(s) {', '.join(bad)}")
        get = fields.get
        vals = []
        for kind, name, extra in self._fields:
            if kind == _PLAIN:
                vals.append(get(name, 0))
            elif kind == _SCALED:
                vals.append(int(get(name, 0) / extra))
            elif kind == _BITS:
                v = 0
                for sub, off, scale in extra:
                    x = get(sub, 0)
                    if scale is not None:
                        x = int(x / scale)
                    v |= x << off
                vals.append(v)
            elif kind == _BYTES:
                vals.append(get(name, extra))
            else:
                scale, size, signed = extra
                x = get(name, 0)
                if scale is not None:
                    x = int(x / scale)
                vals.append(x.to_bytes(size, "little", signed=signed))
        body = self._prefix + self._struct.pack(*vals)
        return UBX_HDR + body + checksum(body)
