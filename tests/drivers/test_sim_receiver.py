"""The simulated receiver: its bytes, its truth, its faults and its timing against the PPS twin."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from drivers.gnss.decode import decode_bytes
from drivers.sim.motion import Sine, SineSum
from drivers.sim.pps_source import SimPpsSource
from drivers.sim.receiver import SimReceiver
from drivers.sim.world import Fault, World
from drivers.types import FixType, GnssFix, LeapSeconds, TimePulse

S = 1_000_000_000


def run(world, seconds, **kw):
    rx = SimReceiver(world, **kw)
    try:
        data = b"".join(rx.epoch_bytes(world.t0_gps_ns + k * rx._period_ns)
                        for k in range(int(seconds * rx.rate_hz)))
        values, counters = decode_bytes(data)
        return rx, values, counters
    finally:
        rx.close()


def test_heights_follow_the_world_motion():
    motion = SineSum((Sine(2.0, 0.01),))
    world = World(seed=2, motion=motion)
    rx, values, c = run(world, 30, rate_hz=20, multipath_amp_m=0.0)
    fixes = [v for v in values if isinstance(v, GnssFix)]
    assert len(fixes) == 600 and c.bad_checksum == 0
    t_s = (np.array([f.t_gps_ns for f in fixes]) - world.t0_gps_ns) / S
    truth = 100.0 + motion.height_m(t_s)
    err = np.array([f.height_m for f in fixes]) - truth
    assert abs(err.mean()) < 0.002 and 0.008 < err.std() < 0.012  # 1 cm white noise
    assert all(f.sigma_v_m == pytest.approx(0.014) for f in fixes)
    # 0.1 mm resolution survives the bytes (NAV-HPPOSLLH)
    assert any(round(f.height_m * 1e4) % 10 for f in fixes)


def test_multipath_is_slow_and_bounded():
    world = World(seed=3)
    rx, values, _ = run(world, 60, rate_hz=5, multipath_amp_m=0.005)
    h = np.array([v.height_m for v in values if isinstance(v, GnssFix)])
    smooth = np.convolve(h - 100.0, np.ones(25) / 25, mode="valid")
    assert np.ptp(smooth) > 0.001 and np.abs(smooth).max() < 0.008


def test_fault_switches_give_fix_types():
    world = World(seed=4, faults=[Fault("gnss_float", 1, 2), Fault("gnss_single", 2, 3),
                                  Fault("gnss_outage", 3, 4)])
    for nmea in (False, True):
        rx, values, _ = run(world, 5, rate_hz=10, ubx=not nmea, nmea=nmea)
        fixes = [v for v in values if isinstance(v, GnssFix)]
        kinds = [f.fix_type for f in fixes]
        assert kinds[:10] == [FixType.RTK_FIXED] * 10
        assert kinds[10:20] == [FixType.RTK_FLOAT] * 10
        assert kinds[20:30] == [FixType.SINGLE] * 10
        assert kinds[30:40] == [FixType.NONE] * 10
        assert kinds[40:] == [FixType.RTK_FIXED] * (len(kinds) - 40)


def test_timing_messages_and_pps_agree():
    world = World(seed=5, host_ppm=30.0)
    rx, values, _ = run(world, 10, rate_hz=10)
    tps = [v for v in values if isinstance(v, TimePulse)]
    leaps = [v for v in values if isinstance(v, LeapSeconds)]
    assert len(tps) == 10 and all(l.leap_s == 18 and l.valid for l in leaps)
    announced = [tp.t_gps_pulse_ns for tp in tps]
    assert announced == [world.t0_gps_ns + k * S for k in range(1, 11)]  # the next pulse
    pps = SimPpsSource(world, spike_prob=0.0)
    pps.edges_until(world.t0_gps_ns + 11 * S)
    pulses = [k for k, _ in pps.truth]
    assert set(announced) <= set(pulses)
    # qErr in TIM-TP is the pulse's real offset: the edge minus it is on the grid
    from drivers.sim.pps_source import pulse_quant_error_ps
    assert [tp.quant_error_ps for tp in tps] == [pulse_quant_error_ps(world, t) for t in announced]


def test_emit_until_writes_each_epoch_once_in_simulated_time():
    world = World(seed=6)
    rx = SimReceiver(world, rate_hz=4)
    try:
        t0 = world.t0_gps_ns
        rx.emit_until(t0 + S)
        assert rx.epochs == 5
        rx.emit_until(t0 + S)
        assert rx.epochs == 5
        rx.emit_until(t0 + 2 * S - 1)
        assert rx.epochs == 8
        assert rx.next_epoch_gps_ns == t0 + 2 * S
    finally:
        rx.close()


def test_realtime_mode_paces_epochs_by_the_clock():
    world = World(seed=7)
    rx = SimReceiver(world, rate_hz=20)
    stop = threading.Event()
    t = threading.Thread(target=rx.run_realtime, args=(stop,), daemon=True)
    try:
        t.start()
        time.sleep(0.5)
        stop.set()
        t.join(2)
        assert 6 <= rx.epochs <= 14  # ~0.5 s at 20 Hz on a busy machine
        assert world.t_gps_ns > world.t0_gps_ns
    finally:
        rx.close()


def test_rate_limits():
    with pytest.raises(ValueError, match="rate_hz"):
        SimReceiver(World(), rate_hz=50)
