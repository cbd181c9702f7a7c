"""LiveSnapshot checks, atomic publication across threads, windowed statistics."""
from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from drivers.types import FixType
from firmware_host.live_state import LiveSnapshot, LiveState, PpsState, WindowStats


def test_snapshot_coerces_enum_names_and_rejects_bad_values():
    s = LiveSnapshot(fix_type="rtk_float", pps_state="holdover")
    assert s.fix_type is FixType.RTK_FLOAT and s.pps_state is PpsState.HOLDOVER
    with pytest.raises(ValueError, match="LiveSnapshot"):
        LiveSnapshot(fix_type="rtk")
    with pytest.raises(ValueError, match="at most 5 modes"):
        LiveSnapshot(mode_freqs_hz=(1, 2, 3, 4, 5, 6), mode_amps_m=(1, 2, 3, 4, 5, 6))
    with pytest.raises(ValueError, match="one amplitude each"):
        LiveSnapshot(mode_freqs_hz=(1.0,), mode_amps_m=())
    with pytest.raises(ValueError, match="num_sats"):
        LiveSnapshot(num_sats=-1)
    with pytest.raises(ValueError, match="t_gps_ns"):
        LiveSnapshot(t_gps_ns=1.5)


def test_publish_is_seen_whole_by_a_concurrent_reader():
    live = LiveState()
    stop = threading.Event()
    torn = []

    def reader():
        while not stop.is_set():
            s = live.latest()
            if s.t_gps_ns and not (s.height_m == s.t_gps_ns == s.heartbeat == s.sample_count):
                torn.append(s)

    t = threading.Thread(target=reader)
    t.start()
    for k in range(1, 20001):
        live.publish(LiveSnapshot(t_gps_ns=k, height_m=float(k), heartbeat=k, sample_count=k))
    stop.set()
    t.join()
    assert not torn and live.latest().t_gps_ns == 20000 and live.published_count == 20000
    with pytest.raises(TypeError):
        live.publish({"t_gps_ns": 1})


def test_window_stats_of_a_sine_over_whole_periods():
    rate, f, a = 200.0, 2.0, 0.01
    w = WindowStats(window_s=5.0, rate_hz=rate)
    assert all(math.isnan(x) for x in w.stats())
    t = np.arange(3000) / rate
    for chunk in np.array_split(a * np.sin(2 * np.pi * f * t), 37):   # uneven batches wrap the ring
        w.push(chunk)
    rms, p2p, peak = w.stats()
    assert w.count == 1000
    assert rms == pytest.approx(a / math.sqrt(2), rel=1e-9)
    assert p2p == pytest.approx(2 * a, rel=1e-6) and peak == pytest.approx(a, rel=1e-6)


def test_window_holds_exactly_the_last_samples():
    rng = np.random.default_rng(7)
    x = rng.normal(size=537)
    w = WindowStats(window_s=1.0, rate_hz=100.0)
    for i in range(0, x.size, 13):
        w.push(x[i:i + 13])
        end = min(i + 13, x.size)
        last = x[max(0, end - 100):end]
        rms, p2p, peak = w.stats()
        assert rms == pytest.approx(np.sqrt(np.mean(last ** 2)))
        assert p2p == pytest.approx(last.max() - last.min()) and peak == pytest.approx(np.abs(last).max())
    w.push(np.arange(250.0))                                          # longer than the window
    assert w.stats()[1] == 99.0


def test_window_rejects_non_finite_and_bad_sizes():
    w = WindowStats(1.0, 10.0)
    w.push([1.0, math.nan, -1.0, math.inf])
    assert w.rejected == 2 and w.count == 2 and w.stats()[1] == 2.0
    with pytest.raises(ValueError, match="window_s"):
        WindowStats(0.0, 10.0)
    with pytest.raises(ValueError, match="fewer than 2"):
        WindowStats(0.1, 10.0)
