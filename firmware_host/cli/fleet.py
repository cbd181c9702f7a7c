"""``midspan fleet``: many boxes' recordings re-processed on a Dask cluster, and reports.

    midspan fleet reprocess ARCHIVE... --out DIR [--scheduler ADDR] [--config FILE]
                            [--workers N] [--decimate N] [--force] [--storage-options FILE]
    midspan fleet report DIR [--plot DIR]

``reprocess`` runs every ``*.mcap`` under the ARCHIVE folders or URLs (``s3://bucket/prefix``:
credentials and endpoint from ``--storage-options`` or the environment, AWS_ACCESS_KEY_ID,
AWS_SECRET_ACCESS_KEY, AWS_ENDPOINT_URL) through the replay path of ``midspan replay`` and
writes Parquet tables under DIR, partitioned by box and day::

    DIR/state/box=<id>/day=<YYYY-MM-DD>/*.parquet    fused state per sample (every Nth: --decimate)
    DIR/windows/...    per window: completeness, deflection range and RMS, mean height
    DIR/modes/...      per analysis window and mode: frequency, damping and their 1-sigma
    DIR/events/...     changes of health, of each device, of each alarm
    DIR/run-report.json   done (cut-off files flagged, each file's warnings), skipped, failed with the reason

A finished input (same size and etag/mtime) is skipped unless --force. Without --scheduler a
local cluster of --workers processes runs the tasks; with it, the workers of that cluster
(each needs midspan installed and the ARCHIVE paths or URLs reachable).
"""
from __future__ import annotations

import argparse
import json
import os
import sys

from . import args as kinds


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("fleet", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="fleet_command", metavar="ACTION")
    sub.required = True
    r = sub.add_parser("reprocess", help="re-run recordings of many boxes on Dask into Parquet tables")
    r.add_argument("archive", nargs="+", metavar="ARCHIVE", type=kinds.archive_input,
                   help="MCAP files, folders of them (recursive) or URLs such as s3://bucket/prefix")
    r.add_argument("--out", metavar="DIR", required=True, type=kinds.output_dir, help="the tables' folder")
    r.add_argument("--scheduler", metavar="ADDR", type=kinds.scheduler_address,
                   help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786 (default: a local cluster)")
    r.add_argument("--config", metavar="FILE", type=kinds.toml_file,
                   help="re-process with this configuration (default: each recording's own)")
    r.add_argument("--workers", metavar="N", type=kinds.positive_int, default=os.cpu_count() or 1,
                   help="worker processes of the local cluster, one thread each (default: the cores)")
    r.add_argument("--decimate", metavar="N", type=kinds.positive_int, default=1,
                   help="keep every Nth fused sample in the state table (default 1: all)")
    r.add_argument("--window-s", metavar="S", type=kinds.positive_float, default=60.0,
                   help="length of the statistics windows (default 60)")
    r.add_argument("--retries", metavar="N", type=kinds.non_negative_int, default=2,
                   help="times a failed file is tried again before it is reported (default 2)")
    r.add_argument("--storage-options", metavar="FILE", type=kinds.options_file,
                   help="JSON or TOML table of fsspec options for the URLs (key, secret, client_kwargs...)")
    r.add_argument("--mode", choices=("best", "exact"), default="best",
                   help="as midspan replay: best = the offline estimate from the whole file (default), "
                        "exact = the live stream again (docs/reprocess.md); a part done in the other mode "
                        "is redone only with --force")
    r.add_argument("--force", action="store_true", help="re-process files already done")
    r.add_argument("--json", action="store_true", help="print the run report as JSON")
    r.set_defaults(func=_reprocess)
    rep = sub.add_parser("report", help="per box: modes over time, deflection envelope, completeness")
    rep.add_argument("dir", metavar="DIR", type=kinds.input_dir, help="the tables' folder (fleet reprocess --out)")
    rep.add_argument("--plot", metavar="DIR", type=kinds.output_dir, help="write PNG plots into DIR (needs matplotlib)")
    rep.add_argument("--json", action="store_true", help="print the summary as JSON")
    rep.set_defaults(func=_report)


def _reprocess(args) -> int:
    from ..fleet.run import reprocess
    from ..fleet.sources import storage_options

    report = reprocess(args.archive, args.out, scheduler=args.scheduler, workers=args.workers, config=args.config,
                       decimate=args.decimate, window_s=args.window_s, force=args.force, retries=args.retries,
                       options=storage_options(args.storage_options), mode=args.mode)
    if args.json:
        json.dump(report, sys.stdout, indent=2)
        print()
    else:
        print(f"fleet reprocess: {len(report['done'])} done, {len(report['skipped'])} skipped (already done), "
              f"{len(report['failed'])} failed in {report['wall_s']:.1f} s -> {args.out}")
        for url in report["cut"]:
            print(f"  cut off mid-write, read up to the cut: {url}")
        for url, said in report["warnings"].items():
            for w in said:
                print(f"  warning: {url}: {w}")
        for f in report["failed"]:
            reason = f["reason"]  # (it may start with the file, as the run report keeps it)
            print(f"  failed: {f['url']}: {reason[len(f['url']) + 2:] if reason.startswith(f['url'] + ': ') else reason}")
        for why in report.get("report_not_written", []):
            print(f"  run report not written: {why}")
        if "report_not_written" not in report:
            print(f"  run report: {os.path.join(args.out, 'run-report.json')}")
    return 1 if report["failed"] or report.get("report_not_written") else 0


def _report(args) -> int:
    from ..fleet.report import fleet_report, print_summary

    summary = fleet_report(args.dir, plot_dir=args.plot)
    if args.json:
        json.dump(summary, sys.stdout, indent=2)
        print()
    else:
        print_summary(summary)
    return 0
