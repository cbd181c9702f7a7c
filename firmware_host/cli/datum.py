"""``midspan datum``: show, set or clear the datum deflection is measured from.

The datum is the deck's rest height (ellipsoidal, metres); the box keeps it in
``datum.file`` (see docs/datum.md). A box that is running picks up a change
within a second and records it (``/health``, a new ``datum`` metadata record).

  midspan datum show
  midspan datum set --from RECORDINGS [--last-s 600]   # mean of the last 10 min of fused height
  midspan datum set --height-m 100.0421 [--sigma-m 0.002]
  midspan datum clear                                  # back to datum.height_m of the configuration
"""
from __future__ import annotations

import argparse
import json
import time
from collections import Counter, deque

import numpy as np

from .. import config
from ..datum import Datum, DatumError, DatumStore, configured_datum, datum_from_heights
from ..errors import ConfigError
from . import args as kinds


#: The longest --last-s: a year (a datum is the deck's rest over the last minutes; a span no
#: recording holds would overflow the nanosecond window), and the shortest, a second.
LAST_S_MAX = 365 * 86400.0


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("datum", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="datum_command", metavar="ACTION")
    sub.required = True
    show = sub.add_parser("show", help="print the datum in force and where it comes from")
    show.add_argument("--json", action="store_true", help="print it as JSON")
    s = sub.add_parser("set", help="set the datum from recordings or a given height, and store it")
    what = s.add_mutually_exclusive_group(required=True)
    what.add_argument("--from", dest="from_", metavar="FILE.mcap|DIR", type=kinds.mcap_input,
                      help="the mean fused height of the last --last-s seconds of these recordings")
    what.add_argument("--height-m", type=kinds.config_key("datum.height_m"), metavar="H",
                      help="this ellipsoidal height, in metres")
    s.add_argument("--last-s", type=kinds.float_in(1.0, LAST_S_MAX, "s"), default=600.0, metavar="S",
                   help="with --from: average the last S seconds of fused height (default 600)")
    s.add_argument("--sigma-m", type=kinds.non_negative_float, metavar="S",
                   help="with --height-m: its 1-sigma, if known")
    clear = sub.add_parser("clear", help="forget the stored datum (the configuration's datum.height_m, "
                                         "if any, is in force again)")
    for q in (show, s, clear):
        where = q.add_mutually_exclusive_group()
        where.add_argument("--config", metavar="FILE", type=kinds.toml_file,
                           help="the box's configuration (its datum.file and datum.height_m; default: the defaults)")
        where.add_argument("--file", metavar="PATH", type=kinds.output_file,
                           help="the datum file itself, instead of the configuration's datum.file")
    show.set_defaults(func=_show)
    s.set_defaults(func=_set)
    clear.set_defaults(func=_clear)


def _store(args, *, replacing: bool = False) -> DatumStore:
    """The datum store of ``args``; ``replacing`` (set, clear): a file that cannot be read is
    opened with no datum in force, to be written over or removed (what the box, riding out such a
    file, tells the operator to do), where ``show`` refuses it naming it."""
    cfg = config.load(args.config) if getattr(args, "config", None) else config.default()
    path = getattr(args, "file", None) or cfg["datum.file"]
    if not path:
        raise ConfigError(f"{args.config or 'the configuration'}: datum.file is empty, so the datum is not "
                          f"stored anywhere; give --file PATH or set datum.file")
    return DatumStore(path, configured_datum(cfg, time.time_ns()), open_unreadable=replacing)


def _writing(store: DatumStore, change):
    """``change()`` of the store, a refused write (permissions, a read-only card) said in one line."""
    try:
        return change()
    except OSError as exc:
        raise DatumError(f"cannot change the datum in {store.path}: {exc.strerror or exc} "
                         f"(run as the box's user, or give --file)") from None


def describe(d: Datum | None) -> str:
    if d is None:
        return "none: deflection is not known and the long-period alarm is not evaluated"
    h = d.to_health()
    sigma = "sigma unknown" if d.sigma_m is None else f"sigma {d.sigma_m:.4f} m"
    return f"{d.height_m:.4f} m (ellipsoidal), {sigma}, {d.source}, set {h['set_utc']}" + \
        (f": {d.note}" if d.note else "")


def _show(args) -> int:
    store = _store(args)
    d = store.current()
    if args.json:
        print(json.dumps({"file": str(store.path), "stored": store.path.exists(),
                          "datum": None if d is None else d.to_health()}, indent=2))
        return 0
    origin = f"stored in {store.path}" if store.path.exists() else \
        f"not stored ({store.path} does not exist); " + ("the configuration's" if d is not None else "none configured")
    print(f"datum: {describe(d)}\n  ({origin})")
    return 0


def fused_heights(paths, last_s: float) -> tuple[np.ndarray, np.ndarray, Counter]:
    """The last ``last_s`` seconds of fused height in recordings (GPS ns, m), and the
    receiver's solution types over that span."""
    from ..mcap_read import iter_messages

    runs: deque[tuple[np.ndarray, np.ndarray]] = deque()
    fixes: deque[tuple[int, str]] = deque()
    window_ns = int(last_s * 1e9)
    for m in iter_messages(paths, topics=["/fusion/state", "/gnss/fix"]):
        d = m.data
        if m.topic == "/gnss/fix":
            fixes.append((int(d["t_gps_ns"]), str(d.get("fix_type"))))
            continue
        t = np.asarray(d["t_gps_ns"], dtype=np.int64)
        h = np.array([np.nan if x is None else x for x in d["height_m"]], dtype=float)
        if len(t):
            runs.append((t, h))
            while runs and runs[0][0][-1] < t[-1] - window_ns:
                runs.popleft()
    if not runs:
        raise DatumError(f"{', '.join(map(str, paths)) if not isinstance(paths, str) else paths}: "
                         f"no /fusion/state in the recording(s): nothing to set the datum from")
    t = np.concatenate([r[0] for r in runs])
    h = np.concatenate([r[1] for r in runs])
    t0 = t[-1] - window_ns
    types = Counter(ft for tf, ft in fixes if t0 <= tf <= t[-1])
    return t, h, types


def _set(args) -> int:
    store = _store(args, replacing=True)
    if args.from_ is not None:
        if args.sigma_m is not None:
            raise ConfigError("--sigma-m goes with --height-m; with --from the sigma is computed")
        t, h, types = fused_heights(args.from_, args.last_s)
        d = datum_from_heights(t, h, args.last_s, time.time_ns(), "command", args.from_)
        span_s = (t[-1] - t[max(0, int(np.searchsorted(t, t[-1] - int(args.last_s * 1e9))))]) / 1e9
        if span_s < 0.9 * args.last_s:
            print(f"midspan datum: note: the recording(s) hold only {span_s:.1f} s of fused height, "
                  f"not the {args.last_s:g} s asked for")
        fixed, total = types.get("rtk_fixed", 0), sum(types.values())
        if total and fixed < total:
            print(f"midspan datum: note: {total - fixed} of {total} receiver epochs in that span were not "
                  f"RTK-fixed ({dict(types)}); the datum may be off by their error")
    else:
        if args.last_s != 600.0:
            raise ConfigError("--last-s goes with --from")
        d = Datum(args.height_m, time.time_ns(), "command", args.sigma_m, "given to midspan datum set")
    before = store.current()
    was = f"unreadable: {store.unreadable}" if store.unreadable else describe(before)
    _writing(store, lambda: store.set(d))
    print(f"datum set: {describe(d)}\n  (was: {was}; stored in {store.path})")
    return 0


def _clear(args) -> int:
    store = _store(args, replacing=True)
    now = _writing(store, store.clear)
    print(f"datum cleared from {store.path}; in force now: {describe(now)}")
    return 0
