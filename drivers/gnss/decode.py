"""Pure codec: receiver bytes (mixed UBX / NMEA / RTCM3) to drivers.types values.

Epoch assembly (:class:`StreamDecoder`) on the frames :class:`~drivers.gnss.framer.Framer`
finds: NAV-PVT + NAV-HPPOSLLH of one iTOW, or GGA + GST + ZDA/RMC of one time
of day, become one :class:`~drivers.types.GnssFix` with its GPS time;
TIM-TP becomes a :class:`~drivers.types.TimePulse`, NAV-TIMEGPS/NAV-TIMELS
a :class:`~drivers.types.LeapSeconds`.

No exception leaves :meth:`StreamDecoder.feed`: everything unexpected is
counted in :class:`~drivers.gnss.framer.DecoderCounters` and skipped.

Not thread-safe: one reader owns a decoder.
"""
from __future__ import annotations

import datetime as dt
import logging
from typing import Sequence

from drivers.types import FixType, GnssFix, LeapSeconds, RawBytes, TimePulse
from timesync.gpstime import DEFAULT_LEAP_S, NS_PER_S, WEEK_NS, gps_ns_from_utc

from .framer import COUNTER_NAMES, DecoderCounters, Frame, Framer
from .ubx_layout import layouts_for

log = logging.getLogger(__name__)

# NAV-PVT flags3.lastCorrectionAge is an interval code; report its upper end
# (the conservative age), code 12 means ">= 120 s".
_CORR_AGE_S = {1: 1.0, 2: 2.0, 3: 5.0, 4: 10.0, 5: 15.0, 6: 20.0, 7: 30.0,
               8: 45.0, 9: 60.0, 10: 90.0, 11: 120.0, 12: 120.0}


def _fix_type_pvt(msg, counters: DecoderCounters) -> FixType:
    """NAV-PVT fixType / gnssFixOK / carrSoln / diffSoln to a fix type.

    A 2D fix (fixType 2) holds the height at an assumed value: it is not a
    height measurement, so for this appliance it is no fix. Dead reckoning
    only (1) and time only (5) are no position fix either.
    """
    if not getattr(msg, "gnssFixOk", 0) or msg.fixType not in (3, 4):
        return FixType.NONE
    if getattr(msg, "invalidLlh", 0):
        return FixType.NONE
    carr = getattr(msg, "carrSoln", 0)
    if carr == 2:
        return FixType.RTK_FIXED
    if carr == 1:
        return FixType.RTK_FLOAT
    if carr != 0:
        counters.reserved_values += 1  # reserved code: no carrier solution claimed
    return FixType.DGPS if getattr(msg, "diffSoln", 0) else FixType.SINGLE


# The fields epoch assembly reads from each sentence (pynmeagps attribute names).
_NMEA_FIELDS = {
    "ZDA": ("time", "day", "month", "year"),
    "RMC": ("time",),
    "GGA": ("time", "lat", "lon", "quality", "numSV", "alt", "sep", "diffAge"),
    "GST": ("time", "stdLat", "stdLong", "stdAlt"),
}


# The UBX messages epoch assembly reads (``StreamDecoder._on_ubx``): all a re-processing
# decoder parses (``epochs_only``); every other frame is only checksummed.
EPOCH_UBX = frozenset({"NAV-PVT", "NAV-HPPOSLLH", "NAV-EOE", "NAV-TIMEGPS", "NAV-TIMELS", "TIM-TP"})
# ... and decodes them through fixed layouts compiled from pyubx2's tables (ubx_layout),
# a small fraction of UBXReader.parse's cost; a frame they do not fit goes to pyubx2.
EPOCH_LAYOUTS = layouts_for(EPOCH_UBX)


def _float_or_none(v) -> float | None:
    if v == "" or v is None:
        return None
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


_BYTES_IN, _FRAMES_UBX, _UNKNOWN = (COUNTER_NAMES.index(k) for k in ("bytes_in", "frames_ubx", "unknown_messages"))


def _counted_after(c: DecoderCounters, at: tuple, end: int, frames: int, unknown: int,
                   counted: list[tuple[int, ...]]) -> tuple:
    """``counted`` += the counters after one read of a run that ``Framer.whole_reads`` framed (and
    counted) at once: its own counts as they stand, the framer's three up to this read's end.
    ``at``: (the run's first byte, the framer's three counts before it, the frames and unknown
    messages of the run's reads so far); returns it with this read's added."""
    start, bytes0, frames0, unknown0, frames_so_far, unknown_so_far = at
    frames_so_far += frames
    unknown_so_far += unknown
    v = list(c.values())
    v[_BYTES_IN] = bytes0 + end - start
    v[_FRAMES_UBX] = frames0 + frames_so_far
    v[_UNKNOWN] = unknown0 + unknown_so_far
    counted.append(tuple(v))
    return start, bytes0, frames0, unknown0, frames_so_far, unknown_so_far


class StreamDecoder:
    """Bytes in, values out: :class:`RawBytes`, :class:`GnssFix`, :class:`TimePulse`, :class:`LeapSeconds`.

    ``feed(data, t_mono_ns)`` returns the list of values the chunk completes,
    beginning with the chunk itself as RawBytes (``emit_raw``). Never raises
    on any input. ``leap_s`` is the GPS-UTC offset used for NMEA times (and
    for dating NAV-PVT before the receiver's week is known) until the
    receiver reports one. ``epochs_only``: parse only the messages that make fixes,
    time pulses and leap seconds (:data:`EPOCH_UBX`, and no RTCM3 beyond its CRC);
    the values out are the same, the frame hooks see ``msg`` None for the rest.
    ``fast_ubx``: the epoch messages are decoded through :data:`EPOCH_LAYOUTS` (their
    ``msg`` a :class:`~drivers.gnss.ubx_layout.UBXFields` with pyubx2's attribute
    names); False parses them with ``UBXReader.parse`` (the reference, for benchmarks).
    """

    def __init__(self, *, leap_s: int = DEFAULT_LEAP_S, source: str = "gnss",
                 emit_raw: bool = True, parse_rtcm: bool = True, epochs_only: bool = False,
                 fast_ubx: bool = True):
        self.counters = DecoderCounters()
        self._ubx_only = EPOCH_UBX if epochs_only else None
        self._layouts = EPOCH_LAYOUTS if fast_ubx else None
        self.framer = Framer(self.counters, parse_rtcm=parse_rtcm and not epochs_only, ubx_only=self._ubx_only,
                             layouts=self._layouts)
        self.leap_s = int(leap_s)
        self.leap_s_from_receiver = False
        self.source = source
        self.emit_raw = emit_raw
        self.last_message_t_mono_ns: int | None = None
        self._week: int | None = None
        self._last_fix_t_gps_ns: int | None = None
        self._midnight_key: tuple | None = None  # (year, month, day, leap_s) of _midnight_ns
        self._midnight_ns: int | None = None
        # UBX epoch under assembly: iTOW -> parts
        self._ubx_itow: int | None = None
        self._pvt = None
        self._hp = None
        self._stream_has_hp = False
        self._stream_has_pvt = False
        # NMEA epoch under assembly
        self._nmea_tod: dt.time | None = None
        self._gga = None
        self._gst = None
        self._stream_has_gst = False
        self._date: dt.date | None = None
        self._date_tod: dt.time | None = None
        self._frame_hooks = []

    def add_frame_hook(self, fn) -> None:
        """Call ``fn(frame)`` for every good frame (e.g. ACK/NAK watching)."""
        self._frame_hooks.append(fn)

    def feed(self, data: bytes, t_mono_ns: int) -> list:
        out: list = []
        if self.emit_raw and data:
            out.append(RawBytes(int(t_mono_ns), bytes(data), self.source))
        try:
            for frame in self.framer.feed(data, int(t_mono_ns)):
                self._on_frame(frame, out)
        except Exception:  # noqa: BLE001 - the contract: nothing leaves the decoder
            log.exception("GNSS decoder internal error; buffer dropped")
            self.counters.parse_errors += 1
            self._reset_framer()
        return out

    def feed_reads(self, data: bytes, ends: Sequence[int], t_mono_ns: Sequence[int],
                   counted: list[tuple[int, ...]] | None = None) -> list[tuple[list, int]]:
        """Consecutive reads at once (a re-processing run's block of them): read ``k`` is
        ``data[ends[k - 1]:ends[k]]`` (read 0 from 0), read at ``t_mono_ns[k]``. Per read, the
        values :meth:`feed` gives it and how many of the counted bad frames (bad checksum,
        bad length, cut short) its bytes added: the same values, counts and state as
        :meth:`feed` read by read. Runs of reads that hold only whole frames of the epoch
        layouts are framed together (``Framer.whole_reads``), the others go to :meth:`feed`.
        ``counted`` (a list) gets :attr:`counters` as they stand after each read
        (``DecoderCounters.values``), as feeding the reads one by one leaves them, though the
        framer counts a run of whole reads at once."""
        out: list[tuple[list, int]] = []
        c = self.counters
        k, n = 0, len(ends)
        while k < n:
            unknown: list[int] | None = None if counted is None else []
            at = (ends[k - 1] if k else 0, c.bytes_in, c.frames_ubx, c.unknown_messages, 0, 0)
            for r, frames in enumerate(self.framer.whole_reads(data, ends, t_mono_ns, k, unknown)):
                vals: list = []
                t = int(t_mono_ns[k])
                if self.emit_raw and ends[k] > (ends[k - 1] if k else 0):
                    vals.append(RawBytes(t, bytes(data[ends[k - 1] if k else 0:ends[k]]), self.source))
                try:
                    for frame in frames:
                        self._on_frame(frame, vals)
                except Exception:  # noqa: BLE001 - as feed: nothing leaves the decoder
                    log.exception("GNSS decoder internal error; buffer dropped")
                    c.parse_errors += 1
                    self._reset_framer()
                out.append((vals, 0))
                if counted is not None:
                    at = _counted_after(c, at, ends[k], len(frames), unknown[r], counted)
                k += 1
            if k < n:
                bad0 = c.bad_checksum + c.bad_length + c.truncated
                vals = self.feed(data[ends[k - 1] if k else 0:ends[k]], t_mono_ns[k])
                out.append((vals, c.bad_checksum + c.bad_length + c.truncated - bad0))
                if counted is not None:
                    counted.append(c.values())
                k += 1
        return out

    def flush(self, t_mono_ns: int = 0) -> list:
        """End of stream: count a pending partial frame, emit a pending epoch."""
        out: list = []
        try:
            for frame in self.framer.flush(int(t_mono_ns)):
                self._on_frame(frame, out)
            self._emit_ubx(out, t_mono_ns)
            self._emit_nmea(out, t_mono_ns, force=True)
        except Exception:  # noqa: BLE001
            log.exception("GNSS decoder internal error at flush")
            self.counters.parse_errors += 1
            self._reset_framer()
        return out

    def _reset_framer(self) -> None:
        skipped = len(self.framer._buf)
        self.counters.skipped_bytes += skipped
        self.framer = Framer(self.counters, parse_rtcm=self.framer.parse_rtcm, ubx_only=self._ubx_only,
                             layouts=self._layouts)

    # -- dispatch ---------------------------------------------------------
    def _on_frame(self, frame: Frame, out: list) -> None:
        self.last_message_t_mono_ns = frame.t_mono_ns
        if self._frame_hooks:
            for hook in self._frame_hooks:
                try:
                    hook(frame)
                except Exception:  # noqa: BLE001 - a hook must not break the stream
                    log.exception("GNSS frame hook failed")
        protocol = frame.protocol
        if protocol == "UBX":
            self._on_ubx(frame, out)
        elif protocol == "NMEA":
            self._on_nmea(frame, out)

    def _on_ubx(self, frame: Frame, out: list) -> None:
        msg, ident, t = frame.msg, frame.identity, frame.t_mono_ns
        if ident == "NAV-PVT":
            self._stream_has_pvt = True
            if self._ubx_itow is not None and self._ubx_itow != msg.iTOW:
                self._emit_ubx(out, t)
            self._ubx_itow, self._pvt = msg.iTOW, msg
            if self._hp is not None or not self._stream_has_hp:
                self._emit_ubx(out, t)
        elif ident == "NAV-HPPOSLLH":
            self._stream_has_hp = True
            if self._ubx_itow is not None and self._ubx_itow != msg.iTOW:
                self._emit_ubx(out, t)
            self._ubx_itow, self._hp = msg.iTOW, msg
            if self._pvt is not None:
                self._emit_ubx(out, t)
        elif ident == "NAV-EOE":
            if self._ubx_itow == msg.iTOW:
                self._emit_ubx(out, t)
        elif ident == "NAV-TIMEGPS":
            if msg.weekValid:
                self._week = int(msg.week)
            self._set_leap(int(msg.leapS), bool(msg.leapSValid), t, out)
        elif ident == "NAV-TIMELS":
            self._set_leap(int(msg.currLs), bool(msg.validCurrLs), t, out)
        elif ident == "TIM-TP":
            self._on_timtp(msg, t, out)

    def _set_leap(self, leap_s: int, valid: bool, t: int, out: list) -> None:
        if valid:
            self.leap_s = leap_s
            self.leap_s_from_receiver = True
        out.append(LeapSeconds(t, leap_s, valid))

    def _on_timtp(self, msg, t: int, out: list) -> None:
        # towSubMS comes scaled to ms by pyubx2 (2^-32 ms units on the wire).
        tow_ns = int(msg.towMS) * 1_000_000 + int(round(float(msg.towSubMS) * 1e6))
        t_pulse = int(msg.week) * WEEK_NS + tow_ns
        if getattr(msg, "timeBase", 0) == 1:  # pulse time given in UTC: make it GPS
            t_pulse += self.leap_s * NS_PER_S
        q = None if getattr(msg, "qErrInvalid", 0) else int(msg.qErr)
        self.counters.time_pulses += 1
        out.append(TimePulse(t, t_pulse, q))

    def _midnight_gps_ns(self, year: int, month: int, day: int) -> int | None:
        """GPS time of the UTC day's start (None: no such date), kept for the day: a
        datetime per epoch was a tenth of an epoch's decoding. The same sum as
        gps_ns_from_utc of the whole instant (a datetime has no 23:59:60)."""
        key = (year, month, day, self.leap_s)
        if self._midnight_key != key:
            try:
                self._midnight_ns = gps_ns_from_utc(dt.datetime(year, month, day), self.leap_s)
            except ValueError:
                self._midnight_ns = None
            self._midnight_key = key
        return self._midnight_ns

    def _week_for(self, pvt) -> int | None:
        """GPS week of a NAV-PVT: from NAV-TIMEGPS, else from the PVT's own UTC date."""
        if getattr(pvt, "validDate", 0) and getattr(pvt, "validTime", 0):
            key = (pvt.year, pvt.month, pvt.day, self.leap_s)
            midnight_ns = self._midnight_ns if key == self._midnight_key else self._midnight_gps_ns(*key[:3])
            hour, minute, second = pvt.hour, pvt.min, pvt.second
            if midnight_ns is not None and 0 <= hour < 24 and 0 <= minute < 60 and 0 <= second < 60:
                approx_ns = midnight_ns + ((hour * 60 + minute) * 60 + second) * NS_PER_S + int(pvt.nano)
                # the week whose start puts iTOW nearest the UTC-derived time
                return int(round((approx_ns - pvt.iTOW * 1_000_000) / WEEK_NS))
        return self._week

    def _emit_ubx(self, out: list, t_mono_ns: int) -> None:
        pvt, hp = self._pvt, self._hp
        self._ubx_itow, self._pvt, self._hp = None, None, None
        if pvt is None:
            return  # HPPOSLLH without NAV-PVT carries no fix type: not a fix
        week = self._week_for(pvt)
        if week is None:
            self.counters.untimed_epochs += 1
            return
        t_gps = week * WEEK_NS + int(pvt.iTOW) * 1_000_000
        if t_gps == self._last_fix_t_gps_ns:
            self.counters.duplicate_epochs += 1  # the same epoch sent again
            return
        self._last_fix_t_gps_ns = t_gps
        fix = _fix_type_pvt(pvt, self.counters)
        use_hp = hp is not None and hp.iTOW == pvt.iTOW and not getattr(hp, "invalidLlh", 0)
        src = "NAV-PVT+NAV-HPPOSLLH" if use_hp else "NAV-PVT"
        p = hp if use_hp else pvt
        age = _CORR_AGE_S.get(int(getattr(pvt, "lastCorrectionAge", 0) or 0))
        self.counters.fixes += 1
        # positionally, in GnssFix's field order (a keyword call costs a third more)
        out.append(GnssFix(t_gps, int(t_mono_ns), fix, float(p.height) * 1e-3, float(p.vAcc) * 1e-3,
                           float(p.hMSL) * 1e-3, float(p.lat), float(p.lon), float(p.hAcc) * 1e-3,
                           int(pvt.numSV), age, src))

    # -- NMEA ---------------------------------------------------------------
    def _on_nmea(self, frame: Frame, out: list) -> None:
        msg, t = frame.msg, frame.t_mono_ns
        mid = msg.msgID
        if any(not hasattr(msg, f) for f in _NMEA_FIELDS.get(mid, ())):
            # pynmeagps sets an attribute only for the fields a sentence has:
            # a short one (bytes lost whose XOR is 0, so the checksum still
            # holds) would raise AttributeError below and cost the buffer.
            self.counters.parse_errors += 1
            return
        if mid == "ZDA":
            if msg.year and msg.month and msg.day and isinstance(msg.time, dt.time):
                try:
                    self._date = dt.date(int(msg.year), int(msg.month), int(msg.day))
                    self._date_tod = msg.time
                except ValueError:
                    pass
        elif mid == "RMC":
            if isinstance(getattr(msg, "date", None), dt.date) and isinstance(msg.time, dt.time):
                self._date, self._date_tod = msg.date, msg.time
        elif mid == "GGA":
            if not isinstance(msg.time, dt.time):
                return
            if self._gga is not None and self._nmea_tod != msg.time:
                self._emit_nmea(out, t, force=True)
            self._nmea_tod, self._gga = msg.time, msg
            if self._gst is not None and self._gst.time != msg.time:
                self._gst = None
        elif mid == "GST":
            self._stream_has_gst = True
            if isinstance(msg.time, dt.time):
                if self._gga is not None and self._nmea_tod != msg.time:
                    self._emit_nmea(out, t, force=True)
                self._gst = msg
        else:
            return
        self._emit_nmea(out, t, force=False)

    def _nmea_datetime(self, tod: dt.time) -> dt.datetime | None:
        if self._date is None or self._date_tod is None:
            return None
        day = self._date
        sec = lambda x: x.hour * 3600 + x.minute * 60 + x.second  # noqa: E731
        d = sec(tod) - sec(self._date_tod)
        if d < -43_200:  # the GGA is past midnight of the known date
            day += dt.timedelta(days=1)
        elif d > 43_200:
            day -= dt.timedelta(days=1)
        return dt.datetime.combine(day, tod.replace(tzinfo=None))

    def _emit_nmea(self, out: list, t_mono_ns: int, force: bool) -> None:
        gga = self._gga
        if gga is None:
            return
        gst = self._gst if (self._gst is not None and self._gst.time == self._nmea_tod) else None
        when = self._nmea_datetime(self._nmea_tod)
        complete = when is not None and (gst is not None or not self._stream_has_gst)
        if not (complete or force):
            return
        self._gga, self._gst, self._nmea_tod = None, None, None
        if self._stream_has_pvt:
            return  # the same epoch comes as NAV-PVT, with more in it: one fix per epoch
        if when is None:
            self.counters.untimed_epochs += 1
            return
        quality = int(gga.quality) if gga.quality != "" else 0
        fix = FixType.from_gga_quality(quality)
        alt, sep = _float_or_none(gga.alt), _float_or_none(gga.sep)
        height = alt + sep if (alt is not None and sep is not None) else (alt if alt is not None else float("nan"))
        if alt is None:
            fix = FixType.NONE
        src = "GGA+GST" if gst is not None else "GGA"
        self.counters.fixes += 1
        out.append(GnssFix(
            t_gps_ns=gps_ns_from_utc(when, self.leap_s), t_mono_ns=int(t_mono_ns),
            fix_type=fix, height_m=height,
            sigma_v_m=_float_or_none(gst.stdAlt) if gst is not None else None,
            height_msl_m=alt, lat_deg=_float_or_none(gga.lat), lon_deg=_float_or_none(gga.lon),
            sigma_h_m=(None if gst is None or _float_or_none(gst.stdLat) is None
                       or _float_or_none(gst.stdLong) is None
                       else (float(gst.stdLat) ** 2 + float(gst.stdLong) ** 2) ** 0.5),
            num_sats=int(gga.numSV) if gga.numSV != "" else None,
            correction_age_s=_float_or_none(gga.diffAge), source=src))


class ReadAheadDecoder:
    """A :class:`StreamDecoder` over reads known in advance (a recording's, replayed), decoded
    ``block`` reads at a time (:meth:`StreamDecoder.feed_reads`: ~half the CPU of feeding them
    one by one, 0.12 against 0.23 s for a 600 s recording's 5960 reads), handed on read by read.

    ``feed(data, t_mono_ns)`` takes the reads in their order and gives each the values
    ``decoder.feed`` gives it; :attr:`counters` are the decoder's as they stood after the last
    read handed on (not after the block decoded ahead). ``reads``: the [(t_mono_ns, bytes)] to
    come, in order. A read out of that order is a ValueError (the decoder is ahead of it)."""

    def __init__(self, decoder: StreamDecoder, reads: Sequence[tuple[int, bytes]], block: int = 256):
        if block < 1:
            raise ValueError(f"ReadAheadDecoder: block must be >= 1 reads (got {block})")
        self.decoder = decoder
        self._reads = reads
        self._block = int(block)
        self._next = 0  # the first read not decoded yet
        self._ready: list[tuple[list, tuple[int, ...]]] = []  # the block decoded: values, counters after
        self._at = 0  # the next of _ready to hand on
        self._counted = decoder.counters.values()

    @property
    def counters(self) -> DecoderCounters:
        return DecoderCounters(*self._counted)

    def feed(self, data: bytes, t_mono_ns: int) -> list:
        if self._at == len(self._ready):
            self._decode_block()
        i = self._next - len(self._ready) + self._at
        t, expected = self._reads[i]
        if t != t_mono_ns or (data is not expected and data != expected):
            raise ValueError(f"ReadAheadDecoder: read {i} at {t_mono_ns} ns is not the read decoded for it "
                             f"(at {t} ns): the reads must come in the order given")
        vals, self._counted = self._ready[self._at]
        self._at += 1
        return vals

    def _decode_block(self) -> None:
        part = self._reads[self._next:self._next + self._block]
        if not part:
            raise ValueError(f"ReadAheadDecoder: a read past the {len(self._reads)} given")
        ends, t_mono, at = [], [], 0
        for t, d in part:
            at += len(d)
            ends.append(at)
            t_mono.append(t)
        counted: list[tuple[int, ...]] = []
        vals = self.decoder.feed_reads(b"".join(d for _t, d in part), ends, t_mono, counted)
        self._ready = [(v, c) for (v, _bad), c in zip(vals, counted)]
        self._at = 0
        self._next += len(part)


def decode_bytes(data: bytes, chunk: int = 4096, t_mono_ns: int = 0,
                 **kwargs) -> tuple[list, DecoderCounters]:
    """Decode a whole capture (for tests, replay and tools); RawBytes left out."""
    dec = StreamDecoder(emit_raw=False, **kwargs)
    out: list = []
    for i in range(0, len(data), chunk):
        out += dec.feed(data[i:i + chunk], t_mono_ns)
    out += dec.flush(t_mono_ns)
    return out, dec.counters
