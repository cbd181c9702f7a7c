"""The accelerometer's DRDY/INT line as gpiod would report it, in simulated time.

Edges rise at the simulated sensor's own conversion instants (its drifting
oscillator, ``SimAccel.drdy_edge_times_gps_ns``) and are stamped on the
host's monotonic clock with the latency of a GPIO interrupt: a few
microseconds, lognormal, with rare tens-of-microseconds spikes. Same
``read_edges`` interface as :class:`drivers.pps.GpiodEdgeSource`.
"""
from __future__ import annotations

import numpy as np

from drivers.types import Edge

from .world import World


class SimDrdySource:
    def __init__(self, world: World, sensor, *, pin: str = "DRDY", line_offset: int = 23,
                 latency_median_ns: float = 4_000.0, latency_sigma: float = 0.4,
                 spike_p: float = 1e-3, spike_mean_ns: float = 30_000.0, name: str = "drdy"):
        self.world = world
        self.sensor = sensor
        self.pin = pin
        self.line_offset = line_offset
        self.latency_median_ns = latency_median_ns
        self.latency_sigma = latency_sigma
        self.spike_p = spike_p
        self.spike_mean_ns = spike_mean_ns
        self._rng = world.rng(name)
        self._t_gps_ns = world.t_gps_ns
        self._seq = 0
        self.closed = False

    def read_edges(self, timeout_s: float | None = 0.0) -> list[Edge]:
        """Edges of conversions since the last call, up to the world's time."""
        now = self.world.t_gps_ns
        if now <= self._t_gps_ns:
            return []
        t = self.sensor.drdy_edge_times_gps_ns(self._t_gps_ns, now, pin=self.pin)
        self._t_gps_ns = now
        if len(t) == 0:
            return []
        lat = self.latency_median_ns * np.exp(self.latency_sigma * self._rng.standard_normal(len(t)))
        spikes = self._rng.random(len(t)) < self.spike_p
        lat[spikes] += self._rng.exponential(self.spike_mean_ns, spikes.sum())
        mono = np.asarray(self.world.host_mono_ns(t), dtype=np.int64) + lat.astype(np.int64)
        mono = np.maximum.accumulate(mono)  # the kernel queues events in order
        out = []
        for m in mono:
            self._seq += 1
            out.append(Edge(int(m), self.line_offset, self._seq, self._seq, True))
        return out

    def close(self) -> None:
        self.closed = True
