"""Framing of a receiver byte stream (mixed UBX / NMEA / RTCM3) into checked frames.

The parsing is pyubx2's, pynmeagps' and pyrtcm's (``UBXReader.parse``,
``NMEAReader.parse``, ``RTCMReader.parse``, which check the checksums), or,
for the message types given ``layouts``, a fixed layout compiled from pyubx2's
table (:mod:`~drivers.gnss.ubx_layout`, checksum checked first). What
lives here is what they leave to the caller: framing and resynchronisation.
A serial stream arrives in arbitrary chunks, can start mid-frame, loses
bytes, carries garbage at a wrong baud rate. pyubx2's own stream reader
trusts the length field of a frame, so one corrupt length swallows the good
frames behind it; here a rejected frame only costs its first byte and the
scan restarts inside it, so a frame that begins inside a broken one is still
found. What the framer saw is counted in :class:`DecoderCounters`.

Not thread-safe: one reader owns a framer.
"""
from __future__ import annotations

import logging
import re
import struct
from dataclasses import asdict, dataclass, fields
from operator import attrgetter
from typing import Iterator, NamedTuple, Sequence

from pynmeagps import NMEAReader
from pynmeagps import exceptions as nme
from pynmeagps.nmeatypes_core import DEF_UNKN
from pyrtcm import RTCMReader, calc_crc24q
from pyrtcm import exceptions as rte
from pyubx2 import GET, UBX_MSGIDS, UBXReader
from pyubx2 import exceptions as ube
from pyubx2.ubxtypes_core import UBX_CLASSES

from .ubx_layout import MESSAGE_VERSION, Layout, checksum_ok, checksums_ok

log = logging.getLogger(__name__)


# A sync word found by the scan: UBX 0xB5 0x62, NMEA '$' + upper-case talker
# letter, RTCM3 0xD3 + six zero bits (the top of the 10-bit length).
_SYNC = re.compile(rb"\xb5\x62|\$[A-Z]|\xd3[\x00-\x03]")
# Bytes that may appear inside an NMEA sentence before its CR LF.
_NOT_NMEA = re.compile(rb"[^\x20-\x7e]")

# The largest UBX payload a real receiver sends (RXM-RAWX with ~100 signals
# is ~3.2 kB); a longer length field is a false sync inside other bytes.
MAX_UBX_PAYLOAD = 8192
MAX_NMEA_LEN = 1024  # NMEA 0183 says 82; proprietary sentences run longer

_KNOWN_UBX_CLASSES = frozenset(k[0] for k in UBX_CLASSES)  # keys are 1-byte bytes
# a UBX frame's header: the sync word (0xB5 0x62, little-endian), class, id, payload length
_UBX_HEAD = struct.Struct("<HBBH")


@dataclass
class DecoderCounters:
    """What the decoder saw. ``skipped_bytes`` = bytes not inside any good frame."""

    bytes_in: int = 0
    frames_ubx: int = 0
    frames_nmea: int = 0
    frames_rtcm: int = 0
    bad_checksum: int = 0  # frames whose checksum / CRC failed
    bad_length: int = 0  # UBX headers claiming an impossible payload length
    truncated: int = 0  # frames cut short (another frame starts inside, or the stream ended)
    garbage_bytes: int = 0  # bytes outside any frame (noise, wrong baud rate)
    skipped_bytes: int = 0  # all bytes not part of a good frame (garbage + rejected frames)
    unknown_messages: int = 0  # good checksum, message type unknown to the libraries
    parse_errors: int = 0  # good checksum, but the library could not parse the payload
    reserved_values: int = 0  # e.g. NAV-PVT carrSoln 3 (reserved): treated as no carrier solution
    duplicate_epochs: int = 0  # a NAV-PVT of an epoch already emitted
    untimed_epochs: int = 0  # a solution whose GPS time could not be known (no date / week)
    fixes: int = 0
    time_pulses: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)

    def values(self) -> tuple[int, ...]:
        """The counts in field order (``DecoderCounters(*values)`` is this state again): a
        snapshot in ~0.3 us, where ``as_dict`` takes ~10."""
        return _COUNTER_VALUES(self)


COUNTER_NAMES = tuple(f.name for f in fields(DecoderCounters))
_COUNTER_VALUES = attrgetter(*COUNTER_NAMES)


class Frame(NamedTuple):
    """One good frame: protocol, raw bytes, the library's parsed message.

    A named tuple (immutable, like the frozen dataclass it was): made for every frame, ten
    to fifty a second, and a tuple is built in a fifth of the time."""

    protocol: str  # "UBX", "NMEA" or "RTCM3"
    raw: bytes
    msg: object  # UBXMessage (or ubx_layout.UBXFields), NMEAMessage or RTCMMessage
    identity: str
    t_mono_ns: int


class Framer:
    """Finds frames in a byte stream fed in chunks; parsing is the libraries'.

    ``feed(data, t_mono_ns)`` yields the :class:`Frame` s completed by the
    chunk; ``flush()`` ends the stream (a pending partial frame is counted as
    truncated and the bytes after its sync are rescanned).
    """

    def __init__(self, counters: DecoderCounters | None = None, *,
                 parse_rtcm: bool = True, msgmode: int = 0, ubx_only: frozenset[str] | None = None,
                 layouts: dict[bytes, Layout] | None = None):
        self.counters = counters if counters is not None else DecoderCounters()
        self.parse_rtcm = parse_rtcm
        # UBX identities to parse (None: all). The others are checked (the same
        # Fletcher sums as pyubx2's) and framed with msg None: re-processing needs a handful
        # of the receiver's messages, and building the rest was most of the decoding time
        self.ubx_only = ubx_only
        # class+id -> fixed layout (ubx_layout) decoding those messages in one struct call
        # instead of pyubx2's walk; a frame a layout does not fit goes to UBXReader.parse
        self.layouts = layouts or {}
        self._by_id = {k[0] << 8 | k[1]: v for k, v in self.layouts.items()}  # keyed class << 8 | id
        # pyubx2 msgmode: 0 GET (receiver output); 3 SETPOLL (what a host sends a receiver)
        self.msgmode = msgmode
        self._buf = bytearray()
        self._base = 0  # absolute stream offset of _buf[0]
        self._reject_end = 0  # absolute end of the last rejected frame's span
        self._last_reject = ""

    def feed(self, data: bytes, t_mono_ns: int) -> Iterator[Frame]:
        self.counters.bytes_in += len(data)
        self._buf += data
        yield from self._scan(t_mono_ns, final=False)

    def flush(self, t_mono_ns: int = 0) -> Iterator[Frame]:
        yield from self._scan(t_mono_ns, final=True)

    # -- scanning ---------------------------------------------------------
    def _skip(self, n: int) -> None:
        """Drop n bytes from the front: rejected-frame bytes or garbage."""
        start = self._base
        end = start + n
        inside = max(0, min(end, self._reject_end) - start)
        self.counters.skipped_bytes += n
        self.counters.garbage_bytes += n - inside
        del self._buf[:n]
        self._base = end

    def _take(self, n: int, raw: bytes | None = None) -> bytes:
        if raw is None:
            raw = bytes(self._buf[:n])
        if self._base < self._reject_end and self._last_reject == "checksum":
            # A good frame begins inside the span the rejected one claimed:
            # that one was cut short, not corrupted.
            self.counters.bad_checksum -= 1
            self.counters.truncated += 1
            self._last_reject = "truncated"
        # A good frame here proves any rejected region ended before it.
        self._reject_end = min(self._reject_end, self._base)
        del self._buf[:n]
        self._base += n
        return raw

    def _unreadable(self, n: int) -> None:
        """A frame whose checksum holds but which the library cannot read: dropped, counted."""
        self.counters.parse_errors += 1
        self._take(n)
        self.counters.skipped_bytes += n

    def _reject(self, span: int, kind: str) -> None:
        """The frame at the front (claiming ``span`` bytes) is bad: count it once, skip its sync byte."""
        if self._base >= self._reject_end:  # not a false sync inside a frame already rejected
            self._last_reject = kind
            if kind == "truncated":
                self.counters.truncated += 1
            elif kind == "length":
                self.counters.bad_length += 1
            else:
                self.counters.bad_checksum += 1
        self._reject_end = max(self._reject_end, self._base + span)
        self._skip(1)

    def _whole_ubx(self, t_mono_ns: int) -> list[Frame]:
        """The whole UBX frames at the front of the buffer that the layouts decode (or that
        ``ubx_only`` leaves unparsed), taken in one pass: what a receiver's read holds nearly
        always (an epoch's NAV-PVT, NAV-HPPOSLLH, NAV-EOE). The same checks and counts as
        :meth:`_ubx` frame by frame; it stops at the first frame it does not take (another
        protocol, a frame cut short, a bad checksum, one pyubx2 must read), which the scan
        then handles as before. Only with no rejected span reaching past the buffer's start
        (what ``_take`` would adjust the counts for)."""
        layouts, only = self._by_id, self.ubx_only
        if self._base < self._reject_end or self.msgmode != GET:
            return []
        # the frames read from one immutable copy of the buffer: each frame's bytes are then
        # one slice (a slice of the bytearray, made bytes, was two copies), its message key an
        # int (no bytes object per frame to look it up)
        buf = bytes(self._buf)
        frames: list[Frame] = []
        pos, end = 0, len(buf)
        while end - pos >= 8 and buf[pos] == 0xB5 and buf[pos + 1] == 0x62:
            length = buf[pos + 4] | (buf[pos + 5] << 8)
            n = 8 + length
            if pos + n > end:
                break
            layout = layouts.get(buf[pos + 2] << 8 | buf[pos + 3])
            if layout is not None and layout.size == length:
                raw = buf[pos:pos + n]
                if not checksum_ok(raw):
                    break
                msg = layout.decode(raw)
                if msg is None:
                    break
                frames.append(Frame("UBX", raw, msg, layout.identity, t_mono_ns))
            elif only is not None and buf[pos + 2] in _KNOWN_UBX_CLASSES and length <= MAX_UBX_PAYLOAD:
                ident = UBX_MSGIDS.get(buf[pos + 2:pos + 4])
                if ident in only:
                    break  # a message to parse that no layout fits: pyubx2's
                raw = buf[pos:pos + n]
                if not checksum_ok(raw):
                    break
                if ident is None:
                    self.counters.unknown_messages += 1
                frames.append(Frame("UBX", raw, None, ident or "UNKNOWN", t_mono_ns))
            else:
                break
            pos += n
        if pos:
            del self._buf[:pos]
            self._base += pos
            self.counters.frames_ubx += len(frames)
        return frames

    def whole_reads(self, data: bytes, ends: Sequence[int], t_mono_ns: Sequence[int],
                    first: int = 0, unknown_per_read: list[int] | None = None) -> list[list[Frame]]:
        """Consecutive reads framed at once, from read ``first`` on: read ``k`` is
        ``data[ends[k - 1]:ends[k]]`` (read 0 from 0), read at ``t_mono_ns[k]``. Each read's
        frames, for as many reads as hold only whole UBX frames that :meth:`_whole_ubx` takes
        (a layout's message with a good checksum, or one ``ubx_only`` leaves unparsed); the
        first read that holds anything else, and those after it, are left to :meth:`feed`.
        The same frames, counts and state as feeding those reads one by one (which, with
        the buffer empty, is what ``_whole_ubx`` does with such a read), with the checksums of
        all their frames in one numpy pass (:func:`~.ubx_layout.checksums_ok`). [] with
        bytes in the buffer or a rejected span reaching past it. The counts are added for all
        the reads at once; ``unknown_per_read`` (a list) gets each read's unknown messages, so
        that a caller can tell the counts after each read."""
        if self._buf or self._base < self._reject_end or self.msgmode != GET or not self.layouts:
            return []
        layouts, only, head = self._by_id, self.ubx_only, _UBX_HEAD.unpack_from
        start = pos = ends[first - 1] if first else 0
        spans: list[tuple[int, int]] = []  # each frame's (start, size)
        kinds: list = []  # each frame's layout, or its identity (str or None) when not parsed
        cut: list[int] = []  # frames before each read's end
        for k in range(first, len(ends)):
            end, m0, ok = ends[k], len(spans), True
            while pos < end:
                if end - pos < 8:
                    ok = False
                    break
                sync, cls, mid, length = head(data, pos)
                n = 8 + length
                if sync != 0x62B5 or pos + n > end:
                    ok = False
                    break
                layout = layouts.get(cls << 8 | mid)
                if layout is not None and layout.size == length:
                    va = layout.version_at
                    if va is not None and data[pos + va] != MESSAGE_VERSION[layout.identity]:
                        ok = False  # another message version than the layout's: pyubx2's, in feed
                        break  # (found here, not at decode: the reads after it are not scanned again)
                    kinds.append(layout)
                elif only is not None and cls in _KNOWN_UBX_CLASSES and length <= MAX_UBX_PAYLOAD:
                    ident = UBX_MSGIDS.get(data[pos + 2:pos + 4])
                    if ident in only:
                        ok = False  # a message to parse that no layout fits: pyubx2's
                        break
                    kinds.append(ident)
                else:
                    ok = False
                    break
                spans.append((pos, n))
                pos += n
            if not ok:
                del spans[m0:], kinds[m0:]
                break
            cut.append(len(spans))
        if not cut:
            return []
        good = checksums_ok(data, *zip(*spans)).tolist() if spans else ()
        out: list[list[Frame]] = []
        frames: list[Frame] = []
        unknown = 0
        j = 0
        for r, upto in enumerate(cut):
            t = t_mono_ns[first + r]
            u = 0
            while j < upto:
                if not good[j]:
                    break
                a, n = spans[j]
                raw = data[a:a + n]
                kind = kinds[j]
                if kind.__class__ is Layout:
                    msg = kind.decode(raw)
                    if msg is None:
                        break  # another message version than the layout's: pyubx2 reads it
                    frames.append(Frame("UBX", raw, msg, kind.identity, t))
                else:
                    frames.append(Frame("UBX", raw, None, kind or "UNKNOWN", t))
                    u += kind is None
                j += 1
            if j < upto:  # this read holds a frame to be read the usual way: it and the rest are feed's
                break
            out.append(frames)
            frames = []
            unknown += u
            if unknown_per_read is not None:
                unknown_per_read.append(u)
        if out:
            used = ends[first + len(out) - 1] - start
            self.counters.bytes_in += used
            self._base += used
            self.counters.frames_ubx += sum(len(f) for f in out)
            self.counters.unknown_messages += unknown
        return out

    def _scan(self, t_mono_ns: int, final: bool) -> Iterator[Frame]:
        buf = self._buf
        if self.layouts and buf[:2] == b"\xb5\x62":
            yield from self._whole_ubx(t_mono_ns)
        while buf:
            m = _SYNC.search(buf)
            if m is None:
                # keep a last byte that may begin a sync word split across reads
                keep = 1 if (not final and buf[-1] in (0xB5, 0x24, 0xD3)) else 0
                if len(buf) - keep:
                    self._skip(len(buf) - keep)
                return
            if m.start():
                self._skip(m.start())
            b0 = buf[0]
            if b0 == 0xB5:
                res = self._ubx(t_mono_ns, final)
            elif b0 == 0x24:
                res = self._nmea(t_mono_ns, final)
            else:
                res = self._rtcm(t_mono_ns, final)
            if res is None:  # incomplete: wait for more bytes
                return
            if res is not True:
                yield res

    def _incomplete(self, final: bool, claimed: int) -> bool | None:
        """At the end of the stream a partial frame is truncated, else wait."""
        if not final:
            return None
        self._reject(min(claimed, len(self._buf)), "truncated")
        return True

    def _ubx(self, t_mono_ns: int, final: bool):
        buf = self._buf
        if len(buf) < 6:
            return self._incomplete(final, 6)
        length = buf[4] | (buf[5] << 8)
        if buf[2] not in _KNOWN_UBX_CLASSES:
            self._skip(1)  # a false sync inside other bytes
            return True
        if length > MAX_UBX_PAYLOAD:
            # a real header with a corrupt length (or a false sync): waiting for
            # that many bytes would hold up every good frame behind it
            self._reject(8, "length")
            return True
        n = 8 + length
        if len(buf) < n:
            return self._incomplete(final, n)
        key = bytes(buf[2:4])
        layout = self.layouts.get(key)
        if layout is not None and layout.size == length and self.msgmode == GET:
            raw = bytes(buf[:n])
            if not checksum_ok(raw):
                self._reject(n, "checksum")
                return True
            msg = layout.decode(raw)
            if msg is not None:  # None: another message version than the layout's, pyubx2 reads it
                self._take(n, raw)
                self.counters.frames_ubx += 1
                return Frame("UBX", raw, msg, layout.identity, t_mono_ns)
        if self.ubx_only is not None:
            ident = UBX_MSGIDS.get(key)
            if ident not in self.ubx_only:
                raw = bytes(buf[:n])
                if not checksum_ok(raw):
                    self._reject(n, "checksum")
                    return True
                raw = self._take(n, raw)
                self.counters.frames_ubx += 1
                if ident is None:
                    self.counters.unknown_messages += 1
                return Frame("UBX", raw, None, ident or "UNKNOWN", t_mono_ns)
        try:
            msg = UBXReader.parse(bytes(buf[:n]), msgmode=self.msgmode)
        except ube.UBXParseError:
            self._reject(n, "checksum")  # header, length and checksum are all it checks
            return True
        except (ube.UBXMessageError, ube.UBXTypeError, ValueError, TypeError,
                KeyError, IndexError, OverflowError) as err:
            # The checksum held, so this is a real frame the library cannot read.
            log.debug("UBX frame not parsed: %s", err)
            self._unreadable(n)
            return True
        raw = self._take(n)
        self.counters.frames_ubx += 1
        ident = msg.identity
        if ident.endswith("NOMINAL"):
            self.counters.unknown_messages += 1
        return Frame("UBX", raw, msg, ident, t_mono_ns)

    def _nmea(self, t_mono_ns: int, final: bool):
        buf = self._buf
        lf = buf.find(b"\n", 1, MAX_NMEA_LEN)
        end = lf - 1 if lf >= 0 else min(len(buf), MAX_NMEA_LEN)
        if lf < 0 and end == len(buf) and buf[-1] == 0x0D:
            end -= 1  # the CR of a CR LF split across reads
        bad = _NOT_NMEA.search(buf, 1, end)
        # The sentence was cut short at whichever comes first: a new '$' or a
        # byte no sentence holds before its CR LF. Checking the byte first
        # claimed a longer span when both had arrived than when only the '$'
        # had, so garbage_bytes depended on how the stream was chunked.
        inner = buf.find(b"$", 1, bad.start() if bad is not None else (lf if lf >= 0 else MAX_NMEA_LEN))
        if inner > 0:
            self._reject(inner, "truncated")
            return True
        if bad is not None:
            self._reject(bad.start(), "truncated")
            return True
        if lf < 0:
            if len(buf) >= MAX_NMEA_LEN:
                self._skip(1)  # no line end within any sentence's length: not NMEA
                return True
            return self._incomplete(final, len(buf))
        n = lf + 1
        try:
            msg = NMEAReader.parse(bytes(buf[:n]), validate=1)
        except nme.NMEAParseError as err:
            if "checksum" in str(err):
                self._reject(n, "checksum")
            else:
                self._unreadable(n)
            return True
        except (nme.NMEAMessageError, nme.NMEATypeError, ValueError, TypeError,
                KeyError, IndexError, UnicodeDecodeError) as err:
            log.debug("NMEA sentence not parsed: %s", err)
            self._unreadable(n)
            return True
        if msg is None:  # pynmeagps returns None for a line it cannot read (no checksum field)
            self._unreadable(n)
            return True
        raw = self._take(n)
        self.counters.frames_nmea += 1
        if getattr(msg, "_defsource", None) == DEF_UNKN:
            self.counters.unknown_messages += 1
        return Frame("NMEA", raw, msg, msg.identity, t_mono_ns)

    def _rtcm(self, t_mono_ns: int, final: bool):
        buf = self._buf
        if len(buf) < 3:
            return self._incomplete(final, 3)
        n = 6 + (((buf[1] & 0x03) << 8) | buf[2])
        if len(buf) < n:
            return self._incomplete(final, n)
        raw_view = bytes(buf[:n])
        try:
            if self.parse_rtcm:
                msg = RTCMReader.parse(raw_view)
                ident = str(msg.identity)
            else:
                if calc_crc24q(raw_view):
                    raise rte.RTCMParseError("RTCM3 message invalid - failed CRC")
                msg, ident = None, "RTCM3"
        except rte.RTCMParseError as err:
            if "CRC" in str(err):
                self._reject(n, "checksum")
            else:
                self._unreadable(n)
            return True
        except (rte.RTCMMessageError, rte.RTCMTypeError, ValueError, TypeError,
                KeyError, IndexError) as err:
            log.debug("RTCM3 frame not parsed: %s", err)
            self._unreadable(n)
            return True
        raw = self._take(n)
        self.counters.frames_rtcm += 1
        return Frame("RTCM3", raw, msg, ident, t_mono_ns)


def strip_gpsd_header(data: bytes) -> bytes:
    """Drop the '#' comment lines gpsd test logs begin with (before the first binary byte)."""
    pos = 0
    while data.startswith(b"#", pos):
        nl = data.find(b"\n", pos)
        if nl < 0:
            return b""
        pos = nl + 1
    return data[pos:]
