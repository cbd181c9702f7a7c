"""Host-side latency of an I2C read on a Linux box, and the bus wire time.

A userspace ``ioctl(I2C_RDWR)`` on a Raspberry-Pi-class host spends time in
three places; the model draws each one:

1. **entry** (syscall, adapter lock, the controller starting the transfer, and
   the thread being scheduled at all): lognormal with median ``entry_median_us``
   (60 us) and log-sigma ``entry_sigma`` (0.6), so the middle 90 % lies between
   about 22 and 160 us; with probability ``spike_p`` (0.2 % per transfer) an
   extra spike, exponential with mean ``spike_mean_us`` (2 ms) on top of
   ``spike_min_us`` (0.5 ms): the thread was preempted or the CPU was
   throttling. A 99.9th percentile of a few ms is typical of a loaded Pi
   without PREEMPT_RT.
2. **wire** (the controller clocking bits): not random; see :func:`wire_ns`.
3. **return** (completion interrupt to the thread running again): lognormal
   with median ``return_median_us`` (15 us), log-sigma 0.5.

The sensor sees the transfer at the end of the entry delay; the host's clock
reading after the ioctl includes all three. Everything is integer ns.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np


def spiky_lognormal(rng: np.random.Generator, n: int, median: float, sigma: float,
                    spike_p: float = 0.0, spike_min: float = 0.0, spike_mean: float = 0.0) -> np.ndarray:
    """``n`` latencies: lognormal with this median and log-sigma, plus with probability
    ``spike_p`` a spike of ``spike_min`` and an exponential of mean ``spike_mean`` on top."""
    x = median * np.exp(sigma * rng.standard_normal(n))
    if spike_p > 0.0:
        spikes = rng.random(n) < spike_p
        x[spikes] += spike_min + rng.exponential(spike_mean, int(spikes.sum()))
    return x


class DrawAhead:
    """A random stream drawn ``block`` values at a time and handed out in order.

    A simulated device draws a latency per transaction or per edge, hundreds of
    times a second, and one numpy draw costs as much as a block of hundreds.
    ``draw(m)`` gives m values (int64 ns); ``next()`` one as an int, ``take(n)``
    the next n as an array.
    """

    def __init__(self, draw: Callable[[int], np.ndarray], block: int = 512):
        self._draw, self.block = draw, int(block)
        self._buf = np.zeros(0, dtype=np.int64)
        self._at = 0

    def _refill(self) -> None:
        self._buf, self._at = np.asarray(self._draw(self.block), dtype=np.int64), 0

    def next(self) -> int:
        if self._at >= len(self._buf):
            self._refill()
        self._at += 1
        return int(self._buf[self._at - 1])

    def take(self, n: int) -> np.ndarray:
        out = []
        while n > 0:
            if self._at >= len(self._buf):
                self._refill()
            k = min(n, len(self._buf) - self._at)
            out.append(self._buf[self._at:self._at + k])
            self._at += k
            n -= k
        if not out:
            return self._buf[:0]
        return out[0] if len(out) == 1 else np.concatenate(out)


@dataclass
class HostLatency:
    rng: np.random.Generator
    entry_median_us: float = 60.0
    entry_sigma: float = 0.6
    return_median_us: float = 15.0
    return_sigma: float = 0.5
    spike_p: float = 0.002
    spike_min_us: float = 500.0
    spike_mean_us: float = 2000.0
    block: int = 512  # draws made at a time (DrawAhead)

    def __post_init__(self):
        self._entry = DrawAhead(lambda m: 1000.0 * spiky_lognormal(
            self.rng, m, self.entry_median_us, self.entry_sigma,
            self.spike_p, self.spike_min_us, self.spike_mean_us), self.block)
        self._return = DrawAhead(lambda m: 1000.0 * spiky_lognormal(
            self.rng, m, self.return_median_us, self.return_sigma), self.block)

    def entry_ns(self) -> int:
        """Delay from the driver's clock read before the ioctl to the first bit on the wire."""
        return self._entry.next()

    def return_ns(self) -> int:
        """Delay from the last bit on the wire to the driver's clock read after the ioctl."""
        return self._return.next()


class NoLatency:
    """Zero host latency, for tests that want the sensor's timing alone."""

    def entry_ns(self) -> int:
        return 0

    def return_ns(self) -> int:
        return 0


def wire_ns(message_lengths: list[int], clock_hz: float) -> int:
    """Time on the wire of one combined transaction of messages of these lengths.

    Each message is a (repeated) start, the address byte and its data bytes;
    every byte is 9 clocks (8 data + ACK), a start or stop about 1 clock each.
    """
    clocks = 1  # the final STOP
    for n in message_lengths:
        clocks += 1 + 9 * (1 + n)
    return int(round(clocks * 1e9 / clock_hz))
