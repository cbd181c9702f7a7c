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

import numpy as np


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
    # The draws are made this many at a time and handed out one by one: a bus
    # makes a transaction per register access, and a scalar draw from numpy
    # costs as much as a block of hundreds.
    block: int = 512

    def __post_init__(self):
        self._entry_ns: list[int] = []
        self._return_ns: list[int] = []

    def _entry_block(self) -> list[int]:
        us = self.entry_median_us * np.exp(self.entry_sigma * self.rng.standard_normal(self.block))
        spikes = self.rng.random(self.block) < self.spike_p
        us[spikes] += self.spike_min_us + self.rng.exponential(self.spike_mean_us, int(spikes.sum()))
        return (us * 1000.0).astype(np.int64)[::-1].tolist()

    def entry_ns(self) -> int:
        """Delay from the driver's clock read before the ioctl to the first bit on the wire."""
        if not self._entry_ns:
            self._entry_ns = self._entry_block()
        return self._entry_ns.pop()

    def return_ns(self) -> int:
        """Delay from the last bit on the wire to the driver's clock read after the ioctl."""
        if not self._return_ns:
            ns = self.return_median_us * 1000.0 * np.exp(self.return_sigma * self.rng.standard_normal(self.block))
            self._return_ns = ns.astype(np.int64)[::-1].tolist()
        return self._return_ns.pop()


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
