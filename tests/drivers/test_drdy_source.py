"""The simulated DRDY line: one rising edge per conversion, in order, stamped
on the host clock after the conversion, sequence numbers without gaps."""
from __future__ import annotations

import numpy as np

from drivers.sim.adxl import SimADXL355
from drivers.sim.drdy_source import SimDrdySource
from drivers.sim.i2c_bus import SimI2CBus
from drivers.sim.world import World

MS = 1_000_000


def test_edges_follow_the_conversions():
    world = World(seed=4, host_ppm=30.0)
    bus = SimI2CBus(world)
    twin = bus.attach(SimADXL355(world, odr_error=0.01))
    bus.write_byte_data(twin.address, 0x28, 0x06)  # 62.5 Hz
    bus.write_byte_data(twin.address, 0x2D, 0x00)  # measure
    src = SimDrdySource(world, twin)
    t0 = world.t_gps_ns
    edges = []
    for k in range(1, 41):
        world.advance_to(t0 + k * 25 * MS)
        got = src.read_edges()
        assert all(type(e.t_mono_ns) is int for e in got)
        edges += got
    truth = twin.sample_times_gps_ns(t0, world.t_gps_ns + 1)
    assert len(edges) == len(truth) > 50
    mono = np.array([e.t_mono_ns for e in edges])
    assert np.all(np.diff(mono) >= 0)
    lat = mono - world.host_mono_ns(truth)
    assert np.all(lat > 0) and np.median(lat) < 20_000  # a few us of interrupt latency
    assert [e.line_seqno for e in edges] == list(range(1, len(edges) + 1))
    assert all(e.global_seqno == e.line_seqno and e.rising and e.line_offset == 23 for e in edges)
    assert src.read_edges() == []  # nothing new until the world moves
