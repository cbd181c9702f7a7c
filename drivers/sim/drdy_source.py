"""The accelerometer's DRDY/INT line as gpiod would report it, in simulated time.

Edges rise at the simulated sensor's own conversion instants (its drifting
oscillator, ``SimAccel.drdy_edge_times_gps_ns``) and are stamped on the
host's monotonic clock with the latency of a GPIO interrupt: a few
microseconds, lognormal, with rare tens-of-microseconds spikes. Same
``read_edges`` interface as :class:`drivers.pps.GpiodEdgeSource`.
"""
from __future__ import annotations

import math

import numpy as np

from drivers.types import Edge

from .world import World

_NO_EDGES = np.zeros(0, dtype=np.int64)
_NO_EDGES.flags.writeable = False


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
        self._log_median = math.log(latency_median_ns)
        self._lat, self._lat_at = _NO_EDGES, 0  # latencies drawn ahead, and how many are used
        self.closed = False

    def read_edge_times(self, timeout_s: float | None = 0.0) -> np.ndarray:
        """The host monotonic instants (int64 ns) of the edges since the last call, up to
        the world's time; ``read_edges`` without an ``Edge`` per conversion."""
        now = self.world.t_gps_ns
        if now <= self._t_gps_ns:
            return _NO_EDGES
        t = self.sensor.drdy_edge_times_gps_ns(self._t_gps_ns, now, pin=self.pin)
        self._t_gps_ns = now
        n = len(t)
        if n == 0:
            return _NO_EDGES
        mono = self.world.host_mono_ns(t) + self._latencies_ns(n)
        mono = np.maximum.accumulate(mono)  # the kernel queues events in order
        self._seq += n
        return mono

    # Latencies are drawn this many at a time and handed out in order: a poll
    # takes ~16 at 1 kHz, and each draw from numpy costs as much as a block.
    latency_block = 4096

    def _latencies_ns(self, n: int) -> np.ndarray:
        """The interrupt latencies of the next ``n`` edges, int64 ns."""
        out = []
        while n > 0:
            if self._lat_at >= len(self._lat):
                m = self.latency_block
                lat = self._rng.lognormal(self._log_median, self.latency_sigma, m)
                spikes = self._rng.random(m) < self.spike_p
                lat[spikes] += self._rng.exponential(self.spike_mean_ns, int(spikes.sum()))
                self._lat, self._lat_at = lat.astype(np.int64), 0
            k = min(n, len(self._lat) - self._lat_at)
            out.append(self._lat[self._lat_at:self._lat_at + k])
            self._lat_at += k
            n -= k
        return out[0] if len(out) == 1 else np.concatenate(out)

    def read_edges(self, timeout_s: float | None = 0.0) -> list[Edge]:
        """Edges of conversions since the last call, up to the world's time."""
        mono = self.read_edge_times(timeout_s)
        s0 = self._seq - len(mono)
        return [Edge(m, self.line_offset, s, s, True) for s, m in enumerate(mono.tolist(), s0 + 1)]

    def close(self) -> None:
        self.closed = True
