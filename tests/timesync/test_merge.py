"""StreamMerger: GPS-time order with a bounded delay, late fixes fused at their
own epoch within the bound, and counted (and delivered out of order) beyond it."""
from __future__ import annotations

import numpy as np
import pytest

from timesync.errors import TimeSyncError
from timesync.merge import StreamMerger
from timesync.types import AccelRun, FixItem

MS = 1_000_000
T0 = 1_400_000_000 * 1_000_000_000


def run_of(first: int, n: int, period_ns: int = 4 * MS):
    t = T0 + (first + np.arange(n, dtype=np.int64)) * period_ns
    return t, np.arange(first, first + n, dtype=float).reshape(-1, 1)


def flatten(items):
    """(kind, t_gps_ns) of every delivered sample and fix, in delivery order."""
    out = []
    for it in items:
        if isinstance(it, AccelRun):
            out.extend(("a", int(t)) for t in it.t_gps_ns)
        else:
            out.append(("f", it.t_gps_ns))
    return out


def test_samples_and_fixes_come_out_in_gps_order_split_at_each_fix():
    m = StreamMerger(max_delay_ns=500 * MS)
    t, v = run_of(0, 100)  # 0 .. 396 ms
    m.push_accel(t, v, now_gps_ns=T0 + 420 * MS, first_index=0)
    m.push_fix(T0 + 200 * MS, "fix-200", now_gps_ns=T0 + 450 * MS)
    m.push_fix(T0 + 100 * MS, "fix-100", now_gps_ns=T0 + 460 * MS)  # out of arrival order
    out = m.pop(now_gps_ns=T0 + 1_000 * MS)  # watermark 500 ms: everything is due
    flat = flatten(out)
    assert [x for x in flat if x[0] == "f"] == [("f", T0 + 100 * MS), ("f", T0 + 200 * MS)]
    times = [x[1] for x in flat]
    assert times == sorted(times)
    # a sample at the fix's epoch goes before the fix (the filter propagates to it, then updates)
    i = flat.index(("f", T0 + 100 * MS))
    assert flat[i - 1] == ("a", T0 + 100 * MS)
    runs = [it for it in out if isinstance(it, AccelRun)]
    assert [r.first_index for r in runs] == [0, 26, 51]
    assert np.array_equal(np.concatenate([r.values for r in runs]).ravel(), np.arange(100.0))
    fixes = [it for it in out if isinstance(it, FixItem)]
    assert [f.fix for f in fixes] == ["fix-100", "fix-200"] and not any(f.late for f in fixes)


def test_nothing_is_released_before_the_delay_has_passed():
    m = StreamMerger(max_delay_ns=1_000 * MS)
    t, v = run_of(0, 50)
    m.push_accel(t, v, now_gps_ns=T0 + 200 * MS)
    assert m.pop(now_gps_ns=T0 + 900 * MS) == []
    out = m.pop(now_gps_ns=T0 + 1_100 * MS)  # watermark 100 ms
    assert flatten(out)[-1] == ("a", T0 + 100 * MS)
    assert m.stats().pending == 24  # 0 .. 100 ms (26 samples) went out


def test_a_fix_late_within_the_bound_is_still_fused_at_its_epoch():
    """NMEA ~500 ms after its epoch, RTK solutions up to 0.9 s: bound 1 s."""
    m = StreamMerger(max_delay_ns=1_000 * MS)
    out = []
    for k in range(20):  # 100 ms batches of 25 samples, popped as they come
        now = T0 + (k + 1) * 100 * MS
        t, v = run_of(25 * k, 25)
        m.push_accel(t, v, now_gps_ns=now, first_index=25 * k)
        if k >= 8:
            m.push_fix(T0 + (k - 8) * 100 * MS, k, now_gps_ns=now)  # 900 ms late
        out += m.pop(now)
    out += m.flush()
    flat = flatten(out)
    assert [x[1] for x in flat] == sorted(x[1] for x in flat)
    st = m.stats()
    assert st.fixes == 12 and st.fixes_late == 0 and st.late_fraction == 0.0
    assert st.max_lateness_ns == 900 * MS


def test_a_fix_beyond_the_bound_is_delivered_late_and_counted():
    m = StreamMerger(max_delay_ns=300 * MS)
    t, v = run_of(0, 100)
    m.push_accel(t, v, now_gps_ns=T0 + 400 * MS)
    first = m.pop(now_gps_ns=T0 + 700 * MS)  # watermark 400 ms: all samples out
    assert flatten(first)[-1][1] == int(t[-1])
    m.push_fix(T0 + 200 * MS, "late", now_gps_ns=T0 + 750 * MS)  # 550 ms after its epoch
    m.push_fix(T0 + 600 * MS, "ok", now_gps_ns=T0 + 750 * MS)
    out = m.pop(now_gps_ns=T0 + 1_000 * MS)
    assert isinstance(out[0], FixItem) and out[0].fix == "late" and out[0].late
    assert out[0].lateness_ns == 550 * MS
    assert out[1].fix == "ok" and not out[1].late
    st = m.stats()
    assert st.fixes == 2 and st.fixes_late == 1 and st.late_fraction == 0.5


def test_a_batch_behind_the_watermark_is_delivered_late():
    m = StreamMerger(max_delay_ns=100 * MS)
    t, v = run_of(0, 50)  # 0 .. 196 ms
    m.push_accel(t[:25], v[:25], now_gps_ns=T0 + 100 * MS)
    m.pop(now_gps_ns=T0 + 200 * MS)  # watermark 100 ms
    m.push_accel(t[25:], v[25:], now_gps_ns=T0 + 400 * MS, first_index=25)  # held back upstream
    out = m.pop(now_gps_ns=T0 + 400 * MS)
    assert out[0].late and out[0].first_index == 25 and len(out[0]) == 1  # the 100 ms sample
    assert not out[1].late and out[1].first_index == 26
    assert m.stats().accel_samples_late == 1


def test_a_run_overlapping_the_previous_one_goes_out_late_not_misordered():
    m = StreamMerger(max_delay_ns=0)
    m.push_accel(np.array([10, 20], dtype=np.int64), np.zeros((2, 1)), now_gps_ns=5)
    m.push_accel(np.array([15, 30], dtype=np.int64), np.ones((2, 1)), now_gps_ns=6, first_index=2)
    out = m.pop(now_gps_ns=40)
    assert out[0].late and out[0].t_gps_ns.tolist() == [15]
    assert [int(t) for r in out[1:] for t in r.t_gps_ns] == [10, 20, 30]
    assert m.stats().accel_samples_late == 1


def test_gap_is_carried_with_the_run_after_it():
    m = StreamMerger(max_delay_ns=0)
    t, v = run_of(40, 10)
    m.push_accel(t, v, now_gps_ns=int(t[-1]), first_index=40, gap_before=7)
    out = m.pop(int(t[-1]))
    assert out[0].gap_before == 7 and out[0].first_index == 40


def test_now_going_backwards_does_not_undeliver():
    m = StreamMerger(max_delay_ns=0)
    t, v = run_of(0, 10)
    m.push_accel(t, v, now_gps_ns=int(t[-1]))
    assert len(flatten(m.pop(int(t[-1])))) == 10
    assert m.pop(int(t[0])) == []


def test_flush_delivers_everything_held():
    m = StreamMerger(max_delay_ns=10_000 * MS)
    t, v = run_of(0, 10)
    m.push_accel(t, v, now_gps_ns=int(t[-1]))
    m.push_fix(int(t[3]), "f", now_gps_ns=int(t[-1]))
    flat = flatten(m.flush())
    assert len(flat) == 11 and flat[4] == ("f", int(t[3]))
    assert m.stats().pending == 0 and m.flush() == []


def test_bad_input_is_refused():
    with pytest.raises(TimeSyncError, match="max_delay_ns"):
        StreamMerger(max_delay_ns=-1)
    m = StreamMerger()
    with pytest.raises(TimeSyncError, match="int64"):
        m.push_accel(np.array([1.0, 2.0]), np.zeros((2, 1)), now_gps_ns=T0)
    with pytest.raises(TimeSyncError, match="differ in length"):
        m.push_accel(np.array([1, 2], dtype=np.int64), np.zeros((3, 1)), now_gps_ns=T0)
    with pytest.raises(TimeSyncError, match="backwards"):
        m.push_accel(np.array([2, 1], dtype=np.int64), np.zeros((2, 1)), now_gps_ns=T0)
    with pytest.raises(TimeSyncError, match="fix t_gps_ns"):
        m.push_fix(1.5, None, now_gps_ns=T0)
