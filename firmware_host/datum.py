"""The datum: the reference height the deck's deflection is measured from.

GNSS gives the antenna's *ellipsoidal* height (45 m, 100 m, ...); what an
engineer asks about is how far the deck has moved from where it rests. The
datum is that resting height, and ``deflection = height - datum``.

A datum is set in one of five ways (:data:`DATUM_SOURCES`): the
configuration (``datum.height_m``), the commissioning command (``midspan
datum set``, from the last minutes of fused height in recordings or a given
number), a Modbus holding-register write (when ``modbus.allow_writes``),
learned by the appliance as the mean fused height over the first
``datum.learn_s`` seconds of RTK-fixed data when no datum exists, or an MQTT
command (when ``mqtt.commands_enabled`` and ``datum_setpoint_m`` is in
``mqtt.commands``; docs/mqtt.md).

:class:`DatumStore` holds the one in force and persists it as JSON, written
atomically (``alarms._write_json_atomically``) next to the thresholds, so it
survives restarts. The stored datum wins over the configuration's (as the
stored thresholds win over ``[alarms]``); deleting the file (``midspan datum
clear``) brings the configuration's back. The file may be changed by another
process (the commissioning command on a running box): :meth:`DatumStore.reload_if_changed`
picks that up.

:class:`DatumLearner` is the learning, as a pure accumulator of fused samples.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .alarms import _write_json_atomically
from .errors import ConfigError

#: How a datum was set; the index is the code the Modbus map exports (0 = no datum).
DATUM_SOURCES: tuple[str, ...] = ("config", "command", "modbus", "learned", "mqtt")
#: Ellipsoidal heights a deck can have (the Dead Sea shore to high passes), m.
HEIGHT_MIN_M, HEIGHT_MAX_M = -500.0, 9000.0
#: The latest time a datum can be set at: UTC Unix ns in an int64 (the recordings' and
#: the Modbus map's type), 2262-04-11.
SET_UTC_NS_MAX = 2**63 - 1
#: Heights averaged into a datum that spread more than this (std) are not a deck at
#: rest: a deck deflects centimetres to decimetres, a stand-alone fix metres.
MAX_SPREAD_M = 0.5


class DatumError(ConfigError):
    """A datum value or file is not usable; the message says which and why."""


def check_datum_height(value: object, where: str = "datum height") -> float:
    """``value`` as a float if it is a plausible ellipsoidal height, else :class:`DatumError`."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise DatumError(f"{where}: {value!r} is not a number")
    v = float(value)
    if not math.isfinite(v) or not HEIGHT_MIN_M <= v <= HEIGHT_MAX_M:
        raise DatumError(f"{where}: {v!r} m is outside [{HEIGHT_MIN_M:g}, {HEIGHT_MAX_M:g}] m "
                         f"(an ellipsoidal height)")
    return v


def source_code(datum: "Datum | None") -> int:
    """The Modbus code of how ``datum`` was set: 0 none, then 1 + index in :data:`DATUM_SOURCES`."""
    return 0 if datum is None else 1 + DATUM_SOURCES.index(datum.source)


@dataclass(frozen=True)
class Datum:
    """One reference height, with when and how it was set."""

    height_m: float                # ellipsoidal height of the antenna at rest
    set_utc_ns: int                # when it was set, UTC Unix ns
    source: str                    # one of DATUM_SOURCES
    sigma_m: float | None = None   # 1-sigma of height_m; None = not known
    note: str = ""                 # what it was computed from, for people

    def __post_init__(self) -> None:
        object.__setattr__(self, "height_m", check_datum_height(self.height_m))
        if self.source not in DATUM_SOURCES:
            raise DatumError(f"datum source {self.source!r} is not one of {', '.join(DATUM_SOURCES)}")
        if isinstance(self.set_utc_ns, bool) or not isinstance(self.set_utc_ns, (int, np.integer)) \
                or not 0 <= self.set_utc_ns <= SET_UTC_NS_MAX:
            raise DatumError(f"datum set_utc_ns must be an integer in 0..{SET_UTC_NS_MAX} (UTC ns), "
                             f"got {self.set_utc_ns!r}")
        object.__setattr__(self, "set_utc_ns", int(self.set_utc_ns))
        if self.sigma_m is not None:
            # a number, not a text or a truth value that float() would take
            ok = not isinstance(self.sigma_m, bool) and isinstance(self.sigma_m, (int, float, np.integer, np.floating))
            s = float(self.sigma_m) if ok else math.nan
            if not math.isfinite(s) or s < 0:
                raise DatumError(f"datum sigma_m must be a finite number >= 0 or absent, got {self.sigma_m!r}")
            object.__setattr__(self, "sigma_m", s)
        if not isinstance(self.note, str):
            raise DatumError(f"datum note must be a text, got {self.note!r}")

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping, where: str = "datum") -> "Datum":
        if not isinstance(d, Mapping):
            raise DatumError(f"{where}: expected a JSON object, got {type(d).__name__}")
        unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise DatumError(f"{where}: unknown key(s) {', '.join(sorted(unknown))}")
        missing = {"height_m", "set_utc_ns", "source"} - set(d)
        if missing:
            raise DatumError(f"{where}: missing key(s) {', '.join(sorted(missing))}")
        try:
            return cls(**dict(d))
        except DatumError as exc:
            raise DatumError(f"{where}: {exc}") from None

    def to_health(self) -> dict:
        """For ``/health`` and the MCAP metadata: JSON-ready, the time also as ISO UTC."""
        t = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(self.set_utc_ns // 1_000_000_000))
        return {"height_m": self.height_m, "sigma_m": self.sigma_m, "source": self.source,
                "set_utc_ns": self.set_utc_ns, "set_utc": t, "note": self.note}


def datum_health(datum: Datum | None, learning: dict | None = None) -> dict:
    """The ``/health`` (and metadata) entry of the datum in force, or why there is none."""
    if datum is not None:
        return {"state": "set", **datum.to_health()}
    out: dict = {"state": "none", "reason": "no datum: deflection is not known and the long-period "
                                            "alarm is not evaluated (set one: midspan datum set)"}
    if learning is not None:
        out["learning"] = learning
    return out


def datum_metadata(datum: Datum | None) -> dict:
    """The MCAP metadata record ``datum`` of a recording: the datum in force, or none."""
    return datum_health(datum)


class DatumStore:
    """Thread-safe holder of the datum in force, persisted to ``path`` (or not, if None).

    ``initial`` is the configuration's datum, in force while no file exists.
    A corrupt file is an error naming the file, not a silent fall back; with ``open_unreadable``
    (the running box) a file that cannot be read at the start leaves no datum in force (neither
    the configuration's nor a learned one: the file's, once mended, is the operator's), and
    ``unreadable`` says why until the file reads (:meth:`reload_if_changed`).
    """

    def __init__(self, path: str | os.PathLike | None = None, initial: Datum | None = None, *,
                 open_unreadable: bool = False) -> None:
        self._lock = threading.Lock()
        self.path = Path(path) if path is not None else None
        self.initial = initial
        self._stat: tuple | None = None
        self._current = initial
        self.unreadable = ""  # why the file could not be read when the store opened; "" once it reads
        if self.path is not None:
            try:
                self._current = self._read()
            except DatumError as exc:
                if not open_unreadable:
                    raise
                self._current, self.unreadable = None, str(exc)

    def _file_stat(self) -> tuple | None:
        try:
            st = self.path.stat()
        except FileNotFoundError:
            return None
        return (st.st_ino, st.st_mtime_ns, st.st_size)

    def _read(self) -> Datum | None:
        # the file's identity is taken before it is read and kept only once it parsed,
        # so that a file that cannot be read is tried (and reported) again
        stat = self._file_stat()
        if stat is None:
            self._stat = None
            return self.initial
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
        except (OSError, ValueError, RecursionError) as exc:  # (JSON nested too deep: RecursionError)
            raise DatumError(f"{self.path}: cannot read the datum: {exc}") from exc
        datum = Datum.from_dict(data, where=str(self.path))
        self._stat = stat
        return datum

    def current(self) -> Datum | None:
        return self._current

    def set(self, datum: Datum) -> Datum:
        """Make ``datum`` the one in force and persist it."""
        if not isinstance(datum, Datum):
            raise TypeError(f"DatumStore.set() takes a Datum, got {type(datum).__name__}")
        with self._lock:
            if self.path is not None:
                _write_json_atomically(self.path, datum.as_dict())
                self._stat = self._file_stat()
                self.unreadable = ""
            self._current = datum
            return datum

    def hold(self, datum: Datum) -> Datum:
        """Make ``datum`` the one in force in this process without persisting it (the file
        could not be written: the caller reports why)."""
        with self._lock:
            self._current = datum
            return datum

    def clear(self) -> Datum | None:
        """Forget the stored datum; the configuration's (if any) is in force again and returned."""
        with self._lock:
            if self.path is not None:
                try:
                    self.path.unlink()
                except FileNotFoundError:
                    pass
                self._stat = None
                self.unreadable = ""
            self._current = self.initial
            return self._current

    def reload_if_changed(self) -> bool:
        """Re-read the file if another process changed it since; True if the datum changed.

        A file that became unreadable keeps the datum in force and raises
        :class:`DatumError` (the caller reports it).
        """
        if self.path is None:
            return False
        with self._lock:
            if self._file_stat() == self._stat and not self.unreadable:
                return False
            before = self._current
            self._current = self._read()
            self.unreadable = ""
            return self._current != before


class DatumLearner:
    """The mean fused height over the first ``learn_s`` s of one unbroken RTK-fixed spell.

    :meth:`on_fix` is told every receiver epoch; a spell is broken by an
    epoch that is not RTK-fixed or by no fixed epoch for ``max_fix_gap_s``,
    and learning then starts over (a float spell or an outage is not the
    deck's rest height). :meth:`push` takes fused samples (GPS ns, m) and
    returns the :class:`Datum` once the window is full, else None. The sigma
    is the standard deviation of the heights averaged: the spread of the deck
    over the window, not the (much smaller) error of the mean of correlated
    samples. Not thread-safe.
    """

    def __init__(self, learn_s: float, max_fix_gap_s: float = 1.0) -> None:
        if not (math.isfinite(learn_s) and learn_s > 0):
            raise DatumError(f"datum.learn_s must be > 0 to learn, got {learn_s!r}")
        self.learn_ns = int(learn_s * 1e9)
        self.max_gap_ns = int(max_fix_gap_s * 1e9)
        self._spell_start: int | None = None
        self._last_fixed: int | None = None
        self._reset()

    def _reset(self) -> None:
        self.n = 0
        self._sum = 0.0
        self._sumsq = 0.0
        self.t_first_gps_ns: int | None = None
        self.t_last_gps_ns: int | None = None
        self._h0 = 0.0

    def restart(self) -> None:
        """Start the window over (the datum learned was cleared); the fixed spell goes on."""
        self._reset()

    def on_fix(self, t_gps_ns: int, rtk_fixed: bool) -> None:
        t = int(t_gps_ns)
        if not rtk_fixed:
            self._spell_start = self._last_fixed = None
            self._reset()
            return
        if self._last_fixed is None or t - self._last_fixed > self.max_gap_ns:
            self._spell_start = t
            self._reset()
        self._last_fixed = t

    def progress(self) -> dict:
        """For ``/health``: how much of the window is filled."""
        done = 0.0 if self.t_first_gps_ns is None else (self.t_last_gps_ns - self.t_first_gps_ns) / 1e9
        return {"learn_s": self.learn_ns / 1e9, "learned_s": round(done, 3), "samples": self.n,
                "rtk_fixed": self._spell_start is not None}

    def push(self, t_gps_ns: np.ndarray, height_m: np.ndarray, utc_ns: int) -> Datum | None:
        if self._spell_start is None:
            return None
        t = np.asarray(t_gps_ns, dtype=np.int64)
        h = np.asarray(height_m, dtype=float)
        ok = (t >= self._spell_start) & (t <= self._last_fixed) & np.isfinite(h)
        if not ok.any():
            return None
        t, h = t[ok], h[ok]
        if self.t_first_gps_ns is None:
            self.t_first_gps_ns = int(t[0])
        self.t_last_gps_ns = int(t[-1])
        # sums about the first height: squares of 100 m-large values would lose the mm
        if self.n == 0:
            self._h0 = float(h[0])
        d = h - self._h0
        self.n += len(h)
        self._sum += float(d.sum())
        self._sumsq += float(d @ d)
        if self.t_last_gps_ns - self.t_first_gps_ns < self.learn_ns:
            return None
        mean = self._sum / self.n
        var = max(0.0, self._sumsq / self.n - mean * mean)
        span_s = (self.t_last_gps_ns - self.t_first_gps_ns) / 1e9
        return Datum(self._h0 + mean, int(utc_ns), "learned", math.sqrt(var),
                     f"mean of {self.n} fused heights over {span_s:.1f} s of RTK-fixed data")


def datum_from_heights(t_gps_ns: np.ndarray, height_m: np.ndarray, last_s: float, utc_ns: int,
                       source: str = "command", what: str = "") -> Datum:
    """The mean of the last ``last_s`` seconds of fused heights (sigma: their standard deviation)."""
    t = np.asarray(t_gps_ns, dtype=np.int64)
    h = np.asarray(height_m, dtype=float)
    ok = np.isfinite(h)
    t, h = t[ok], h[ok]
    if len(t) == 0:
        raise DatumError(f"{what or 'the data'}: no finite fused height to set the datum from")
    keep = t > t[-1] - int(last_s * 1e9)  # the last last_s seconds of samples, not one more
    t, h = t[keep], h[keep]
    if float(np.std(h)) > MAX_SPREAD_M:
        raise DatumError(f"{what or 'the data'}: the fused heights of the last {last_s:g} s spread over "
                         f"{np.min(h):.3f}..{np.max(h):.3f} m (std {np.std(h):.3f} m): not a deck at rest "
                         f"(recordings of different boxes or runs, or no RTK); choose the files or --last-s")
    span_s = (t[-1] - t[0]) / 1e9
    return Datum(float(np.mean(h)), int(utc_ns), source, float(np.std(h)),
                 f"mean of {len(h)} fused heights over the last {span_s:.1f} s"
                 + (f" of {what}" if what else ""))


def configured_datum(cfg, utc_ns: int) -> Datum | None:
    """The configuration's datum (``datum.height_m``; 0 = none), stamped with ``utc_ns``."""
    h = float(cfg["datum.height_m"])
    return None if h == 0.0 else Datum(h, int(utc_ns), "config", None, "datum.height_m of the configuration")


def store_from_config(cfg, utc_ns: int, *, open_unreadable: bool = False) -> DatumStore:
    """The datum store the configuration asks for (``datum.file``, ``datum.height_m``)."""
    return DatumStore(cfg["datum.file"] or None, configured_datum(cfg, utc_ns), open_unreadable=open_unreadable)


def datum_from_metadata(meta: Mapping[str, Mapping[str, str]]) -> Datum | None:
    """The datum a recording's ``datum`` metadata record holds (None: none, or an older
    recording without the record), so that a replay measures from the same datum."""
    rec = meta.get("datum")
    if not rec or rec.get("state") != "set":
        return None
    try:
        sigma = json.loads(rec.get("sigma_m", "null"))
        return Datum(float(rec["height_m"]), int(rec["set_utc_ns"]), rec["source"], sigma, rec.get("note", ""))
    except (KeyError, ValueError, TypeError) as exc:
        raise DatumError(f"the recording's datum metadata is not usable ({type(exc).__name__} {exc})") from None
