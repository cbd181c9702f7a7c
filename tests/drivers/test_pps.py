"""One contract suite for edge sources: the simulated PPS, and real gpiod when
MIDSPAN_HW_GPIOCHIP / MIDSPAN_HW_PPS_LINE name a chip and a line with a PPS on it.
"""
from __future__ import annotations

import os
import time

import numpy as np
import pytest

from drivers.errors import DeviceNotFound
from drivers.pps import EdgeCounters, GpiodEdgeSource, LineBusy, SeqnoTracker
from drivers.sim.pps_source import SimPpsSource, pulse_quant_error_ps
from drivers.sim.world import Fault, World
from drivers.types import Edge

S = 1_000_000_000
HW_CHIP = os.environ.get("MIDSPAN_HW_GPIOCHIP")
HW_LINE = os.environ.get("MIDSPAN_HW_PPS_LINE")


class SimBackend:
    """Collect edges by advancing the simulated world."""

    def __init__(self):
        self.world = World(seed=11, host_ppm=12.5)
        self.source = SimPpsSource(self.world)

    def collect(self, seconds: int) -> list[Edge]:
        out = []
        for k in range(1, seconds + 1):
            self.world.advance_to(self.world.t0_gps_ns + k * S + S // 2)
            out += self.source.read_edges(timeout_s=1.5)
        return out


class GpiodBackend:
    def __init__(self):
        self.source = GpiodEdgeSource(HW_CHIP, int(HW_LINE) if HW_LINE.isdigit() else HW_LINE)

    def collect(self, seconds: int) -> list[Edge]:
        out = []
        deadline = time.monotonic() + seconds + 0.5
        while time.monotonic() < deadline:
            out += self.source.read_edges(timeout_s=0.5)
        return out


BACKENDS = [pytest.param(SimBackend, id="sim"),
            pytest.param(GpiodBackend, id="gpiod", marks=[
                pytest.mark.hardware,
                pytest.mark.skipif(not (HW_CHIP and HW_LINE),
                                   reason="set MIDSPAN_HW_GPIOCHIP and MIDSPAN_HW_PPS_LINE")])]


@pytest.fixture(params=BACKENDS)
def backend(request):
    b = request.param()
    yield b
    b.source.close()


def test_contract_one_rising_edge_per_second(backend):
    edges = backend.collect(5)
    assert 4 <= len(edges) <= 6
    assert all(isinstance(e, Edge) and e.rising for e in edges)
    d = np.diff([e.t_mono_ns for e in edges])
    assert np.all(np.abs(d - S) < 2_000_000)  # 1 s apart within the spikes' reach
    seq = [e.line_seqno for e in edges]
    assert seq == list(range(seq[0], seq[0] + len(seq)))
    assert all(b.global_seqno > a.global_seqno for a, b in zip(edges, edges[1:]))
    assert backend.source.counters.edges == len(edges)
    assert backend.source.counters.missed == 0


def test_contract_no_edges_without_waiting(backend):
    backend.collect(1)
    assert backend.source.read_edges(timeout_s=0.0) == []


def test_contract_close_is_idempotent(backend):
    backend.source.close()
    backend.source.close()


# -- the simulated source's physics ---------------------------------------------
def test_sim_jitter_latency_and_host_drift():
    w = World(seed=3, host_ppm=-20.0)
    src = SimPpsSource(w, jitter_rms_ns=1000.0, latency_ns=6000, spike_prob=0.0)
    edges = src.edges_until(w.t0_gps_ns + 400 * S)
    assert len(edges) == 401
    pulses = np.array([k for k, _ in src.truth])
    assert np.all(pulses % S == 0)  # on the GPS second grid, as TIM-TP announces
    q_ns = np.array([pulse_quant_error_ps(w, int(k)) // 1000 for k in pulses])
    err = np.array([e.t_mono_ns for e in edges]) - w.host_mono_ns(pulses + q_ns) - 6000
    assert abs(err.mean()) < 200
    assert 850 < err.std() < 1150  # ~1 us RMS
    # the host clock runs 20 ppm slow: 400 s of GPS time are 400 s - 8 ms of monotonic
    span = edges[-1].t_mono_ns - edges[0].t_mono_ns
    assert span == pytest.approx(400 * S * (1 - 20e-6), abs=10_000)


def test_sim_latency_spikes():
    w = World(seed=4)
    src = SimPpsSource(w, spike_prob=0.05, spike_mean_ns=200_000)
    edges = src.edges_until(w.t0_gps_ns + 1000 * S)
    late = np.array([e.t_mono_ns - w.host_mono_ns(k) for e, (k, _) in zip(edges, src.truth)])
    n_spikes = int((late > 30_000).sum())
    assert 25 <= n_spikes <= 80  # 5 % of 1001
    assert late.max() > 300_000


def test_sim_faults_loss_glitch_drop_overflow():
    w = World(seed=5, faults=[Fault("pps_loss", 10, 20), Fault("pps_glitch", 30, 32),
                              Fault("pps_drop", 40, 60, {"p": 0.5}),
                              Fault("pps_overflow", 70, 90, {"p": 0.5})])
    src = SimPpsSource(w)
    edges = src.edges_until(w.t0_gps_ns + 100 * S)
    pulse_s = [(k - w.t0_gps_ns) // S for k, _ in src.truth]
    assert not any(10 <= s < 20 for s in pulse_s)  # loss: no pulses at all
    in_glitch = [e for e in edges if w.t0_gps_ns + 30 * S <= w.gps_of_mono_ns(e.t_mono_ns) < w.t0_gps_ns + 32 * S]
    assert len(in_glitch) == 4  # two pulses, two spurious edges
    dropped = sum(1 for s in range(40, 60) if s not in pulse_s)
    assert 3 <= dropped <= 17
    # dropped pulses never reached the kernel: no seqno gap; overflowed ones did
    assert src.counters.missed == sum(1 for s in range(70, 90) if s not in pulse_s)
    assert src.counters.missed >= 3


def test_seqno_tracker_counts_gaps():
    c = EdgeCounters()
    t = SeqnoTracker(c)
    for seq in (1, 2, 5, 6, 10):
        t.accept(Edge(0, 0, seq, seq))
    assert c.missed == 2 + 3 and c.edges == 5


def test_sim_read_edges_is_driven_by_the_world_time():
    w = World(seed=1)
    src = SimPpsSource(w)
    assert len(src.read_edges()) == 1  # the pulse at the start second itself
    assert src.read_edges() == []
    w.advance_to(w.t0_gps_ns + 3 * S)
    assert [e.line_seqno for e in src.read_edges()] == [2, 3, 4]


# -- the real backend's errors (gpiod is installed; no chip needs to exist) ---------
def test_missing_chip_says_which_and_what_to_do(tmp_path):
    with pytest.raises(DeviceNotFound) as ei:
        GpiodEdgeSource(str(tmp_path / "gpiochip9"), 18)
    msg = str(ei.value)
    assert "gpiochip9 does not exist" in msg and "gpiodetect" in msg


def test_not_a_chip_is_a_clear_error(tmp_path):
    f = tmp_path / "gpiochip0"
    f.write_bytes(b"")
    with pytest.raises(DeviceNotFound) as ei:
        GpiodEdgeSource(str(f), 18)
    assert "gpiochip0" in str(ei.value)


def test_bad_settings_rejected_before_io():
    with pytest.raises(ValueError, match="event_clock"):
        GpiodEdgeSource("/dev/gpiochip0", 18, event_clock="tai")
    with pytest.raises(ValueError, match="edge"):
        GpiodEdgeSource("/dev/gpiochip0", 18, edge="up")


def test_busy_message_names_pps_overlay():
    msg = GpiodEdgeSource._busy_message("/dev/gpiochip0", 18, "pps@12")
    assert "line 18 on /dev/gpiochip0" in msg and "pps-gpio" in msg and "config.txt" in msg
    msg = GpiodEdgeSource._busy_message("/dev/gpiochip0", 5, "")
    assert "unnamed consumer" in msg and "gpioinfo" in msg
    assert issubclass(LineBusy, Exception)


@pytest.mark.hardware
@pytest.mark.skipif(not (HW_CHIP and HW_LINE), reason="set MIDSPAN_HW_GPIOCHIP and MIDSPAN_HW_PPS_LINE")
def test_real_line_claimed_twice_is_busy():
    line = int(HW_LINE) if HW_LINE.isdigit() else HW_LINE
    with GpiodEdgeSource(HW_CHIP, line):
        with pytest.raises(LineBusy, match="already claimed by 'midspan-pps'"):
            GpiodEdgeSource(HW_CHIP, line)
