"""ADXL355-specific driver behaviour: the high-pass filter and argument checks."""
from __future__ import annotations

import numpy as np
import pytest

from drivers.accel import ADXL355
from drivers.sim.adxl import make_sim_accel
from drivers.sim.i2c_bus import SimI2CBus
from drivers.sim.world import World


def make(seed=51, **twin_kw):
    world = World(seed=seed)
    bus, twin = make_sim_accel(world, "adxl355", bus=SimI2CBus(world, clock_hz=1_000_000), **twin_kw)
    acc = ADXL355(bus, 0x1D, clock=bus.clock)
    acc.probe()
    return world, bus, twin, acc


def run(world, bus, acc, seconds, step_s=0.005):
    out = []
    for _ in range(int(seconds / step_s)):
        world.advance_to(bus.now_gps_ns() + int(step_s * 1e9))
        out.append(acc.read_fifo())
    return np.concatenate([b.accel_mps2 for b in out])


def test_high_pass_picks_the_datasheet_corner_and_removes_gravity():
    world, bus, twin, acc = make()
    cfg = acc.configure(2, 1000, hpf=2.5)
    assert cfg.hpf_hz == pytest.approx(24.7e-4 * 1000)  # code 1 at 1 kHz: 2.47 Hz
    assert twin.regs[0x28] == 0x12  # HPF_CORNER 1, ODR_LPF 2
    a = run(world, bus, acc, 1.0)
    assert abs(a[:5, 2].mean()) > 5.0  # starts near 1 g
    assert abs(a[-200:, 2].mean()) < 0.02  # ten time constants (64 ms) later: gone


def test_high_pass_off_by_default_and_bad_corners_rejected():
    world, bus, twin, acc = make()
    assert acc.configure(2, 4000).hpf_hz is None and twin.regs[0x28] == 0x00
    before = acc.counters.transfers
    with pytest.raises(ValueError, match="no high-pass corner near 100 Hz.*available"):
        acc.configure(2, 4000, hpf=100.0)
    with pytest.raises(ValueError, match="must be a number"):
        acc.configure(2, 4000, hpf="on")
    with pytest.raises(ValueError, match="not a number of Hz"):
        acc.configure(2, "fast")
    assert acc.counters.transfers == before


def test_3_9_hz_means_the_table_rate():
    world, bus, twin, acc = make()
    assert acc.configure(8, 3.9).odr_hz == 3.906
    assert twin.regs[0x28] == 0x0A and twin.regs[0x2C] & 0x03 == 0b11
    assert twin.regs[0x2C] & 0x80  # I2C_HS kept
    assert twin.regs[0x2A] == 0x01  # data-ready on INT1


def test_truth_log_is_bounded_for_long_runs():
    world, bus, twin, acc = make(truth_limit=500)
    acc.configure(2, 4000)
    run(world, bus, acc, 0.5)
    d = twin.take_delivered()
    assert len(d.t_gps_ns) <= 500 + 32 and twin.truth_dropped > 1000
    assert np.all(np.diff(d.t_gps_ns) > 0)
