"""FIFO-only sample times of the real drivers on the register-level twins.

The appliance's path without DRDY: ``drivers.accel`` drains the twin over the
simulated bus (host entry/wire/return latency of ``drivers.sim.latency``,
400 kHz), the sample clock times each batch from its read times alone, and
every time is scored against the twin's true conversion instant. The twin's
oscillator is 2 % fast, which makes the 0.1 s and 16 ms read periods
commensurate with the sample period (10.2, 12.75 and 16.32 samples a read),
the case that hid a 1 ms bias before the reads were dithered.
"""
from __future__ import annotations

import numpy as np
import pytest

from drivers.accel.adxl345 import ADXL345
from drivers.accel.adxl355 import ADXL355
from drivers.sim.adxl import make_sim_accel
from drivers.sim.world import World
from timesync.clock import PpsClock
from timesync.sample_times import SampleClock
from timesync.types import PhaseSource

from .synth import NS, feed, pps_run


def fifo_only_errors_us(part: str, odr_hz: float, tick_s: float, seconds: float = 50.0, *,
                        count_times: bool = True, dither: bool = True, seed: int = 3,
                        after_s: float = 30.0) -> np.ndarray:
    """Sample-time errors (us, assigned minus true) of the FIFO-phase batches read
    ``after_s`` into the run (the phase locks at 10 s on few reads, its sigma then
    hundreds of us; the window fills over the next 20-30 s)."""
    world = World(seed, host_ppm=50.0)
    clock = PpsClock()
    feed(clock, pps_run(seed, int(seconds) + 5, world=world).events)
    bus, twin = make_sim_accel(world, part, odr_error=0.02)
    cls = ADXL355 if part == "adxl355" else ADXL345
    drv = cls(bus, twin.address, clock=bus.clock)
    drv.probe()
    drv.configure(2 if part == "adxl355" else 16, odr_hz)
    twin.take_delivered()
    sc = SampleClock(odr_hz, clock)
    rng = np.random.default_rng(seed)
    t0 = world.t_gps_ns
    errs = []
    for k in range(1, int(seconds / tick_s)):
        # the appliance's schedule: a fixed period plus a random part of a sample period
        d = int(rng.uniform(0.0, NS / odr_hz)) if dither else 0
        world.advance_to(max(world.t_gps_ns, bus.now_gps_ns(), t0 + int(k * tick_s * NS) + d))
        b = drv.read_fifo()
        truth = twin.take_delivered().t_gps_ns
        out = sc.add_batch(len(b), b.t_mono_start_ns, b.t_mono_ns, overrun=b.overrun,
                           dropped_sets=b.dropped_sets,
                           t_mono_count_ns=b.t_mono_count_ns if count_times else None)
        assert len(out) == 1 and len(out[0]) == len(truth)  # no loss in this run
        bt = out[0]
        if bt.phase_source is PhaseSource.FIFO and len(bt) and k * tick_s >= after_s:
            errs.append((bt.t_gps_ns - truth) * 1e-3)
    assert errs, "the FIFO phase never locked"
    return np.concatenate(errs)


@pytest.mark.parametrize("part, odr_hz, tick_s, rms_max_us", [
    ("adxl355", 125.0, 0.1, 110.0), ("adxl345", 100.0, 0.1, 110.0), ("adxl355", 1000.0, 0.016, 40.0)])
def test_fifo_only_sample_times_on_the_twin(part, odr_hz, tick_s, rms_max_us):
    """Goal: <= 100 us RMS. At 100-125 Hz the phase rests on one read in ~200 of a
    window (slack ~p/N = 40-60 us, 20-100 us RMS over seeds 3-8 at 30-50 s); at
    1 kHz on one in ~1500 (5-20 us RMS): what is left there is the return latency
    after the count byte. Before the fix: -1100, -140 and -40 us of bias."""
    e = fifo_only_errors_us(part, odr_hz, tick_s)
    rms = float(np.sqrt(np.mean(e * e)))
    assert rms < rms_max_us and np.abs(e).max() < 4 * rms_max_us, (rms, float(e.mean()))


def test_start_bound_alone_is_late_by_the_latch_delay():
    """Without the count read's return time the phase rests on the read starts,
    which precede the latch by the entry latency and the bytes before the count
    (~75 us at 400 kHz): every time comes out early by about that."""
    e = fifo_only_errors_us("adxl355", 1000.0, 0.016, seconds=25.0, count_times=False, after_s=12.0)
    with_count = fifo_only_errors_us("adxl355", 1000.0, 0.016, seconds=25.0, after_s=12.0)
    assert e.mean() < -60.0 and abs(with_count.mean()) < 25.0, (e.mean(), with_count.mean())


def test_reads_locked_to_the_sample_clock_leave_the_boundary_unseen():
    """A fixed 0.1 s period at 102 Hz puts every read at one of 5 phases: the
    sample boundary can lie anywhere in a 2 ms band no read falls in, so the
    phase is off by hundreds of us (why the appliance dithers its reads)."""
    e = fifo_only_errors_us("adxl345", 100.0, 0.1, seconds=30.0, dither=False, after_s=12.0)
    assert float(np.sqrt(np.mean(e * e))) > 150.0
