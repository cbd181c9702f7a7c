"""The host-latency model: the distribution its docstring promises."""
from __future__ import annotations

import numpy as np

from drivers.sim.latency import HostLatency, NoLatency, wire_ns


def draws(seed=0, n=20000):
    lat = HostLatency(np.random.default_rng(seed))
    return np.array([lat.entry_ns() for _ in range(n)]), np.array([lat.return_ns() for _ in range(n)])


def test_entry_latency_is_tens_to_hundreds_of_microseconds_with_rare_millisecond_spikes():
    entry, ret = draws()
    assert entry.min() > 0 and ret.min() > 0
    assert 50e3 < np.median(entry) < 70e3
    p5, p95 = np.percentile(entry, [5, 95])
    assert 15e3 < p5 < 30e3 and 130e3 < p95 < 250e3
    spikes = np.mean(entry > 500e3)
    assert 0.001 < spikes < 0.004  # 0.2 % of transfers
    assert entry.max() > 1e6
    assert 12e3 < np.median(ret) < 18e3 and ret.max() < 200e3


def test_latency_is_reproducible_per_seed():
    assert np.array_equal(draws(5, 100)[0], draws(5, 100)[0])
    assert not np.array_equal(draws(5, 100)[0], draws(6, 100)[0])


def test_wire_time_counts_nine_clocks_per_byte():
    # write the register (1 data byte), repeated start, read 288 bytes, stop
    assert wire_ns([1, 288], 400_000) == round((1 + 19 + 2602) * 1e9 / 400_000)
    assert wire_ns([1, 288], 1_000_000) * 2.5 == wire_ns([1, 288], 400_000)
    assert NoLatency().entry_ns() == 0 == NoLatency().return_ns()
