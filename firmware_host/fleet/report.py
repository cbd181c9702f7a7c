"""``midspan fleet report DIR``: what the tables of ``fleet reprocess`` say, per box.

- modes over time: per mode track and day, the median frequency and damping and their
  scatter (standard deviation over the day's windows), with the windows' own 1-sigma, and the
  least damping the windows resolve (``fusion.resolution.damping_floor``): a damping below it is
  printed as that bound;
- the deflection envelope per day: the dynamic part's least and greatest value and its
  greatest window RMS, and the long-period deflection's range where a datum was known;
- data completeness per day: the fused data's seconds against the day's 86,400, and the
  mean completeness of the windows that hold data (gaps inside the recordings);
- health and alarm events per day.

Written as ``DIR/report/summary.json`` and CSV files beside it; with ``--plot``, PNG plots
(matplotlib, the optional ``plot`` dependency).
"""
from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as ds

from fusion.resolution import damping_floor

from ..errors import MidspanError
from .store import write_json

DAY_S = 86_400.0


def read_table(root: str | Path, name: str, skipped: list[str] | None = None) -> pa.Table | None:
    """One table of all boxes and days (the ``box`` and ``day`` columns from the folder names).

    A part file that cannot be read (not Parquet, cut short) or whose columns are of other types
    than the table's (each column's type in most of its files) is left out and said in
    ``skipped`` (``"PATH: why"``): the rest of the table is reported."""
    from collections import Counter

    import pyarrow.parquet as pq

    folder = Path(root) / name
    if not folder.is_dir():
        return None
    files = sorted(str(f) for f in folder.rglob("*.parquet")
                   if not any(part.startswith((".", "_")) for part in f.relative_to(folder).parts))
    schemas, why = {}, {}
    for f in files:
        try:
            schemas[f] = pq.read_schema(f)
        except (pa.ArrowException, OSError, ValueError) as exc:
            why[f] = "not a readable Parquet file: " + " ".join(str(exc).split())
    types = Counter((n, str(sch.field(n).type)) for sch in schemas.values() for n in sch.names)
    usual = {}
    for (n, t), k in types.most_common():
        usual.setdefault(n, t)
    for f, sch in schemas.items():
        other = [n for n in sch.names if str(sch.field(n).type) != usual[n]]
        if other:
            why[f] = "column " + ", ".join(f"{n} is {sch.field(n).type}, not {usual[n]}" for n in other)
    good = [f for f in files if f not in why]
    if skipped is not None:
        skipped.extend(f"{f}: {why[f]}" for f in files if f in why)
    if not good:
        return None
    dataset = ds.dataset(good, format="parquet", partitioning="hive", partition_base_dir=str(folder))
    table = dataset.to_table()
    # hive partitioning may read a day folder as a date: the report keeps text days
    return table.set_column(table.schema.get_field_index("day"), "day", table.column("day").cast(pa.string())) \
        if "day" in table.schema.names else table


def _distinct(table: pa.Table | None, name: str, duplicated: dict[str, int]) -> pa.Table | None:
    """``table`` with each row once. Re-processing is deterministic, so a row equal in every
    column to another is the same recording re-processed from two places (a copy in another
    folder, a mirror given with the archive), which would count its data twice; a window a file
    boundary splits gives two rows that differ. How many were dropped goes in ``duplicated``."""
    if table is None or table.num_rows < 2:
        return table
    once = table.group_by(table.column_names, use_threads=False).aggregate([])
    if once.num_rows < table.num_rows:
        duplicated[name] = table.num_rows - once.num_rows
        return once.select(table.column_names)
    return table


def _groups(table: pa.Table, keys: list[str]) -> dict[tuple, dict[str, np.ndarray]]:
    cols = {n: table.column(n).to_numpy(zero_copy_only=False) for n in table.schema.names}
    keyed = list(zip(*(cols[k] for k in keys)))
    out: dict[tuple, list[int]] = {}
    for i, key in enumerate(keyed):
        out.setdefault(tuple(str(k) for k in key), []).append(i)
    return {k: {n: v[idx] for n, v in cols.items()} for k, idx in sorted(out.items())}


def _stat(x: np.ndarray, fn) -> float | None:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(fn(x)) if len(x) else None


def _damping_text(m: dict) -> str:
    """A track's damping as printed: below the floor its windows resolve, only that bound."""
    z, floor = m["damping"], m.get("damping_floor")
    if z is None:
        return ""
    if floor is not None and z < floor:
        return f", damping below {floor:.4f} (narrower than its windows resolve)"
    return f", damping {z:.4f} (scatter {m['damping_scatter']:.4f})"


def fleet_report(root: str, *, plot_dir: str | None = None) -> dict:
    """The summary of every box in ``root`` (see the module docstring), written beside the tables."""
    skipped: list[str] = []
    duplicated: dict[str, int] = {}
    windows, modes, events = (_distinct(read_table(root, n, skipped), n, duplicated)
                              for n in ("windows", "modes", "events"))
    if windows is None:
        unread = [w for w in skipped if w.startswith(str(Path(root) / "windows"))]
        raise MidspanError(f"{root}: no windows table (run midspan fleet reprocess --out {root} first)" if not unread
                           else f"{root}: no readable windows table ({len(unread)} file(s) skipped; the first: "
                                f"{unread[0]})")
    boxes: dict[str, dict] = {}
    for (box, day), w in _groups(windows, ["box", "day"]).items():
        covered_s = float(np.sum(w["completeness"] * w["window_s"]))
        b = boxes.setdefault(box, {"days": {}, "modes": [], "events": {}})
        b["days"][day] = {
            "data_s": covered_s, "completeness_of_day": covered_s / DAY_S,
            "window_completeness_mean": _stat(w["completeness"], np.mean), "windows": int(len(w["completeness"])),
            "dynamic_min_m": _stat(w["dynamic_min_m"], np.min), "dynamic_max_m": _stat(w["dynamic_max_m"], np.max),
            "dynamic_rms_max_m": _stat(w["dynamic_rms_m"], np.max),
            "deflection_min_m": _stat(w["deflection_min_m"], np.min),
            "deflection_max_m": _stat(w["deflection_max_m"], np.max),
        }
    if modes is not None and modes.num_rows:
        track = pa.array([f"track {t}" if t is not None else f"mode {m}"
                          for t, m in zip(modes.column("track_id").to_pylist(), modes.column("mode").to_pylist())])
        for (box, day, name), m in _groups(modes.append_column("track", track), ["box", "day", "track"]).items():
            boxes.setdefault(box, {"days": {}, "modes": [], "events": {}})["modes"].append({
                "day": day, "track": name, "windows": int(len(m["freq_hz"])),
                "freq_hz": _stat(m["freq_hz"], np.median), "freq_scatter_hz": _stat(m["freq_hz"], np.std),
                "freq_sigma_hz": _stat(m["freq_std_hz"], np.median),
                "damping": _stat(m["damping"], np.median), "damping_scatter": _stat(m["damping"], np.std),
                "damping_sigma": _stat(m["damping_std"], np.median),
                # below it the windows hold the mode as a line: its damping is not told by them
                "damping_floor": _stat(damping_floor(m["freq_hz"], m["window_s"]), np.median)})
    if events is not None and events.num_rows:
        for (box, day, kind, state), e in _groups(events, ["box", "day", "kind", "state"]).items():
            per_day = boxes.setdefault(box, {"days": {}, "modes": [], "events": {}})["events"].setdefault(day, {})
            per_day[f"{kind} {state}"] = int(len(e["t_gps_ns"]))
    summary = {"root": str(root), "boxes": boxes, "skipped_files": skipped, "duplicated_rows": duplicated}
    out = Path(root) / "report"
    write_json(out / "summary.json", summary)
    _write_csvs(out, boxes)
    if plot_dir:
        summary["plots"] = plot(root, boxes, modes, plot_dir)
    return summary


def _write_csvs(out: Path, boxes: dict) -> None:
    days = [{"box": box, "day": day, **v} for box, b in boxes.items() for day, v in sorted(b["days"].items())]
    modes = [{"box": box, **m} for box, b in boxes.items() for m in b["modes"]]
    for name, rows in (("days.csv", days), ("modes.csv", modes)):
        path = out / name
        with open(path, "w", newline="") as fh:
            if rows:
                w = csv.DictWriter(fh, fieldnames=list(rows[0]))
                w.writeheader()
                w.writerows(rows)


def plot(root: str, boxes: dict, modes: pa.Table | None, folder: str) -> list[str]:
    """PNG plots per box: modes over time (frequency and damping with their 1-sigma), the
    deflection envelope per day, the completeness per day."""
    try:
        import matplotlib
    except ImportError:
        raise MidspanError("--plot needs matplotlib, the optional 'plot' dependency: "
                           "pip install 'midspan[plot]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(folder, exist_ok=True)
    files = []
    for box, b in boxes.items():
        safe = box.replace("/", "_")
        days = sorted(b["days"])
        fig, ax = plt.subplots(3, 1, figsize=(10, 9))
        if modes is not None and modes.num_rows:
            m = modes.filter(pc.equal(modes.column("box"), box))
            t_s = (m.column("t_gps_ns").to_numpy() - (m.column("t_gps_ns").to_numpy().min() if m.num_rows else 0)) / 3600e9
            f = m.column("freq_hz").to_numpy(zero_copy_only=False)
            ax[0].errorbar(t_s, f, yerr=np.nan_to_num(m.column("freq_std_hz").to_numpy(zero_copy_only=False)),
                           fmt=".", alpha=0.6)
            ax[1].errorbar(t_s, m.column("damping").to_numpy(zero_copy_only=False),
                           yerr=np.nan_to_num(m.column("damping_std").to_numpy(zero_copy_only=False)), fmt=".", alpha=0.6)
        ax[0].set_ylabel("frequency [Hz]")
        ax[1].set_ylabel("damping ratio")
        ax[1].set_xlabel("hours since the first window")
        ax[0].set_title(f"{box}: modes over time (1-sigma bars)")
        lo = [b["days"][d]["dynamic_min_m"] or 0.0 for d in days]
        hi = [b["days"][d]["dynamic_max_m"] or 0.0 for d in days]
        ax[2].fill_between(range(len(days)), lo, hi, alpha=0.4, step="mid", label="dynamic")
        ax[2].set_xticks(range(len(days)), days, rotation=30, fontsize=7)
        ax[2].set_ylabel("deflection envelope [m]")
        ax2 = ax[2].twinx()
        ax2.plot(range(len(days)), [100 * b["days"][d]["completeness_of_day"] for d in days], "k.-")
        ax2.set_ylabel("data completeness [% of day]")
        fig.tight_layout()
        path = os.path.join(folder, f"fleet-{safe}.png")
        fig.savefig(path, dpi=90)
        plt.close(fig)
        files.append(path)
    return files


def print_summary(summary: dict) -> None:
    for box, b in summary["boxes"].items():
        days = sorted(b["days"])
        total = sum(b["days"][d]["data_s"] for d in days)
        print(f"box {box}: {len(days)} day(s), {total / 3600:.2f} h of fused data")
        for d in days:
            v = b["days"][d]
            env = (f"dynamic {v['dynamic_min_m']:+.4f}..{v['dynamic_max_m']:+.4f} m"
                   if v["dynamic_min_m"] is not None else "no fused data")
            print(f"  {d}: {100 * v['completeness_of_day']:.2f} % of the day, {env}")
        for m in b["modes"]:
            if m["freq_hz"] is not None:
                damp = _damping_text(m)
                print(f"  {m['day']} {m['track']}: {m['freq_hz']:.3f} Hz (scatter {m['freq_scatter_hz']:.3f}){damp} "
                      f"over {m['windows']} window(s)")
    for why in summary.get("skipped_files", []):
        print(f"  warning: table file skipped: {why}")
    for name, n in summary.get("duplicated_rows", {}).items():
        print(f"  warning: {n} row(s) of the {name} table appear twice (the same recording re-processed "
              "from two places?): counted once")
    for path in summary.get("plots", []):
        print(f"  plot: {path}")
    print(f"  summary: {os.path.join(summary['root'], 'report', 'summary.json')} (and days.csv, modes.csv)")
