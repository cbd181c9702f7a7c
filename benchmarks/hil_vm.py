"""Figures of the hardware-in-the-loop VM (tests/hil): preparation, boot, in-VM checks.

Goal (issue 7): the whole HIL test under ~2 minutes in CI, bounded by timeouts.

Method. ``--fresh`` prepares into an empty cache directory (apt index, kernel
packages, modules, initramfs: what a new CI machine does); otherwise the
user's cache is used as the tests use it. One VM boot then runs the in-VM
checks exactly as ``tests/hil`` does. Printed: preparation wall time, QEMU
wall time and the guest's uptime at the init's milestones (kernel to /init,
module loading and 9p mounts, the guest's Python run), the in-VM import and
per-check times, and the PPS path's figures: the latency from the start of
the ``pull`` write to the kernel's edge timestamp, the pacing misses, and
the clock's jitter estimate (converted back to VM time).

The VM runs under TCG on a shared 2-core machine, so every time here moves
with the machine's load; the load average is printed beside them.

Run: .venv/bin/python benchmarks/hil_vm.py [--fresh]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.hil import vm  # noqa: E402
from tests.hil.conftest import REPO, guest_script  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fresh", action="store_true", help="prepare into an empty cache dir")
    ap.add_argument("--timeout-s", type=float, default=110.0)
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="hil-bench-") as tmp:
        cache = Path(tmp) / "cache" if args.fresh else vm.CACHE_DIR
        t = time.monotonic()
        try:
            img = vm.prepare(cache, refresh=False)
        except vm.HilUnavailable as e:
            print(f"HIL VM unavailable: {e}")
            return 1
        prep_s = time.monotonic() - t
        run = vm.run_vm(img, guest_script(), Path(tmp) / "share", timeout_s=args.timeout_s, project=REPO)
        res_path = Path(tmp) / "share" / "results.json"
        if not res_path.exists():
            print(f"no results (qemu rc {run.returncode}):\n{run.console[-2000:]}")
            return 1
        res = json.loads(res_path.read_text())
    ms = run.milestones
    pps = res["checks"]["gpio_sim_pps"]["data"]
    lat_us = sorted((r["t_edge_ns"] - r["t_before_ns"]) / 1e3 for r in pps["rows"])
    fig = {
        "kernel": img.kernel_version,
        "prepare_s": round(prep_s, 1),
        "prepared_from": "cache" if img.from_cache else "network",
        "qemu_wall_s": round(run.wall_s, 1),
        "boots": run.boots,
        "kernel_to_init_s": ms.get("init"),
        "modules_and_mounts_s": round(ms["guest command"] - ms["init"], 2) if len(ms) == 3 else None,
        "guest_run_s": round(ms["done"] - ms["guest command"], 1) if len(ms) == 3 else None,
        "guest_python_start_s": round(res["python_start_s"], 1) if res.get("python_start_s") else None,
        "guest_imports_s": round(res["import_s"], 1),
        "checks_s": {k: round(v["s"], 2) for k, v in res["checks"].items()},
        "checks_ok": {k: v["ok"] for k, v in res["checks"].items()},
        "pps_write_to_stamp_us": {"median": round(statistics.median(lat_us)), "max": round(lat_us[-1])},
        "pps_pulses": {"planned": pps["n_pulses"], "written": len(pps["rows"]),
                       "late_not_written": len(pps["late_skipped"]), "period_ms": pps["period_ns"] / 1e6},
        "pps_clock": {"state": pps["final"]["state"],
                      "jitter_vm_us": round(pps["final"]["jitter_ns"] / pps["k"] / 1e3, 1),
                      "edges_rejected": pps["final"]["edges_rejected"],
                      "pulses_missed": pps["final"]["pulses_missed"]},
        "load_average_1min": [round(load0, 1), round(os.getloadavg()[0], 1)],
    }
    print(json.dumps(fig, indent=1))
    return 0 if all(fig["checks_ok"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
