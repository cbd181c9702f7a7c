"""Golden tests of the GNSS decoder on real captures (tests/data/gnss, copied
from ../shared/data/gnss; see its README for where each file comes from).

gpsd's ``.chk`` files are an independent answer: its decoder's JSON output
for the same bytes. pyubx2's own stream reader is a second one for the
framing of clean captures.
"""
from __future__ import annotations

import datetime as dt
import io
import json
import random
from pathlib import Path

import pytest
from pyubx2 import UBXMessage, UBXReader

from drivers.gnss.decode import StreamDecoder, decode_bytes
from drivers.gnss.framer import DecoderCounters, Framer, strip_gpsd_header
from drivers.types import FixType, GnssFix, LeapSeconds, RawBytes, TimePulse
from timesync.gpstime import gps_to_unix_ns

DATA = Path(__file__).resolve().parents[1] / "data" / "gnss"
CAPTURES = sorted(p.name for p in DATA.iterdir() if not p.name.endswith(".chk"))
CHECKED = ["ublox-zed-f9p-hp.log", "ublox-zed-f9p-rtk.log", "nmea-rtk.log"]


def load(name: str) -> bytes:
    return strip_gpsd_header((DATA / name).read_bytes())


def fixes_of(values) -> list[GnssFix]:
    return [v for v in values if isinstance(v, GnssFix)]


def gpsd_tpvs(name: str) -> list[dict]:
    out = []
    for line in (DATA / (name + ".chk")).read_text().splitlines():
        if line.startswith('{"class":"TPV"') and '"time"' in line:
            out.append(json.loads(line))
    return out


def iso_to_utc_ns(s: str) -> int:
    t = dt.datetime.fromisoformat(s.replace("Z", "+00:00"))
    return int(t.timestamp()) * 1_000_000_000 + t.microsecond * 1000


def gpsd_fix_type(tpv: dict) -> FixType:
    """gpsd's mode/status (gps.h STATUS_*) in our terms."""
    if tpv["mode"] < 3:
        return FixType.NONE
    return {2: FixType.DGPS, 3: FixType.RTK_FIXED, 4: FixType.RTK_FLOAT}.get(
        tpv.get("status", 1), FixType.SINGLE)


def test_every_capture_is_copied():
    shared = Path("/work/shared/data/gnss")
    if shared.is_dir():
        assert sorted(p.name for p in shared.iterdir()) == sorted(p.name for p in DATA.iterdir())
    assert len(CAPTURES) == 15


@pytest.mark.parametrize("epochs_only", [False, True], ids=["live", "reprocess"])
@pytest.mark.parametrize("name", CHECKED)
def test_decoder_gives_gpsds_answers(name, epochs_only):
    # the re-processing decoder (epochs_only: only the epoch messages parsed) must give them too
    values, counters = decode_bytes(load(name), epochs_only=epochs_only)
    fixes = fixes_of(values)
    leaps = [v.leap_s for v in values if isinstance(v, LeapSeconds) and v.valid]
    leap_s = leaps[-1] if leaps else 18
    ours = {gps_to_unix_ns(f.t_gps_ns, leap_s): f for f in fixes}
    tpvs = gpsd_tpvs(name)
    assert len(tpvs) >= 9
    for tpv in tpvs:
        fix = ours.get(iso_to_utc_ns(tpv["time"]))
        assert fix is not None, f"{name}: no fix at gpsd's {tpv['time']}"
        # gpsd prints heights rounded to 1 mm (sometimes 0.1 mm)
        assert fix.height_m == pytest.approx(tpv["altHAE"], abs=5.1e-4), tpv["time"]
        assert fix.height_msl_m == pytest.approx(tpv["altMSL"], abs=5.1e-4), tpv["time"]
        assert fix.fix_type == gpsd_fix_type(tpv), tpv["time"]
        if "epv" in tpv:
            assert fix.sigma_v_m == pytest.approx(tpv["epv"], abs=5.1e-4)
        if "dgpsAge" in tpv:
            assert fix.correction_age_s == pytest.approx(tpv["dgpsAge"])
        if "leapseconds" in tpv:
            assert leap_s == tpv["leapseconds"]
    # gpsd skips at most the first epoch (it has no time for it yet)
    assert len(tpvs) <= len(fixes) <= len(tpvs) + 1
    assert counters.bad_checksum == counters.truncated == counters.parse_errors == 0


@pytest.mark.parametrize("name", CAPTURES)
def test_epochs_only_decoder_gives_the_same_values(name):
    """Parsing only the epoch messages changes no value out, nor what is counted as bad."""
    full, c_full = decode_bytes(load(name), chunk=997)
    light, c_light = decode_bytes(load(name), chunk=997, epochs_only=True)
    assert light == full
    for k in ("bad_checksum", "bad_length", "truncated", "garbage_bytes", "skipped_bytes", "fixes",
              "time_pulses", "frames_ubx", "frames_nmea"):
        assert getattr(c_light, k) == getattr(c_full, k), k


def test_hppos_gives_tenth_mm_height():
    fixes = fixes_of(decode_bytes(load("ublox-zed-f9p-hp.log"))[0])
    # the first epoch comes before the stream has shown an HPPOSLLH
    assert all(f.source == "NAV-PVT+NAV-HPPOSLLH" for f in fixes[1:])
    # the 0.1 mm digit is there (NAV-PVT alone has whole mm)
    assert any(round(f.height_m * 1e4) % 10 for f in fixes)


@pytest.mark.parametrize("name", CAPTURES)
def test_framer_finds_the_frames_pyubx2s_reader_finds(name):
    """On every capture, the frames found equal pyubx2's own stream reader's.

    (On nav_pvt_corrupted, BADCK2 and nmeabadck pyubx2 drops the same frames.)
    """
    data = load(name)
    ref = [raw for raw, _ in UBXReader(io.BytesIO(data), protfilter=7, quitonerror=0)]
    chunks = (1, 7, 4096) if len(data) < 40_000 else (61, 4096)
    for chunk in chunks:  # the chunking of reads must not matter
        fr = Framer()
        mine = []
        for i in range(0, len(data), chunk):
            mine += [f.raw for f in fr.feed(data[i:i + chunk], i)]
        mine += [f.raw for f in fr.flush()]
        assert mine == ref, (name, chunk)
        assert fr.counters.skipped_bytes == len(data) - sum(map(len, ref))


@pytest.mark.parametrize("name", CAPTURES)
def test_every_capture_decodes_without_exception(name):
    values, c = decode_bytes(load(name), chunk=97)
    assert c.bytes_in == len(load(name))
    assert c.frames_ubx + c.frames_nmea + c.frames_rtcm > 0
    for f in fixes_of(values):
        assert f.t_gps_ns > 1_000_000_000 * 86400 * 365 * 20  # after 2000: a real date
        assert isinstance(f.fix_type, FixType)


def test_badck2_rejects_exactly_the_bad_frame():
    _, c = decode_bytes(load("pygpsdata-BADCK2.log"))
    assert c.bad_checksum == 1
    assert c.skipped_bytes == 532  # the one frame with a bad checksum
    assert c.frames_ubx == 25
    assert c.truncated == c.garbage_bytes == 0


def test_nmeabadck_rejects_lines_one_and_three():
    data = load("pygpsdata-nmeabadck.log")
    lines = data.splitlines(keepends=True)
    fr = Framer()
    good = list(fr.feed(data, 0)) + list(fr.flush())
    assert [f.raw for f in good] == [lines[1]]
    assert fr.counters.bad_checksum == 2
    assert fr.counters.skipped_bytes == len(lines[0]) + len(lines[2])


def test_corrupted_nav_pvt_stream():
    """Frame 2 has a corrupt length (0x5c5c), frame 3 is cut off by the end of file."""
    values, c = decode_bytes(load("nav_pvt_corrupted.ubx"))
    assert len(fixes_of(values)) == 1
    assert c.bad_length == 1 and c.truncated == 1
    assert c.skipped_bytes == 296 - 100


def test_corrupt_length_does_not_swallow_following_frames():
    data = load("nav_pvt_corrupted.ubx")
    good = data[:100]
    # pyubx2's reader would wait for 23 kB here; we must find the good frame after it
    values, c = decode_bytes(data[100:200] + good + good)
    assert len(fixes_of(values)) == 1  # same iTOW twice: one epoch
    assert c.frames_ubx == 2 and c.bad_length == 1


# NAV-PVT fixType x carrSoln as u-blox's interface description defines them.
FIX_TABLE = {
    (0, 0): FixType.NONE, (1, 0): FixType.NONE, (2, 0): FixType.NONE,
    (3, 0): FixType.DGPS, (4, 0): FixType.DGPS,
    (0, 1): FixType.NONE, (1, 1): FixType.NONE, (2, 1): FixType.NONE,
    (3, 1): FixType.RTK_FLOAT, (4, 1): FixType.RTK_FLOAT,
    (0, 3): FixType.NONE, (1, 3): FixType.NONE, (2, 3): FixType.NONE,
    (3, 3): FixType.DGPS, (4, 3): FixType.DGPS,  # 3 is reserved: no carrier solution
}


def test_fix_types_and_reserved_carrsoln():
    data = load("nav_pvt_fix_type.ubx")
    got = []
    for raw, msg in UBXReader(io.BytesIO(data)):
        dec = StreamDecoder(emit_raw=False)
        (fix,) = fixes_of(dec.feed(raw, 0) + dec.flush())
        key = (msg.fixType, msg.carrSoln)
        expected = FIX_TABLE[key] if msg.diffSoln else (
            FixType.SINGLE if FIX_TABLE[key] == FixType.DGPS else FIX_TABLE[key])
        assert fix.fix_type == expected, key
        got.append(dec.counters.reserved_values)
    assert sum(got) == 2  # the two 3D-capable fixes carrying carrSoln 3


def _pvt(itow_ms: int, carr: int = 2, height_mm: int = 10_000, **kw) -> bytes:
    return UBXMessage("NAV", "NAV-PVT", 0, iTOW=itow_ms, year=2026, month=1, day=8,
                      hour=11, min=46, second=22, validDate=1, validTime=1, fixType=3,
                      gnssFixOk=1, diffSoln=1, carrSoln=carr, numSV=21, height=height_mm,
                      hMSL=height_mm - 40_000, vAcc=14, hAcc=10, **kw).serialize()


def _hp(itow_ms: int) -> bytes:
    return UBXMessage("NAV", "NAV-HPPOSLLH", 0, iTOW=itow_ms, height=10_001, _HPheight=0.35,
                      hMSL=-29_999, _HPhMSL=0.35, vAcc=14.25, hAcc=10.15).serialize()  # pyubx2 truncates value/scale


def test_rtk_fixed_and_hppos_epoch_assembly():
    itow = 388_000_050
    dec = StreamDecoder()
    # Until the stream has shown an HPPOSLLH, NAV-PVT alone makes the fix.
    (first,) = fixes_of(dec.feed(_pvt(itow), 5))
    assert first.source == "NAV-PVT" and first.height_m == pytest.approx(10.0)
    assert fixes_of(dec.feed(_hp(itow), 6)) == []
    # From now on the epoch waits for its HPPOSLLH, fed here in two reads.
    hp = _hp(itow + 50)
    assert fixes_of(dec.feed(_pvt(itow + 50), 7)) == []
    assert fixes_of(dec.feed(hp[:10], 8)) == []
    (fix,) = fixes_of(dec.feed(hp[10:], 9))
    assert fix.source == "NAV-PVT+NAV-HPPOSLLH"
    assert fix.fix_type == FixType.RTK_FIXED
    assert fix.height_m == pytest.approx(10.0013, abs=1e-9)
    assert fix.height_msl_m == pytest.approx(-29.9987, abs=1e-9)
    assert fix.sigma_v_m == pytest.approx(0.0142)
    assert fix.num_sats == 21
    assert fix.t_mono_ns == 9  # the read that completed the epoch
    assert divmod(fix.t_gps_ns, 604_800 * 10**9) == (2400, (itow + 50) * 10**6)


def test_epoch_without_its_hppos_is_emitted_at_the_next_epoch():
    dec = StreamDecoder(emit_raw=False)
    dec.feed(_pvt(1000) + _hp(1000), 1)
    assert fixes_of(dec.feed(_pvt(1050), 2)) == []
    (late,) = fixes_of(dec.feed(_pvt(1100), 3))
    assert late.source == "NAV-PVT" and late.t_gps_ns % 10**9 == 50_000_000


def test_time_pulse_and_leap_seconds():
    tp = UBXMessage("TIM", "TIM-TP", 0, towMS=389_000_000, towSubMS=0, qErr=-1234,
                    week=2400).serialize()
    tg = UBXMessage("NAV", "NAV-TIMEGPS", 0, iTOW=388_999_000, week=2400, leapS=18,
                    towValid=1, weekValid=1, leapSValid=1).serialize()
    bad = UBXMessage("NAV", "NAV-TIMEGPS", 0, iTOW=388_999_000, week=2400, leapS=17,
                     towValid=1, weekValid=1, leapSValid=0).serialize()
    dec = StreamDecoder(leap_s=16, emit_raw=False)
    out = dec.feed(bad, 1)
    assert out == [LeapSeconds(1, 17, False)] and dec.leap_s == 16  # invalid: not adopted
    out = dec.feed(tg + tp, 2)
    assert out[0] == LeapSeconds(2, 18, True) and dec.leap_s == 18
    assert out[1] == TimePulse(2, 2400 * 604_800 * 10**9 + 389_000_000 * 10**6, -1234)


def test_garbage_and_truncation_never_raise_and_are_counted():
    rng = random.Random(3)
    clean = load("ublox-zed-f9p-hp.log")
    ref_fixes = len(fixes_of(decode_bytes(clean)[0]))
    noisy = bytearray()
    for i in range(0, len(clean), 300):
        noisy += clean[i:i + 300]
        noisy += bytes(rng.randrange(256) for _ in range(rng.randrange(0, 40)))
    values, c = decode_bytes(bytes(noisy), chunk=61)
    assert c.skipped_bytes >= len(noisy) - len(clean)
    assert len(fixes_of(values)) >= ref_fixes // 2  # most epochs survive
    # pure noise: nothing decoded, every byte accounted for, no exception
    noise = bytes(rng.randrange(256) for _ in range(20000))
    fr = Framer()
    frames = list(fr.feed(noise, 0)) + list(fr.flush())
    assert fr.counters.skipped_bytes == len(noise) - sum(len(f.raw) for f in frames)
    assert fixes_of(decode_bytes(noise)[0]) == []


def test_wrong_baud_rate_garbage_is_counted_as_garbage():
    # What 115200 baud bytes look like read at 9600: mostly 0x00/0x80/0xf8-ish noise.
    noise = bytes([0x00, 0x80, 0xF8, 0xFE, 0xE0, 0x78] * 500)
    good = load("nmea-rtk.log")[:2000]
    values, c = decode_bytes(noise + good)
    assert c.garbage_bytes >= len(noise)
    assert len(fixes_of(values)) >= 5


def test_unknown_messages_counted():
    from pyubx2 import calc_checksum
    body = b"\x01\x77\x02\x00\x01\x02"  # NAV class, an id u-blox has not defined
    unknown = b"\xb5\x62" + body + calc_checksum(body)
    nmea = b"$GPXYZ,1,2*"
    cs = 0
    for b in nmea[1:-1]:
        cs ^= b
    nmea += b"%02X\r\n" % cs
    _, c = decode_bytes(unknown + nmea)
    assert c.unknown_messages == 2
    assert c.skipped_bytes == 0


def test_nmea_epoch_uses_gst_and_zda():
    values, c = decode_bytes(load("ublox-zed-f9p-nmea.log"))
    fixes = fixes_of(values)
    assert len(fixes) == 29  # README: 29 epochs
    assert all(f.fix_type == FixType.SINGLE for f in fixes)
    assert all(f.source == "GGA+GST" for f in fixes[1:])
    assert fixes[1].sigma_v_m is not None and fixes[1].sigma_v_m > 0
    # consecutive epochs one second apart in GPS time
    dts = {b.t_gps_ns - a.t_gps_ns for a, b in zip(fixes, fixes[1:])}
    assert dts == {1_000_000_000}
    # 2019-04-12 00:39:56 UTC + 18 s
    first = dt.datetime(2019, 4, 12, 0, 39, 56, tzinfo=dt.timezone.utc)
    assert gps_to_unix_ns(fixes[0].t_gps_ns, 18) == int(first.timestamp()) * 10**9


def test_rtcm_frames_counted_in_base_station_capture():
    _, c = decode_bytes(load("pygpsdata-rtcm3.log"))
    assert c.frames_rtcm == 1106
    assert c.bad_checksum == 0


def test_raw_bytes_pass_through_exactly():
    data = load("pygpsdata-MIXED.log")
    dec = StreamDecoder()
    raws = []
    for i in range(0, len(data), 333):
        raws += [v for v in dec.feed(data[i:i + 333], i) if isinstance(v, RawBytes)]
    assert b"".join(r.data for r in raws) == data
    assert [r.t_mono_ns for r in raws] == list(range(0, len(data), 333))


def test_fuzz_framer_and_decoder_never_raise():
    """Frames cut, spliced and bit-flipped, NMEA-like junk lines: counted, never raised."""
    rng = random.Random(11)
    pieces = [load(n) for n in ("pygpsdata-MIXED.log", "ublox-zed-f9p-hp.log",
                                "nmea-rtk.log", "pygpsdata-rtcm3.log")]
    junk = [b"$GPGGA,junk\r\n", b"$\r\n", b"$GP*ZZ\r\n", b"\xb5\x62\x01", b"\xd3\x00\x05ab",
            b"$PUBX,00*00\r\n", b"$GNGGA,999999.99,,,,,9,,,,,,,,*\r\n"]
    for round_ in range(20):
        buf = bytearray()
        for _ in range(30):
            src = rng.choice(pieces)
            i = rng.randrange(len(src))
            buf += src[i:i + rng.randrange(1, 400)]
            if rng.random() < 0.3:
                buf += rng.choice(junk)
        for _ in range(rng.randrange(20)):
            buf[rng.randrange(len(buf))] ^= 1 << rng.randrange(8)
        data = bytes(buf)
        fr = Framer()
        frames = list(fr.feed(data, 0)) + list(fr.flush())
        assert fr.counters.skipped_bytes == len(data) - sum(len(f.raw) for f in frames)
        dec = StreamDecoder(emit_raw=False)
        for i in range(0, len(data), 13):
            dec.feed(data[i:i + 13], i)
        dec.flush()
        assert dec.counters.bytes_in == len(data)


def test_nav_pvt_week_from_its_utc_date_as_a_datetime_gives_it():
    """The week of a NAV-PVT from its own date (the day's start kept) equals the datetime sum."""
    from types import SimpleNamespace

    from timesync.gpstime import WEEK_NS, gps_ns_from_utc

    dec = StreamDecoder()
    dec._week = 1234  # NAV-TIMEGPS's, for a PVT whose date is no date
    rng = random.Random(11)
    dates = [(2026, 12, 18), (2026, 12, 19), (2024, 2, 29), (2023, 2, 29), (2026, 2, 30), (0, 1, 1),
             (10000, 1, 1), (2026, 13, 1)]
    for _ in range(400):
        y, mo, d = rng.choice(dates)
        h, mi, s = rng.choice([0, 23, 24, 25]), rng.choice([0, 59, 60]), rng.choice([0, 59, 60])
        itow = rng.randrange(0, 604_800_000)
        pvt = SimpleNamespace(validDate=1, validTime=1, year=y, month=mo, day=d, hour=h, min=mi, second=s,
                              nano=rng.randrange(-500_000, 500_000), iTOW=itow)
        try:
            approx = gps_ns_from_utc(dt.datetime(y, mo, d, h, mi, s), dec.leap_s) + pvt.nano
            want = int(round((approx - itow * 1_000_000) / WEEK_NS))
        except ValueError:
            want = 1234
        assert dec._week_for(pvt) == want, (y, mo, d, h, mi, s)


def _reads_of(data: bytes, rng: random.Random, aligned: bool) -> list[bytes]:
    """The capture cut into reads: at frame boundaries, 1-4 frames a read (what a receiver's reads
    hold), or at random lengths."""
    if not aligned:
        out, i = [], 0
        while i < len(data):
            n = rng.randrange(1, 600)
            out.append(data[i:i + n])
            i += n
        return out
    fr = Framer()
    spans, at = [], 0
    for f in list(fr.feed(data, 0)) + list(fr.flush()):
        at = data.index(f.raw, at)
        spans.append((at, at + len(f.raw)))
        at += len(f.raw)
    out, prev, k = [], 0, 0
    while k < len(spans):
        k = min(len(spans), k + rng.randrange(1, 5))
        out.append(data[prev:spans[k - 1][1]])  # (garbage between frames goes with the next read)
        prev = spans[k - 1][1]
    return out + ([data[prev:]] if prev < len(data) else [])


def _read_by_read(dec, reads) -> list:
    """What ``feed`` gives each read (read k at time k), and how many bad frames it added:
    what ``feed_reads`` must give."""
    out = []
    for t, chunk in enumerate(reads):
        c = dec.counters
        bad0 = c.bad_checksum + c.bad_length + c.truncated
        out.append((dec.feed(chunk, t), c.bad_checksum + c.bad_length + c.truncated - bad0))
    return out


@pytest.mark.parametrize("epochs_only", [False, True], ids=["live", "reprocess"])
@pytest.mark.parametrize("name", CAPTURES)
def test_reads_decoded_at_once_give_what_they_give_one_by_one(name, epochs_only):
    """StreamDecoder.feed_reads (the re-processing path: a block of reads framed together) gives
    each read the values and bad-frame count that feed gives it, and leaves the same counts."""
    rng = random.Random(name)
    data = load(name)
    for aligned in (True, False):
        reads = _reads_of(data, rng, aligned)
        one = StreamDecoder(epochs_only=epochs_only)
        want = _read_by_read(one, reads)
        want_end = one.flush()
        many = StreamDecoder(epochs_only=epochs_only)
        got = []
        for lo in range(0, len(reads), 37):  # in blocks, as re-processing hands them on
            block = reads[lo:lo + 37]
            ends = [sum(map(len, block[:j + 1])) for j in range(len(block))]
            got += many.feed_reads(b"".join(block), ends, list(range(lo, lo + len(block))))
        assert got == want, (name, aligned)
        assert many.flush() == want_end
        assert many.counters == one.counters, (name, aligned)


@pytest.mark.parametrize("name", CAPTURES)
def test_the_counters_after_each_read_of_a_block_are_those_fed_one_by_one(name):
    """feed_reads' ``counted``: the counters as they stand after each read, though a run of whole
    reads is framed (and counted) at once; and the read-ahead decoder replay uses hands on each
    read's values with the counters as they were after it."""
    from drivers.gnss.decode import ReadAheadDecoder

    rng = random.Random(name + "counted")
    reads = _reads_of(load(name), rng, True) + _reads_of(load(name), rng, False)
    one = StreamDecoder()
    want_vals, want_counts = [], []
    for t, chunk in enumerate(reads):
        want_vals.append(one.feed(chunk, t))
        want_counts.append(one.counters.values())
    many, got = StreamDecoder(), []
    for lo in range(0, len(reads), 37):
        block = reads[lo:lo + 37]
        ends = [sum(map(len, block[:j + 1])) for j in range(len(block))]
        many.feed_reads(b"".join(block), ends, list(range(lo, lo + len(block))), got)
    assert got == want_counts
    assert len(set(got)) > 1  # (the counts move)
    ahead = ReadAheadDecoder(StreamDecoder(), list(enumerate(reads)), block=29)
    for t, chunk in enumerate(reads):
        assert ahead.feed(chunk, t) == want_vals[t]
        assert ahead.counters == DecoderCounters(*want_counts[t])
    with pytest.raises(ValueError, match="past the"):
        ahead.feed(b"", len(reads))


def test_the_read_ahead_decoder_refuses_a_read_out_of_its_order():
    from drivers.gnss.decode import ReadAheadDecoder

    reads = [(10, b"$GPGGA"), (20, b",1,2")]
    ahead = ReadAheadDecoder(StreamDecoder(), reads)
    with pytest.raises(ValueError, match="not the read decoded for it"):
        ahead.feed(b",1,2", 20)
    with pytest.raises(ValueError, match="block"):
        ReadAheadDecoder(StreamDecoder(), reads, block=0)


def test_checksums_at_once_are_pyubx2s():
    from pyubx2 import calc_checksum

    from drivers.gnss.ubx_layout import checksums_ok

    rng = random.Random(5)
    data, starts, sizes, want = b"", [], [], []
    for i in range(300):
        body = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 700)))
        frame = b"\xb5\x62" + bytes([rng.randrange(256), rng.randrange(256)]) + len(body).to_bytes(2, "little") + body
        ck = bytearray(calc_checksum(frame[2:]))
        bad = rng.random() < 0.3
        if bad:
            ck[rng.randrange(2)] ^= 1 << rng.randrange(8)
        data += bytes(rng.randrange(256) for _ in range(rng.randrange(3)))  # bytes between frames
        starts.append(len(data))
        sizes.append(len(frame) + 2)
        data += frame + bytes(ck)
        want.append(not bad)
    assert checksums_ok(data, starts, sizes).tolist() == want
    assert checksums_ok(data, [], []).tolist() == []


def test_a_message_of_another_version_goes_to_pyubx2_in_a_block_as_read_by_read():
    """A NAV-HPPOSLLH of another version than the layout's is pyubx2's: feed_reads stops the block's
    framing at that read (found from its version byte, so the reads after it are framed again
    from there, not rescanned from the block's start) and gives what feed gives."""
    from pyubx2 import calc_checksum

    from drivers.gnss.framer import Framer

    data = bytearray(load("ublox-zed-f9p-hp.log"))
    at, changed = 0, 0
    while (at := data.find(b"\xb5\x62\x01\x14", at)) >= 0:
        n = 8 + int.from_bytes(data[at + 4:at + 6], "little")
        if changed % 2 == 0:  # every other one: version 1 (u-blox's layout is for 0x00)
            data[at + 6] = 1
            data[at + n - 2:at + n] = calc_checksum(bytes(data[at + 2:at + n - 2]))
        changed += 1
        at += n
    data = bytes(data)
    reads = _reads_of(data, random.Random(3), True)
    one = StreamDecoder(epochs_only=True)
    want = _read_by_read(one, reads)
    many = StreamDecoder(epochs_only=True)
    ends = [sum(map(len, reads[:j + 1])) for j in range(len(reads))]
    assert many.feed_reads(data, ends, list(range(len(reads)))) == want
    assert many.counters == one.counters
    # the framer stops at the first read holding a version-1 frame
    first_v1 = next(k for k, r in enumerate(reads) if b"\xb5\x62\x01\x14" in r
                    and r[r.index(b"\xb5\x62\x01\x14") + 6] == 1)
    assert len(Framer(ubx_only=frozenset({"NAV-HPPOSLLH"})).whole_reads(data, ends, list(range(len(reads))))) \
        <= first_v1
