"""Time-sync benchmark in the simulated world: each goal of issue 4 beside its figure.

Scenario (seeded): PPS with 1 us RMS jitter and 2 % of pulses 50 us late;
TIM-TP read 20-80 ms after each pulse and an epoch message 0.1-0.95 s after
it; host clock 50 ppm fast; ADXL355 at 250 Hz nominal, its oscillator 2 %
fast and drifting 0.1 ppm/s (0.5 K per 10 min at 200 ppm/K); the driver reads
the FIFO every 80 ms (sleep after each read, waking 80 us late, lognormal).
FIFO read latency: drivers.sim.latency.HostLatency - entry lognormal median
60 us, log-sigma 0.6, plus 0.2 % spikes of 0.5 ms + exponential 2 ms; wire
time of the I2C burst at 400 kHz; return lognormal median 15 us. DRDY edges:
gpiod timestamps with 3 us RMS jitter.

Run: .venv/bin/python benchmarks/timesync_bench.py [--quick]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.sim.world import World  # noqa: E402
from tests.timesync.synth import NS, accel_run, feed, pps_run  # noqa: E402
from timesync.clock import PpsClock  # noqa: E402
from timesync.merge import StreamMerger  # noqa: E402
from timesync.sample_times import SampleClock  # noqa: E402
from timesync.types import ClockState, PhaseSource  # noqa: E402

ODR = 250.0
POLL_S = 0.08


def lock_pulses(seeds) -> list[int]:
    out = []
    for seed in seeds:
        run = pps_run(seed, 10, host_ppm=50.0)
        c, n = PpsClock(), 0
        for ev in run.events:
            feed(c, [ev])
            if ev[0] == "edge":
                n += 1
                if c.status(ev[1]).state is ClockState.LOCKED:
                    break
        out.append(n)
    return out


def holdover_errors(seeds, lock_s=60, hold_s=60) -> list[float]:
    out = []
    for seed in seeds:
        run = pps_run(seed, lock_s, host_ppm=50.0)
        c = PpsClock()
        feed(c, run.events)
        t = int(run.edge_mono_ns[-1]) + hold_s * NS
        g = c.to_gps_ns(t)
        assert g.state is ClockState.HOLDOVER
        out.append(abs(g.t_gps_ns - run.truth_gps(t)))
    return out


def sample_errors(seed, duration_s, *, drdy, odr=ODR, poll_s=POLL_S, overruns=None):
    """Sample-time errors once locked; and the gaps against the truth; and the cost."""
    w = World(seed, host_ppm=50.0)
    pr = pps_run(seed, duration_s + 3, world=w)
    ar = accel_run(w, duration_s, seed=seed, odr_hz=odr, poll_s=poll_s, drift_ppm_s=0.1,
                   overruns=overruns)
    clock = PpsClock()
    sc = SampleClock(odr, clock)
    # one event stream in host order, as the appliance sees it
    evs = [(e[1], 0, e) for e in pr.events] + [(r["t_mono_ns"], 1, r) for r in ar.reads]
    evs.sort(key=lambda x: x[0])
    out, di, cost = [], 0, 0.0
    for _, kind, e in evs:
        if kind == 0:
            feed(clock, [e])
            continue
        t0 = time.process_time()
        if drdy:
            k = int(np.searchsorted(ar.drdy_mono_ns, e["t_mono_start_ns"]))
            if k > di:
                sc.add_drdy(ar.drdy_mono_ns[di:k])
                di = k
        got = sc.add_batch(e["n"], e["t_mono_start_ns"], e["t_mono_ns"], overrun=e["overrun"])
        cost += time.process_time() - t0
        locked = clock.status(e["t_mono_ns"]).state is ClockState.LOCKED
        out.extend((b, locked) for b in got)
    idx0 = ar.reads[0]["first"]
    errs = []
    for b, locked in out:
        if not len(b) or not locked or b.phase_source is PhaseSource.NOMINAL:
            continue
        truth = ar.sample_gps_ns[idx0 + b.first_index: idx0 + b.first_index + len(b)]
        errs.append(b.t_gps_ns - truth)
    gaps = [g.n_samples for b, _ in out for g in b.gaps]
    n = sum(len(b) for b, _ in out)
    return np.concatenate(errs).astype(float), gaps, ar.injected_gaps, cost / n * 1e6, n


def cost_us(seed=5, duration_s=60, drdy=False, reps=3) -> float:
    """CPU time per sample of SampleClock (+ the merge), clock fed beforehand; best of reps."""
    w = World(seed, host_ppm=50.0)
    pr = pps_run(seed, duration_s + 3, world=w)
    ar = accel_run(w, duration_s, seed=seed, odr_hz=ODR, poll_s=POLL_S)
    clock = PpsClock()
    feed(clock, pr.events)
    chunks, di = [], 0
    for r in ar.reads:
        k = int(np.searchsorted(ar.drdy_mono_ns, r["t_mono_start_ns"]))
        chunks.append(ar.drdy_mono_ns[di:k])
        di = k
    best, best_m = np.inf, np.inf
    for _ in range(reps):
        sc = SampleClock(ODR, clock)
        m = StreamMerger(max_delay_ns=1_500_000_000)
        t0 = time.process_time()
        for r, c in zip(ar.reads, chunks):
            if drdy:
                sc.add_drdy(c)
            sc.add_batch(r["n"], r["t_mono_start_ns"], r["t_mono_ns"], overrun=r["overrun"])
        t1 = time.process_time()
        sc2 = SampleClock(ODR, clock)
        t2 = time.process_time()
        for r, c in zip(ar.reads, chunks):
            if drdy:
                sc2.add_drdy(c)
            for b in sc2.add_batch(r["n"], r["t_mono_start_ns"], r["t_mono_ns"], overrun=r["overrun"]):
                if b.t_gps_ns is not None and len(b) and b.phase_source is not PhaseSource.NOMINAL:
                    now = int(b.t_gps_ns[-1]) + 5_000_000
                    m.push_accel(b.t_gps_ns, b.t_gps_ns, now, first_index=b.first_index)
                    m.pop(now)
        t3 = time.process_time()
        best = min(best, (t1 - t0) / sc.samples * 1e6)
        best_m = min(best_m, (t3 - t2) / sc2.samples * 1e6)
    return best, best_m


def rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="shorter runs, fewer seeds")
    a = ap.parse_args()
    seeds = range(3) if a.quick else range(20)
    dur = 120 if a.quick else 600
    run_seeds = (1,) if a.quick else (1, 2, 3)

    rows = []
    lp = lock_pulses(seeds)
    rows.append(("lock within 5 pulses", "<= 5", f"max {max(lp)}, median {int(np.median(lp))} pulses "
                 f"({len(lp)} seeds)", max(lp) <= 5))
    ho = holdover_errors(seeds)
    rows.append(("60 s holdover without PPS", "<= 1 ms", f"max {max(ho) / 1e3:.1f} us ({len(ho)} seeds)",
                 max(ho) <= 1e6))

    overruns = {20.0 + 23.0 * k: 0.15 + 0.07 * (k % 9) for k in range(int((dur - 30) / 23))}
    res_d = [sample_errors(s, dur, drdy=True, overruns=overruns) for s in run_seeds]
    e_d = np.concatenate([r[0] for r in res_d])
    rows.append(("sample time, DRDY wired", "<= 20 us RMS", f"{rms(e_d) / 1e3:.2f} us RMS", rms(e_d) <= 20e3))
    rows.append(("sample time, DRDY wired", "<= 100 us max", f"{np.abs(e_d).max() / 1e3:.1f} us max",
                 np.abs(e_d).max() <= 100e3))
    res_f = [sample_errors(s, dur, drdy=False, overruns=overruns) for s in run_seeds]
    e_f = np.concatenate([r[0] for r in res_f])
    rows.append(("sample time, FIFO read times only", "<= 100 us RMS",
                 f"{rms(e_f) / 1e3:.1f} us RMS (max {np.abs(e_f).max() / 1e3:.0f} us)", rms(e_f) <= 100e3))
    got = [g for r in res_d + res_f for g in r[1]]
    want = [g for r in res_d + res_f for g in r[2]]
    exact = sum(1 for g, w_ in zip(got, want) if g == w_) if len(got) == len(want) else 0
    rows.append(("overrun of N reported as a gap of N", "exactly N",
                 f"{exact}/{len(want)} overruns exact (N = {min(want)}..{max(want)})",
                 exact == len(want) and len(got) == len(want)))
    c_f, c_fm = cost_us(drdy=False)
    c_d, c_dm = cost_us(drdy=True)
    rows.append(("cost per accelerometer sample", "<= 2 us",
                 f"FIFO {c_f:.2f} us, DRDY {c_d:.2f} us (with the merge: {c_fm:.2f} / {c_dm:.2f} us)",
                 max(c_f, c_d) <= 2.0))

    print(__doc__.split("\n\n")[1])
    print(f"\nruns: {len(run_seeds)} x {dur} s at {ODR:.0f} Hz, reads every {POLL_S * 1e3:.0f} ms; "
          f"{len(lp)} seeds for lock and holdover\n")
    w = max(len(r[0]) for r in rows)
    for name, goal, fig, ok in rows:
        print(f"{name:<{w}}  goal {goal:<14} measured {fig:<58} {'ok' if ok else 'MISSED'}")
    # for comparison: the paper's 100 Hz read every 100 ms (a 10 ms sample period)
    e100 = np.concatenate([sample_errors(s, dur, drdy=False, odr=100.0, poll_s=0.1)[0] for s in run_seeds])
    print(f"\n(for comparison, FIFO read times only at 100 Hz read every 100 ms: "
          f"{rms(e100) / 1e3:.1f} us RMS, max {np.abs(e100).max() / 1e3:.0f} us)")


if __name__ == "__main__":
    main()
