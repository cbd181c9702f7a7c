"""The OMA identifier on records nobody here generated (``tests/data/modes/README.md``):

1. E. Cheynet's Lysefjord-bridge displacement record (a simulation), against its target
   modes and against koma's ``covssi`` when koma-python imports (``--koma-path``; never a
   runtime dependency). The band is the record's (a suspension bridge: 0.1-1.5 Hz), with
   lags and blocks scaled to its periods (40 s lags, 5-minute blocks).
2. A *measured* record: the vertical accelerometer ACC01 of the Munich test bridge
   (Jaelani et al. 2023), 720 s at 100 Hz on a load-test day, against the modes the bridge's
   own team identified (from another record, which the source does not name) and lists
   by family (vertical, torsional, transverse). The acceleration itself, band 2-40 Hz.

Every other setting is the appliance's.

    python benchmarks/external_modes.py [--koma-path DIR]
"""
from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from fusion.oma import OmaSettings, identify_modes, prepare  # noqa: E402

DATA = os.path.join(os.path.dirname(__file__), "..", "tests", "data", "modes")
RECORD = os.path.join(DATA, "lysefjord_sim_rz1.npz")
SETTINGS = OmaSettings(fmin_hz=0.1, fmax_hz=1.5, lag_s=40.0, block_min_s=300.0, floor_width_hz=0.3)
MUNICH = os.path.join(DATA, "munich_test_bridge_acc01z.npz")
MUNICH_SETTINGS = OmaSettings(fmin_hz=2.0, fmax_hz=40.0)
FAMILIES = ("vertical", "torsional", "transverse")


def munich() -> None:
    """The measured record: each mode found beside the published mode nearest it."""
    d = np.load(MUNICH)
    a = d["acc_z_g"].astype(float) * 9.80665
    fs = float(d["fs_hz"])
    found = identify_modes(a - a.mean(), fs, MUNICH_SETTINGS)
    pub = sorted((float(f), float(z), fam) for fam in FAMILIES
                 for f, z in zip(d[f"{fam}_hz"], d[f"{fam}_damping"]))
    print(f"\nmeasured: Munich test bridge ACC01 z, {len(a) / fs:.0f} s at {fs:g} Hz from {d['start']}, "
          f"{np.std(a) * 1e3:.2f} mm/s^2 RMS, band {MUNICH_SETTINGS.fmin_hz:g}-{MUNICH_SETTINGS.fmax_hz:g} Hz")
    print(f"{'found Hz':>9} {'sd':>7} {'zeta':>7} {'sd':>7} {'snr dB':>6} | {'published':>9} {'zeta':>6} "
          f"{'family':>10} {'off Hz':>7}")
    near = 0
    for m in found:
        f0, z0, fam = min(pub, key=lambda p: abs(p[0] - m.freq_hz))
        near += abs(f0 - m.freq_hz) < 0.02 * f0
        print(f"{m.freq_hz:>9.4f} {m.freq_std_hz:>7.4f} {m.damping_ratio:>7.4f} {m.damping_std:>7.4f} "
              f"{m.snr_db:>6.1f} | {f0:>9.3f} {z0:>6.3f} {fam:>10} {m.freq_hz - f0:>+7.3f}")
    seen = sum(any(abs(m.freq_hz - p[0]) < 0.02 * p[0] for m in found) for p in pub if 2 <= p[0] <= 40)
    print(f"modes found: {len(found)}, within 2 % of a published one: {near}; "
          f"published modes in the band found within 2 %: {seen} of {sum(2 <= p[0] <= 40 for p in pub)}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--koma-path", default=None, help="a directory holding koma-python (cross-check only)")
    a = ap.parse_args(argv)
    d = np.load(RECORD)
    x, fs = d["rz_m"].astype(float), float(d["fs_hz"])
    target_f, target_z = d["target_fn_hz"], d["target_damping"]
    found = identify_modes(x, fs, SETTINGS)
    kf = kz = None
    if a.koma_path:
        sys.path.insert(0, a.koma_path)
    try:
        import koma.oma as ko

        y, fsd = prepare(x, fs, SETTINGS)
        lam, phi, orders = ko.covssi(y.reshape(-1, 1), fsd, int(round(SETTINGS.lag_s * fsd)),
                                     np.arange(2, SETTINGS.max_order + 1, 2), showinfo=False)
        lam_s, _, _, _ = ko.find_stable_poles(
            lam, phi, orders, 2, valid_range={"freq": [0, np.inf], "damping": [0, 0.1], "mpc": [-np.inf, np.inf]})
        kf, kz = np.abs(lam_s) / (2 * np.pi), -np.real(lam_s) / np.abs(lam_s)
    except ImportError:
        print("koma-python not importable: no cross-check")
    print(f"record: {len(x) / fs:.0f} s at {fs:g} Hz, sensor at {float(d['position_m']):.1f} m along the span")
    print(f"{'target Hz':>9} {'zeta':>6} | {'found Hz':>9} {'sd':>7} {'zeta':>7} {'sd':>7} {'snr dB':>6} | "
          f"{'koma Hz':>8} {'zeta':>7}")
    for f0, z0 in zip(target_f, target_z):
        m = min(found, key=lambda m: abs(m.freq_hz - f0)) if found else None
        m = m if m is not None and abs(m.freq_hz - f0) < 0.03 * f0 else None
        k = ""
        if kf is not None:
            near = np.abs(kf - f0) < 0.03 * f0
            k = f"{np.median(kf[near]):>8.4f} {np.median(kz[near]):>7.4f}" if near.any() else f"{'-':>8} {'-':>7}"
        mine = (f"{m.freq_hz:>9.4f} {m.freq_std_hz:>7.4f} {m.damping_ratio:>7.4f} {m.damping_std:>7.4f} "
                f"{m.snr_db:>6.1f}") if m else f"{'none':>9} {'':>7} {'':>7} {'':>7} {'':>6}"
        print(f"{f0:>9.4f} {z0:>6.3f} | {mine} | {k}")
    extra = [m for m in found if all(abs(m.freq_hz - f0) >= 0.03 * f0 for f0 in target_f)]
    print(f"modes found: {len(found)}, of which not near a target: {len(extra)}")
    munich()


if __name__ == "__main__":
    main()
