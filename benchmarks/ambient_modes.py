"""Modes of random ambient decks, fused through ``fusion.pipeline.run``: the OMA identifier
(``fusion.oma``) against the old spectral peak picker (``fusion.spectrum.find_modes``).

Decks: the Wilford-like set (``drivers.sim.ambient.WILFORD_AMBIENT``: 1.72, 1.87,
2.104, 2.905, 10.05 Hz, damping 0.8-1.5 %) and decks drawn by ``draw_modes`` over
0.8-12 Hz, damping 0.5-2 %, 0.05-1.5 mm RMS, five modes at least 0.12 Hz apart;
the ADXL355's part errors, gravity, multipath and 5 mm GNSS noise
(``drivers.sim.trials.ambient_trial``), 600 s records (``--record-s``) at 125 Hz / 10 Hz, offline fusion.

Per mode: the fraction of seeds in which a found mode lies within 0.01 Hz of it, for the
identifier on the fused record ("found new"), the old peak picker ("found old"), the identifier
on the true motion itself ("on truth") and the oracle ("oracle f"): a Whittle fit of the true
SDOF spectra to the true motion's periodogram started at the truth
(``fusion.sdof_fit.refine_modes``: maximum likelihood given the true modes, about the best an
estimator does on this record with no sensor noise); the frequency scatter of the identifier
("sd f") and of the oracle ("or sd f") about the truth, so the estimator's shortfall reads
apart from the record's. (The twin is a Gaussian process, so its records scatter as a real
response's, f sqrt(zeta / (2 pi f T)) about the truth.) Also
spurious modes (found, none of the truth within 0.01 Hz) per seed, and of those the false ones
(none within ``FALSE_HZ``, 0.05 Hz: no misestimate of a true mode); the damping
ratio's relative error for modes found 10 dB or more above the noise floor, and
the fraction of those whose error is within 2 stated sigmas, and the same within 25 % for the
oracle ("or <=25%"). Beside the all-modes figures, the same for the modes the record lets
anyone find within 0.01 Hz in 95 % of seeds (``identifiable``: its own frequency scatter and
its height over the record's error floor), and each missed mode with its SNR, gap, damping and scatter.

What the record allows (``honest_bound``, columns "or res" and "or exp"): the oracle, started at
the truth, counts a hit wherever its fit stays there, also where the likelihood is flat (a weak
mode under a strong neighbour's skirt: stated sigmas of tens of mHz to kHz). Its hits are
counted only where its own Fisher information resolves them: "or res", a hit with a stated
frequency sigma <= 5.1 mHz (0.01 Hz at 1.96 sigma: the goal's 95 %), and "or exp", the share an
efficient estimator is expected to place within 0.01 Hz, the mean over the modes of
P(|e| <= 0.01 Hz) with e ~ N(0, the oracle's sigma) (0 where it has no fit). The sigma tells the
truth where it is small (the rms of the oracle's error over it is printed: 1.0-1.6). The
identifier's found share is held against "or exp"; the missed list marks the resolved modes.

The CPU of one
identification of the appliance's window (300 s at the ODR, one thread), and a
cross-check of the SSI poles against koma's ``covssi`` (Kvale et al., koma-python)
when it imports (never a runtime dependency): ``--koma-path`` where it is installed.

The identifier's settings were tuned on drawn decks 100-119 (``--drawn-first-seed 100``); the
figures are reported on decks 1-20 (the default), which no setting was chosen on.

``--sets bounded``: the same draws (the same frequencies and damping ratios seed for seed) with
each mode's RMS acceleration bounded by ``MAX_MODE_ACCEL_MPS2`` (``draw_modes``'s
``max_accel_rms_mps2``): the plain draw reaches 0.07-0.86 g RMS on decks 1-20, which no bridge
at rest does (1.5 mm at 12 Hz alone is 0.87 g; the Wilford-like deck is 0.02 g, the bounded
draw 0.02-0.04 g). 0.2 m/s^2 per mode is the Wilford-like deck's largest (1.72 Hz at 1 mm:
0.12 m/s^2) with room, and below the 0.5-0.7 m/s^2 that footbridge comfort limits (Setra 2006,
EN 1990 A2) allow under crowds.

``--record-s``: each deck's record length (default 600 s, the benchmark's figures). A mode's own
frequency scatter ``f sqrt(zeta / (2 pi f T))`` falls as 1 / sqrt(T): 12 Hz at 2 % scatters 7.7 mHz
over 600 s, 4.5 mHz over 1800 s, so a longer record says what record length the goal's 0.01 Hz in
95 % of seeds needs (the goal stays; the record is the user's to choose). The twin is drawn for
the record's length (its period four times it).

    python benchmarks/ambient_modes.py --seeds 20 [--sets wilford,drawn,bounded] [--record-s 600]
"""
from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")  # the Pi budget is per core; threads would hide it
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from scipy import special  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from drivers.sim.ambient import WILFORD_AMBIENT, draw_modes  # noqa: E402
from drivers.sim.trials import ambient_trial  # noqa: E402
from fusion import pipeline  # noqa: E402
from fusion.config import FusionConfig  # noqa: E402
from fusion.oma import check_spectrum, decimate, identify_modes, prepare  # noqa: E402
from fusion.sdof_fit import refine_modes  # noqa: E402
from fusion.spectrum import find_modes, noise_floor  # noqa: E402

TOL_HZ = 0.01
MAX_MODE_ACCEL_MPS2 = 0.2  # the bounded draw's limit on each mode's RMS acceleration


# a found mode this far from every true one is no misestimate of one (a 600 s record scatters a
# mode by at most ~8 mHz, 12 Hz at 2 %): a false mode, counted apart from the spurious ones
FALSE_HZ = 0.05


def match(truth_hz, found):
    """Greedy one-to-one nearest pairs within TOL_HZ: {truth index: found mode}, spurious count."""
    pairs = sorted((abs(m.freq_hz - f), i, j) for i, f in enumerate(truth_hz) for j, m in enumerate(found))
    ti, fj, out = set(), set(), {}
    for d, i, j in pairs:
        if d <= TOL_HZ and i not in ti and j not in fj:
            ti.add(i)
            fj.add(j)
            out[i] = found[j]
    return out, len(found) - len(fj)


def koma_poles(x, fs, cfg, koma_oma):
    """koma's covssi and stable poles on the same prepared series (decimated, high-passed)."""
    st = cfg.oma_settings()
    y, fsd = prepare(x, fs, st)
    i = int(round(st.lag_s * fsd))
    lam, phi, orders = koma_oma.covssi(y.reshape(-1, 1), fsd, i, np.arange(2, st.max_order + 1, 2),
                                       showinfo=False)
    # koma's default stability criteria (one channel: the MAC is always 1, the MPC undefined, so
    # its range is opened); the poles are then picked by the truth (within 2 % of it): a
    # cross-check of the method, not of an automatic picker
    lam_s, _, _, _ = koma_oma.find_stable_poles(
        lam, phi, orders, 2, valid_range={"freq": [0, np.inf], "damping": [0, 0.1], "mpc": [-np.inf, np.inf]})
    return np.abs(lam_s) / (2 * np.pi), -np.real(lam_s) / np.abs(lam_s)


def truth_snr_db(x, fs, cfg, truth_hz):
    """Each true mode's spectral peak over the identifier's noise floor in the fused record."""
    st = cfg.oma_settings()
    y, fsd = decimate(x, fs, st)
    sp = check_spectrum(y, fsd, st)  # the spectrum the identifier checks its candidates on
    ratio = sp.psd / noise_floor(sp, st.floor_width_hz, st.floor_quantile)
    return [float(10 * np.log10(ratio[np.abs(sp.freq_hz - f) <= 2.5 * (sp.freq_hz[1] - sp.freq_hz[0])].max()))
            for f in truth_hz]


def error_snr_db(x, true_m, fs, cfg, truth_hz):
    """Each true mode's peak in the true motion's spectrum over the record's own error floor: the
    median, within 0.5 Hz, of the spectrum of the fused height's error (fused minus truth). Not
    the identifier's floor (a running quantile of the fused spectrum, which a strong mode's skirt
    fills): this says whether the sensors left the mode above their noise."""
    st = cfg.oma_settings()
    yt, fsd = decimate(true_m, fs, st)
    ye, _ = decimate(np.asarray(x) - true_m, fs, st)
    spt, spe = check_spectrum(yt, fsd, st), check_spectrum(ye, fsd, st)
    f = spt.freq_hz
    df = f[1] - f[0]
    return [float(10 * np.log10(spt.psd[np.abs(f - fm) <= 2 * df].max() / np.median(spe.psd[np.abs(f - fm) <= 0.5])))
            for fm in truth_hz]


def run_set(name, decks, cfg, koma_oma=None, record_s: float = 600.0):
    print(f"\n== {name}: {len(decks)} seeds, {record_s:g} s records")
    rows = []  # per seed, per truth mode: (truth f, truth zeta, new mode or None, old found?, koma (f, z))
    spur_new, spur_old, acc_g, false_new = [], [], [], []
    for seed, modes in decks:
        d = ambient_trial(seed, duration_s=record_s, modes=modes)
        acc_g.append(float(np.sqrt(np.mean(d.motion.accel_mps2(d.t_gnss_s) ** 2))) / 9.80665)
        r = pipeline.run(d.t_accel_s, d.accel_mps2, d.t_gnss_s, d.height_m, d.quality, d.sigma_m, cfg=cfg)
        s = r.series
        fs = 1.0 / float(np.median(np.diff(s.time_s)))
        truth = [m.freq_hz for m in d.motion.modes]
        new, sn = match(truth, r.modes["fused"])
        old, so = match(truth, find_modes(s.height_m, fs, fmin_hz=cfg.multipath_cutoff_hz))
        # the same identifier on the true motion: the scatter a 600 s record of this deck leaves
        true_m = d.motion.height_m(s.time_s)
        ideal, _ = match(truth, identify_modes(true_m, fs, cfg.oma_settings()))
        yt, fst = prepare(true_m, fs, cfg.oma_settings())
        oracle = refine_modes(yt, fst, truth, [m.damping_ratio for m in d.motion.modes])
        spur_new.append(sn)
        spur_old.append(so)
        false_new.append(sum(min(abs(m.freq_hz - f) for f in truth) > FALSE_HZ for m in r.modes["fused"]))
        snr = truth_snr_db(s.height_m, fs, cfg, truth)
        snr_err = error_snr_db(s.height_m, true_m, fs, cfg, truth)
        kf = kz = None
        if koma_oma is not None:
            kf, kz = koma_poles(s.height_m, fs, cfg, koma_oma)
        for i, tm in enumerate(d.motion.modes):
            k = None
            if kf is not None:
                near = np.abs(kf - tm.freq_hz) < 0.02 * tm.freq_hz
                k = (float(np.median(kf[near])), float(np.median(kz[near]))) if near.any() else None
            near = min(r.modes["fused"], key=lambda m: abs(m.freq_hz - tm.freq_hz), default=None)
            gap = min((abs(o.freq_hz - tm.freq_hz) for o in d.motion.modes if o is not tm), default=np.inf)
            rows.append((tm.freq_hz, tm.damping_ratio, new.get(i), i in old, k, i in ideal, snr[i], near, oracle[i],
                         gap, s.time_s[-1] - s.time_s[0], snr_err[i]))
    print(f"the decks' RMS acceleration: {min(acc_g):.3f}-{max(acc_g):.3f} g")
    fn = np.array(false_new)
    print(f"false modes (no true mode within {FALSE_HZ:g} Hz: a spurious mode beyond a true one's misestimate) "
          f"per seed: mean {fn.mean():.2f}, max {fn.max()}, seeds with <= 1: {np.mean(fn <= 1):.2f}")
    return rows, spur_new, spur_old


# the stated frequency sigma at which TOL_HZ is 1.96 sigmas: a fit that places a mode this well
# places it within TOL_HZ in 95 % of records, the goal's rate
RESOLVED_SIGMA_HZ = TOL_HZ / 1.96


def oracle_resolved(r) -> bool:
    """The oracle's hit (within TOL_HZ) on a frequency its own Fisher information holds to
    ``RESOLVED_SIGMA_HZ``: the record, not its start at the truth, placed it (see ``honest_bound``)."""
    o = r[8]
    return o is not None and abs(o.freq_hz - r[0]) <= TOL_HZ and o.freq_std_hz <= RESOLVED_SIGMA_HZ


def oracle_expected(r) -> float:
    """The chance that an efficient estimator places this mode within TOL_HZ on this record:
    P(|e| <= TOL_HZ), e ~ N(0, the oracle's stated sigma); 0 where the oracle has no fit."""
    o = r[8]
    if o is None or not np.isfinite(o.freq_std_hz) or not o.freq_std_hz > 0:
        return 0.0
    return float(special.erf(TOL_HZ / (o.freq_std_hz * np.sqrt(2.0))))


def honest_bound(rows):
    """What the record allows: the oracle's hits counted only where the record resolves them.

    The oracle is started at the truth, and where the periodogram holds no information on a
    mode's frequency (a weak mode under a strong neighbour's skirt: the likelihood is flat
    there) its fit stays at the start and counts a hit, with a stated sigma of tens of mHz to
    kHz. Its sigma is the Fisher information at its optimum, the Cramer-Rao bound of the record
    for the model it fits; it tells the truth where it is small (printed: rms of the oracle's
    error over its sigma), so it, not whether the fit moved (a resolved fit moves by its own
    scatter, which may be nothing; an unresolved one can move its damping and not its centre),
    says which hits are the record's. Two figures: the modes *resolved* (a hit with a stated
    sigma <= ``RESOLVED_SIGMA_HZ``: within 0.01 Hz in 95 % of records, the goal's standard),
    and the share an efficient estimator is *expected* to find within 0.01 Hz (the mean of
    ``oracle_expected``: a mode of 7 mHz sigma counts 0.85, a flat fit 0)."""
    res = [r for r in rows if oracle_resolved(r)]
    exp = float(np.mean([oracle_expected(r) for r in rows]))
    fit = [r for r in rows if r[8] is not None and r[8].freq_std_hz < 2 * TOL_HZ]
    z = np.array([(r[8].freq_hz - r[0]) / r[8].freq_std_hz for r in fit])
    hits = np.mean([r[8] is not None and abs(r[8].freq_hz - r[0]) <= TOL_HZ for r in rows])
    print(f"  what the record allows: the oracle's hits with a stated sigma <= {RESOLVED_SIGMA_HZ * 1e3:.1f} mHz "
          f"(resolved) {len(res)} of {len(rows)} ({len(res) / len(rows):.2f}); its expected share within "
          f"{TOL_HZ:g} Hz {exp:.2f} (all its hits {hits:.2f}); "
          f"of the resolved modes found new {np.mean([r[2] is not None for r in res]) if res else np.nan:.2f}, "
          f"on truth {np.mean([r[5] for r in res]) if res else np.nan:.2f}; the oracle's error over its sigma "
          f"(sigma < {2 * TOL_HZ:g} Hz, {len(z)} fits): rms {np.sqrt(np.mean(z ** 2)) if len(z) else np.nan:.2f}")


def med(a) -> float:
    return float(np.median(a)) if len(a) else float("nan")


def summarise(rows, spur_new, spur_old, per_mode: bool):
    n_seeds = len(spur_new)
    keyf = (lambda r: round(r[0], 3)) if per_mode else (lambda r: "all")
    groups: dict = {}
    for r in rows:
        groups.setdefault(keyf(r), []).append(r)
    print(f"{'mode':>8} {'found new':>10} {'found old':>10} {'on truth':>9} {'zeta':>6} {'n>=10dB':>8} "
          f"{'|dz/z| med':>10} {'<=25%':>6} {'in 2 sd':>8} {'|df| med Hz':>11} {'koma |df|':>10} {'koma |dz/z|':>11} "
          f"{'sd f Hz':>8} {'oracle f':>9} {'or res':>7} {'or exp':>7} {'or <=25%':>9} {'or sd f':>8}")
    for k, g in groups.items():
        fn = np.mean([r[2] is not None for r in g])
        fo = np.mean([r[3] for r in g])
        strong = [r for r in g if r[2] is not None and r[2].snr_db >= 10.0 and np.isfinite(r[2].damping_ratio)]
        rel = np.array([abs(r[2].damping_ratio - r[1]) / r[1] for r in strong])
        sd_ok = np.array([abs(r[2].damping_ratio - r[1]) <= 2 * r[2].damping_std for r in strong
                          if np.isfinite(r[2].damping_std)])
        dfs = np.array([abs(r[2].freq_hz - r[0]) for r in g if r[2] is not None])
        kr = np.array([abs(r[4][1] - r[1]) / r[1] for r in g if r[4] is not None])
        kd = np.array([abs(r[4][0] - r[0]) for r in g if r[4] is not None])
        fi = np.mean([r[5] for r in g])
        orc = [r for r in g if r[8] is not None]
        of = np.mean([abs(r[8].freq_hz - r[0]) <= TOL_HZ for r in orc]) if orc else np.nan
        oz = np.mean([abs(r[8].damping_ratio - r[1]) <= 0.25 * r[1] for r in orc]) if orc else np.nan
        osd = float(np.std([r[8].freq_hz - r[0] for r in orc])) if orc else np.nan
        # the identifier's own scatter about the truth (its found modes)
        isd = float(np.std([r[2].freq_hz - r[0] for r in g if r[2] is not None])) if fn else np.nan
        zeta = np.mean([r[1] for r in g])
        print(f"{k!s:>8} {fn:>10.2f} {fo:>10.2f} {fi:>9.2f} {zeta:>6.3f} {len(strong):>8d} "
              f"{med(rel):>10.3f} {np.mean(rel <= 0.25) if len(rel) else np.nan:>6.2f} "
              f"{np.mean(sd_ok) if len(sd_ok) else np.nan:>8.2f} {med(dfs):>11.4f} {med(kd):>10.4f} {med(kr):>11.3f} "
              f"{isd:>8.4f} {of:>9.2f} {np.mean([oracle_resolved(r) for r in g]):>7.2f} "
              f"{np.mean([oracle_expected(r) for r in g]):>7.2f} {oz:>9.2f} {osd:>8.4f}")
    for lo, hi in ((10.0, np.inf), (6.0, 10.0), (-np.inf, 6.0)):
        g = [r for r in rows if lo <= r[6] < hi]
        if g:
            print(f"  true modes {lo:>5} to {hi:<4} dB over the floor in the fused record: {len(g):3d}, "
                  f"found new {np.mean([r[2] is not None for r in g]):.2f}, old {np.mean([r[3] for r in g]):.2f}")
    # a mode found past 0.01 Hz but within 2 of its stated sigmas is the record's scatter, not a miss
    in_sd = [r[7] is not None and abs(r[7].freq_hz - r[0]) <= max(TOL_HZ, 2 * r[7].freq_std_hz) for r in rows]
    print(f"  found within 0.01 Hz or 2 stated sigma (new): {np.mean(in_sd):.2f}")
    identifiable(rows)
    honest_bound(rows)
    sn, so = np.array(spur_new), np.array(spur_old)
    all_found = {}
    for i, r in enumerate(rows):
        all_found.setdefault(i // 5, []).append(r[2] is not None)
    every = np.mean([all(v) for v in all_found.values()])
    print(f"seeds with every mode found (new): {every:.2f}; spurious per seed new: mean {sn.mean():.2f}, "
          f"max {sn.max()}, seeds with <= 1: {np.mean(sn <= 1):.2f}; old: mean {so.mean():.2f}, max {so.max()}")
    return n_seeds


def record_scatter_hz(f_hz, zeta, duration_s):
    """A mode's frequency scatter from record to record, whatever the estimator: f sqrt(zeta / (2 pi f T))."""
    return f_hz * np.sqrt(zeta / (2 * np.pi * f_hz * duration_s))


def identifiable(rows, min_snr_db: float = 10.0):
    """The same figures for the modes the record lets anyone find within TOL_HZ, beside the all-modes ones.

    The goal asks for each mode within TOL_HZ in 95 % of seeds. A record's own frequency
    scatter (``record_scatter_hz``, whatever the estimator) allows that only when TOL_HZ is at
    least 1.96 of its sigmas: 10.05 Hz at 1 % over 600 s scatters 5.0 mHz (2.0 sigmas), 12 Hz at
    2 % 7.7 mHz (1.3 sigmas: within 0.01 Hz in 80 % of records at best). A mode is counted
    identifiable when it meets that and its peak stands ``min_snr_db`` (the goal's 10 dB) over
    the record's own error floor (``error_snr_db``). The misses of the identifier are listed with
    what they had: both SNRs (over the error floor and over the identifier's floor), the gap to
    the nearest mode, damping, scatter, and whether the oracle and the identifier on the true
    motion found them."""
    ok = [r for r in rows if 1.96 * record_scatter_hz(r[0], r[1], r[10]) <= TOL_HZ and r[11] >= min_snr_db]
    if ok:
        print(f"  identifiable modes (record scatter <= {TOL_HZ / 1.96:.4f} Hz, >= {min_snr_db:g} dB over the "
              f"record's error floor): {len(ok)} of {len(rows)}; found new {np.mean([r[2] is not None for r in ok]):.2f}, "
              f"on truth {np.mean([r[5] for r in ok]):.2f}, oracle "
              f"{np.mean([r[8] is not None and abs(r[8].freq_hz - r[0]) <= TOL_HZ for r in ok]):.2f}")
    missed = [r for r in rows if r[2] is None]
    for r in missed:
        near = "none" if r[7] is None else f"{r[7].freq_hz - r[0]:+.4f} Hz"
        orc = r[8] is not None and abs(r[8].freq_hz - r[0]) <= TOL_HZ
        orc_sd = "none" if r[8] is None else f"{r[8].freq_std_hz * 1e3:.3g} mHz"
        print(f"    missed {r[0]:7.3f} Hz zeta {r[1]:.4f} snr {r[11]:5.1f} dB over the error, {r[6]:5.1f} over the floor; gap {r[9]:.3f} Hz "
              f"scatter {record_scatter_hz(r[0], r[1], r[10]):.4f} Hz nearest found {near:>12} "
              f"oracle {'yes' if orc else 'no'} (sigma {orc_sd}{', resolved' if oracle_resolved(r) else ''}) "
              f"on truth {'yes' if r[5] else 'no'}")


def cpu_per_run(cfg, odr_hz=125.0):
    window_s = cfg.modes_window_s
    d = ambient_trial(0, duration_s=window_s, accel_hz=odr_hz)
    r = pipeline.run(d.t_accel_s, d.accel_mps2, d.t_gnss_s, d.height_m, d.quality, d.sigma_m, cfg=cfg)
    x, st = r.series.height_m, cfg.oma_settings()
    identify_modes(x, odr_hz, st)

    def best_cpu_s(fn, n=5):
        """The least CPU of n runs: on a shared machine the others' load only ever adds."""
        out = []
        for _ in range(n):
            t0 = time.process_time()
            fn()
            out.append(time.process_time() - t0)
        return min(out)

    cpu = best_cpu_s(lambda: identify_modes(x, odr_hz, st))
    old = best_cpu_s(lambda: find_modes(x, odr_hz, fmin_hz=cfg.multipath_cutoff_hz))
    every = cfg.modes_every_s
    print(f"\nCPU per identification of a {window_s:.0f} s window at {odr_hz:g} Hz (one thread, this machine): "
          f"{cpu * 1e3:.1f} ms (old peak picker {old * 1e3:.1f} ms); every {every:g} s (modes.every_s) that is "
          f"{cpu / every * 1e3:.2f} ms per data-second ({cpu / every * 100:.2f} % of one core); best of 5, "
          f"load average {os.getloadavg()[0]:.2f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--sets", default="wilford,drawn",
                    help="which deck sets, comma-separated: wilford, drawn, bounded (drawn with each mode's "
                         "RMS acceleration bounded)")
    ap.add_argument("--drawn-first-seed", type=int, default=1,
                    help="the drawn decks' first seed: 1 reports (held out), 100 is the set the settings were tuned on")
    ap.add_argument("--record-s", type=float, default=600.0,
                    help="each deck's record length in seconds (600: the benchmark's figures; longer says "
                         "what record the goal needs)")
    ap.add_argument("--koma-path", default=None, help="a directory holding koma-python (cross-check only)")
    a = ap.parse_args(argv)
    koma_oma = None
    if a.koma_path:
        sys.path.insert(0, a.koma_path)
    try:
        import koma.oma as koma_oma  # noqa: F811
    except ImportError:
        print("koma-python not importable: no cross-check")
    cfg = FusionConfig()
    sets = a.sets.split(",")
    if "wilford" in sets:
        rows, sn, so = run_set("Wilford-like ambient deck", [(s, WILFORD_AMBIENT) for s in range(a.seeds)], cfg,
                               koma_oma, a.record_s)
        summarise(rows, sn, so, per_mode=True)
    if "drawn" in sets:
        first = a.drawn_first_seed
        drawn = [(first + s, draw_modes(np.random.default_rng(first + s))) for s in range(a.seeds)]
        rows, sn, so = run_set(f"drawn decks {first}-{first + a.seeds - 1} (0.8-12 Hz, 0.5-2 %, 0.05-1.5 mm)",
                               drawn, cfg, koma_oma, a.record_s)
        summarise(rows, sn, so, per_mode=False)
    if "bounded" in sets:
        first = a.drawn_first_seed
        drawn = [(first + s, draw_modes(np.random.default_rng(first + s), max_accel_rms_mps2=MAX_MODE_ACCEL_MPS2))
                 for s in range(a.seeds)]
        rows, sn, so = run_set(f"bounded drawn decks {first}-{first + a.seeds - 1} (the same draws, each mode "
                               f"<= {MAX_MODE_ACCEL_MPS2:g} m/s^2 RMS)", drawn, cfg, koma_oma,
                               a.record_s)
        summarise(rows, sn, so, per_mode=False)
    cpu_per_run(cfg)


if __name__ == "__main__":
    main()
