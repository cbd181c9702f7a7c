"""Synthetic, seeded inputs for time sync with their truth: PPS edges and
receiver labels, accelerometer FIFO reads and DRDY edges.

The host clock is :class:`drivers.sim.world.World` (``host_ppm`` drift); the
FIFO read latency is :class:`drivers.sim.latency.HostLatency` (entry:
lognormal, median 60 us, log-sigma 0.6, plus 0.2 % spikes of 0.5 ms +
exponential 2 ms; return: lognormal median 15 us) with the I2C wire time of
the burst at 400 kHz; the read loop sleeps ``poll_s`` after each read and
wakes late by a lognormal (median 80 us, log-sigma 0.8), as a Python driver's
``time.sleep`` loop does. PPS: Gaussian jitter (1 us RMS) plus, with
probability ``spike_p``, a latency spike of ``spike_ns`` (50 us).
Shared by the tests and ``benchmarks/timesync_bench.py``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from drivers.sim.latency import HostLatency, wire_ns
from drivers.sim.world import World

NS = 1_000_000_000


@dataclass
class PpsRun:
    """PPS edges and receiver labels, in the order the host sees them."""

    world: World
    events: list[tuple]  # ("edge", t_mono) | ("tp", t_mono, t_gps_pulse) | ("epoch", t_mono, t_gps)
    pulse_gps_ns: np.ndarray  # true GPS time of each pulse
    edge_mono_ns: np.ndarray  # its host timestamp (jitter and spikes included); -1: missed

    def truth_gps(self, t_mono_ns: int) -> int:
        return self.world.gps_of_mono_ns(t_mono_ns)


def pps_run(seed: int = 0, n_pulses: int = 30, *, host_ppm: float = 50.0, jitter_ns: float = 1000.0,
            spike_p: float = 0.02, spike_ns: int = 50_000, tp: bool = True, epochs: bool = True,
            tp_delay_ns: tuple[int, int] = (20_000_000, 80_000_000),
            epoch_delay_ns: tuple[int, int] = (100_000_000, 950_000_000),
            missing: set[int] = frozenset(), world: World | None = None) -> PpsRun:
    w = world or World(seed, host_ppm=host_ppm)
    rng = w.rng("timesync-pps")
    g = w.t0_gps_ns + NS * np.arange(1, n_pulses + 1)
    edges = np.asarray(w.host_mono_ns(g)) + np.rint(rng.normal(0, jitter_ns, n_pulses)).astype(np.int64)
    spikes = rng.random(n_pulses) < spike_p
    edges = edges + spikes * spike_ns
    ev: list[tuple] = []
    for k in range(n_pulses):
        if k in missing:
            edges[k] = -1
        else:
            ev.append(("edge", int(edges[k])))
        if tp:  # TIM-TP after pulse k describes pulse k+1
            r = w.host_mono_ns(int(g[k]) + int(rng.integers(*tp_delay_ns)))
            ev.append(("tp", r, int(g[k]) + NS))
        if epochs:  # NAV-PVT / ZDA of epoch k, late by up to ~1 s
            r = w.host_mono_ns(int(g[k]) + int(rng.integers(*epoch_delay_ns)))
            ev.append(("epoch", r, int(g[k])))
    ev.sort(key=lambda e: e[1])
    return PpsRun(w, ev, g, edges)


def feed(clock, events) -> None:
    for e in events:
        if e[0] == "edge":
            clock.add_edge(e[1])
        elif e[0] == "tp":
            clock.add_time_pulse(e[1], e[2])
        else:
            clock.add_epoch(e[1], e[2])


@dataclass
class AccelRun:
    """FIFO reads of one accelerometer and the truth of every sample."""

    reads: list[dict]  # n, t_mono_start_ns, t_mono_ns, overrun, lost (truth: samples lost before it)
    sample_gps_ns: np.ndarray  # true GPS time of every sample the sensor made
    sample_mono_ns: np.ndarray
    drdy_mono_ns: np.ndarray  # DRDY edge timestamps (with gpiod jitter), one per sample
    first_index: int  # index in sample_gps_ns of the host's sample 0
    odr_true_hz: float
    injected_gaps: list[int] = field(default_factory=list)


def accel_run(world: World, duration_s: float, *, seed: int = 0, odr_hz: float = 100.0,
              odr_error: float = 0.02, drift_ppm_s: float = 0.1, poll_s: float = 0.1,
              fifo_cap: int = 32, drdy_jitter_ns: float = 3000.0, latency: HostLatency | None = None,
              overruns: dict[float, float] | None = None, start_s: float = 0.5) -> AccelRun:
    """Sensor at odr*(1+odr_error), its rate ramping by ``drift_ppm_s`` ppm per second
    (temperature: 0.1 ppm/s is 0.5 K per 10 min for an oscillator of 200 ppm/K).

    ``overruns``: {t_s: pause_s} - the read loop stalls for pause_s at t_s,
    so the FIFO overflows (oldest samples lost, the next read flags it).
    """
    rng = np.random.default_rng([seed, 77])
    lat = latency or HostLatency(np.random.default_rng([seed, 78]))
    f0 = odr_hz * (1 + odr_error)
    a = drift_ppm_s * 1e-6
    n_all = int((duration_s + 2) * f0 * 1.01)
    tau = np.arange(n_all) / f0  # sensor-oscillator seconds
    t_s = tau - a * tau * tau / 2  # rate f0 (1 + a t): phase f0 (t + a t^2 / 2)
    t_gps = world.t0_gps_ns + int(start_s * NS) + np.rint(t_s * NS).astype(np.int64)
    t_mono = np.asarray(world.host_mono_ns(t_gps))
    drdy = t_mono + np.rint(rng.normal(0, drdy_jitter_ns, n_all)).astype(np.int64)
    end_mono = world.host_mono_ns(world.t0_gps_ns + int(duration_s * NS))
    pauses = sorted((overruns or {}).items())
    reads: list[dict] = []
    t = world.host_mono_ns(world.t0_gps_ns + int((start_s + 0.05) * NS))
    taken = 0  # samples the FIFO has handed out or lost (index of the oldest kept)
    injected: list[int] = []
    while t < end_mono:
        if pauses and t >= world.host_mono_ns(world.t0_gps_ns + int(pauses[0][0] * NS)):
            t += int(pauses.pop(0)[1] * NS)
        s = int(t)
        latch = s + lat.entry_ns()
        made = int(np.searchsorted(t_mono, latch, side="right"))
        lost = max(0, made - taken - fifo_cap)
        n = made - taken - lost
        e = latch + wire_ns([1, 1], 400e3) + wire_ns([1, 9 * n], 400e3) + lat.return_ns()
        reads.append(dict(n=n, t_mono_start_ns=s, t_mono_ns=int(e), overrun=lost > 0, lost=lost,
                          first=taken + lost))
        if lost:
            injected.append(lost)
        taken = made
        t = e + int(poll_s * NS) + int(80_000 * np.exp(0.8 * rng.standard_normal()))
    return AccelRun(reads, t_gps, t_mono, drdy, 0, f0, injected)
