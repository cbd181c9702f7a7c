"""Structural alarms with hysteresis, and the thresholds they compare against.

Three alarms, each a comparison of one metric with one limit:

- ``dynamic``: the peak absolute dynamic deflection over the statistics
  window (``peak_m``). The instantaneous value crosses zero twice per cycle,
  so an alarm on it would chatter; the windowed envelope does not.
- ``long_period``: the absolute long-period (quasi-static) deflection from
  the datum (``firmware_host.datum``): the slow part of height minus datum.
  Without a datum it is not known, so the alarm is not evaluated (and
  ``/health`` says so): the slow part of the ellipsoidal height itself is
  tens of metres, not a deflection.
- ``freq_shift``: the relative shift, in percent, of the reported mode
  frequency nearest the configured baseline frequency. Stiffness loss shows
  up first as a drop of a natural frequency. When the modes come from
  tracks (``fusion.mode_track``), the alarm follows one track: the one
  nearest the baseline when it was chosen, for as long as it lives, so a
  mode drifting away from the baseline stays the one measured even when a
  neighbouring mode comes nearer the baseline than it.

Hysteresis: an alarm sets when ``metric > limit`` and clears only when
``metric < limit * (1 - hysteresis_frac)``. A metric that is not a finite
number (no data yet, no mode found) leaves the alarm as it was: missing data
is not evidence that the structure is back to normal.

Thresholds are held by a :class:`ThresholdStore`, which range-checks every
change (:data:`THRESHOLD_SPECS` is the one table of names, units, ranges and
defaults; the Modbus holding registers are built from it) and persists them
to a small JSON file written atomically, so a value written by SCADA
survives a restart.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import threading
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from .atomic_write import write_bytes_atomic
from .errors import ConfigError


@dataclass(frozen=True)
class ThresholdSpec:
    """One alarm threshold: its allowed range (inclusive) and default."""

    name: str
    unit: str
    minimum: float
    maximum: float
    default: float
    description: str


#: Every threshold, in register order. Ranges are what a bridge deck can
#: sensibly have: millimetres to metres of deflection, 0.05-100 Hz modes.
THRESHOLD_SPECS: tuple[ThresholdSpec, ...] = (
    ThresholdSpec("dynamic_limit_m", "m", 0.001, 5.0, 0.05,
                  "alarm when the windowed peak |dynamic deflection| exceeds this"),
    ThresholdSpec("long_period_limit_m", "m", 0.001, 5.0, 0.10,
                  "alarm when |long-period deflection| exceeds this"),
    ThresholdSpec("freq_baseline_hz", "Hz", 0.05, 100.0, 2.0,
                  "baseline natural frequency the shift is measured from"),
    ThresholdSpec("freq_shift_limit_pct", "%", 0.1, 50.0, 5.0,
                  "alarm when the nearest mode differs from the baseline by more than this"),
    ThresholdSpec("hysteresis_frac", "1", 0.0, 0.9, 0.2,
                  "an alarm clears when its metric falls below limit * (1 - this)"),
)
SPEC_BY_NAME: dict[str, ThresholdSpec] = {s.name: s for s in THRESHOLD_SPECS}


class ThresholdError(ConfigError):
    """A threshold value is unknown, not a number or outside its range."""


@dataclass(frozen=True)
class AlarmThresholds:
    """A complete, range-checked set of thresholds (see :data:`THRESHOLD_SPECS`)."""

    dynamic_limit_m: float = SPEC_BY_NAME["dynamic_limit_m"].default
    long_period_limit_m: float = SPEC_BY_NAME["long_period_limit_m"].default
    freq_baseline_hz: float = SPEC_BY_NAME["freq_baseline_hz"].default
    freq_shift_limit_pct: float = SPEC_BY_NAME["freq_shift_limit_pct"].default
    hysteresis_frac: float = SPEC_BY_NAME["hysteresis_frac"].default

    def __post_init__(self) -> None:
        for spec in THRESHOLD_SPECS:
            check_threshold(spec.name, getattr(self, spec.name))

    def as_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)

    def replaced(self, changes: Mapping[str, float]) -> "AlarmThresholds":
        """A copy with ``changes`` applied; raises :class:`ThresholdError` naming the bad one."""
        for name, value in changes.items():
            check_threshold(name, value)
        return dataclasses.replace(self, **{k: float(v) for k, v in changes.items()})


def check_threshold(name: str, value: object) -> float:
    """Return ``value`` as a float if it is allowed for ``name``, else raise :class:`ThresholdError`."""
    spec = SPEC_BY_NAME.get(name)
    if spec is None:
        raise ThresholdError(f"unknown alarm threshold {name!r}; known: {', '.join(SPEC_BY_NAME)}")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ThresholdError(f"threshold {name}: {value!r} is not a number")
    v = float(value)
    if not math.isfinite(v) or not spec.minimum <= v <= spec.maximum:
        raise ThresholdError(
            f"threshold {name}: {v!r} {spec.unit} is outside [{spec.minimum}, {spec.maximum}]")
    return v


class ThresholdStore:
    """Thread-safe holder of the current thresholds, persisted to ``path`` (or not, if None).

    On construction the file, if present, wins over ``initial`` (it holds what
    an operator last wrote over Modbus). A corrupt or out-of-range file is an
    error naming the file and key rather than a silent reset to defaults.
    """

    def __init__(self, path: str | os.PathLike | None = None,
                 initial: AlarmThresholds | Mapping[str, float] | None = None) -> None:
        self._lock = threading.Lock()
        self.path = Path(path) if path is not None else None
        if isinstance(initial, AlarmThresholds):
            current = initial
        else:
            current = AlarmThresholds().replaced(dict(initial or {}))
        if self.path is not None and self.path.exists():
            current = self._load(self.path, current)
        self._current = current

    @staticmethod
    def _load(path: Path, base: AlarmThresholds) -> AlarmThresholds:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError, RecursionError) as exc:  # (JSON nested too deep: RecursionError)
            raise ThresholdError(f"{path}: cannot read thresholds: {exc}") from exc
        if not isinstance(data, dict):
            raise ThresholdError(f"{path}: expected a JSON object of thresholds, got {type(data).__name__}")
        try:
            return base.replaced(data)
        except ThresholdError as exc:
            raise ThresholdError(f"{path}: {exc}") from exc

    def current(self) -> AlarmThresholds:
        return self._current

    def update(self, changes: Mapping[str, float]) -> AlarmThresholds:
        """Apply and persist ``changes`` atomically (all or none); returns the new set."""
        with self._lock:
            new = self._current.replaced(changes)
            if self.path is not None:
                _write_json_atomically(self.path, new.as_dict())
            self._current = new
            return new


def _write_json_atomically(path: Path, data: dict) -> None:
    # a power cut leaves either the old or the new file, never a truncated one
    path.parent.mkdir(parents=True, exist_ok=True)
    body = (json.dumps(data, indent=2, sort_keys=True) + "\n").encode("utf-8")
    write_bytes_atomic(path, body, prefix=f".{path.name}.", suffix=".tmp", durable=True)


ALARM_NAMES: tuple[str, ...] = ("dynamic", "long_period", "freq_shift")


@dataclass(frozen=True)
class AlarmState:
    """Alarm states after one evaluation, with the metrics and limits that decided them.

    ``changed`` names the alarms whose state flipped in this evaluation (for
    event logging); metrics are NaN when they could not be computed.
    """

    dynamic: bool = False
    long_period: bool = False
    freq_shift: bool = False
    dynamic_peak_m: float = math.nan
    long_period_abs_m: float = math.nan  # |long-period deflection from the datum|
    freq_shift_pct: float = math.nan
    mode_freq_hz: float = math.nan
    changed: tuple[str, ...] = ()

    @property
    def any(self) -> bool:
        return self.dynamic or self.long_period or self.freq_shift

    @property
    def bits(self) -> int:
        """Bit 0 dynamic, bit 1 long_period, bit 2 freq_shift (the Modbus alarm word)."""
        return int(self.dynamic) | int(self.long_period) << 1 | int(self.freq_shift) << 2

    def to_health(self, thresholds: AlarmThresholds | None = None) -> dict:
        """A JSON-ready dict for the recording's ``/health`` topic (NaN becomes None)."""
        def num(x: float) -> float | None:
            return x if math.isfinite(x) else None

        out = {
            "any": self.any,
            "dynamic": {"active": self.dynamic, "peak_m": num(self.dynamic_peak_m)},
            "long_period": {"active": self.long_period, "abs_m": num(self.long_period_abs_m),
                            "evaluated": math.isfinite(self.long_period_abs_m)},
            "freq_shift": {"active": self.freq_shift, "shift_pct": num(self.freq_shift_pct),
                           "mode_freq_hz": num(self.mode_freq_hz)},
            "changed": list(self.changed),
        }
        if not out["long_period"]["evaluated"]:
            out["long_period"]["reason"] = ("not evaluated: no long-period deflection (no datum, or no "
                                            "fused height yet); the state is held as it was")
        if thresholds is not None:
            out["dynamic"]["limit_m"] = thresholds.dynamic_limit_m
            out["long_period"]["limit_m"] = thresholds.long_period_limit_m
            out["freq_shift"]["limit_pct"] = thresholds.freq_shift_limit_pct
            out["freq_shift"]["baseline_hz"] = thresholds.freq_baseline_hz
            out["hysteresis_frac"] = thresholds.hysteresis_frac
        return out


def hysteresis(active: bool, metric: float, limit: float, hysteresis_frac: float) -> bool:
    """Next state of one alarm: set above ``limit``, clear below ``limit*(1-h)``, else hold."""
    if not math.isfinite(metric):
        return active
    if metric > limit:
        return True
    if metric < limit * (1.0 - hysteresis_frac):
        return False
    return active


def nearest_mode_shift_pct(mode_freqs_hz: Iterable[float], baseline_hz: float) -> tuple[float, float]:
    """(frequency, |shift| in percent) of the finite positive mode nearest ``baseline_hz``; NaNs if none."""
    best = math.nan
    for f in mode_freqs_hz:
        f = float(f)
        if math.isfinite(f) and f > 0 and (not math.isfinite(best) or abs(f - baseline_hz) < abs(best - baseline_hz)):
            best = f
    if not math.isfinite(best):
        return math.nan, math.nan
    return best, abs(best - baseline_hz) / baseline_hz * 100.0


def tracked_mode_shift_pct(mode_freqs_hz: Iterable[float], track_ids: Iterable[int], baseline_hz: float,
                           followed_id: int | None) -> tuple[int | None, float, float]:
    """(track id, frequency, |shift| in percent) of the track ``followed_id`` if it is
    among the tracks given, else of the track nearest ``baseline_hz``; (None, NaN, NaN) if none."""
    tracks = [(int(i), float(f)) for i, f in zip(track_ids, mode_freqs_hz) if math.isfinite(f) and f > 0]
    chosen = next((t for t in tracks if t[0] == followed_id), None)
    if chosen is None and tracks:
        chosen = min(tracks, key=lambda t: abs(t[1] - baseline_hz))
    if chosen is None:
        return None, math.nan, math.nan
    return chosen[0], chosen[1], abs(chosen[1] - baseline_hz) / baseline_hz * 100.0


class AlarmEvaluator:
    """Keeps the three alarm states between calls; thresholds are re-read from the store each call.

    Not thread-safe: one producer (the appliance loop) calls :meth:`evaluate`.
    """

    def __init__(self, thresholds: ThresholdStore | AlarmThresholds | None = None) -> None:
        if thresholds is None:
            thresholds = ThresholdStore()
        elif isinstance(thresholds, AlarmThresholds):
            thresholds = ThresholdStore(initial=thresholds)
        self.store = thresholds
        self.state = AlarmState()
        self.followed_track_id: int | None = None  # the mode track the shift alarm measures
        self._followed_baseline_hz = math.nan

    def evaluate(self, *, peak_m: float, long_period_deflection_m: float,
                 mode_freqs_hz: Iterable[float] = (), mode_track_ids: Iterable[int] = ()) -> AlarmState:
        """One evaluation; ``long_period_deflection_m`` is NaN while there is no datum;
        ``mode_track_ids``: the track of each mode (``fusion.mode_track``), if they are tracked."""
        th = self.store.current()
        prev = self.state
        long_abs = abs(float(long_period_deflection_m))
        peak = abs(float(peak_m))
        freqs, ids = tuple(mode_freqs_hz), tuple(mode_track_ids)
        if ids:
            if len(ids) != len(freqs):
                raise ValueError(f"alarms: {len(ids)} track ids for {len(freqs)} mode frequencies")
            if th.freq_baseline_hz != self._followed_baseline_hz:  # a new baseline: choose again
                self.followed_track_id = None
            self._followed_baseline_hz = th.freq_baseline_hz
            track, freq, shift = tracked_mode_shift_pct(freqs, ids, th.freq_baseline_hz, self.followed_track_id)
            if track is not None:
                self.followed_track_id = track
        else:
            freq, shift = nearest_mode_shift_pct(freqs, th.freq_baseline_hz)
        h = th.hysteresis_frac
        dyn = hysteresis(prev.dynamic, peak, th.dynamic_limit_m, h)
        lp = hysteresis(prev.long_period, long_abs, th.long_period_limit_m, h)
        fs = hysteresis(prev.freq_shift, shift, th.freq_shift_limit_pct, h)
        changed = tuple(name for name, old, new in zip(
            ALARM_NAMES, (prev.dynamic, prev.long_period, prev.freq_shift), (dyn, lp, fs)) if old != new)
        self.state = AlarmState(dynamic=dyn, long_period=lp, freq_shift=fs,
                                dynamic_peak_m=peak, long_period_abs_m=long_abs,
                                freq_shift_pct=shift, mode_freq_hz=freq, changed=changed)
        return self.state

    def apply(self, snapshot):
        """Evaluate on a :class:`~firmware_host.live_state.LiveSnapshot` and return a copy carrying the result."""
        state = self.evaluate(peak_m=snapshot.peak_m,
                              long_period_deflection_m=snapshot.long_period_deflection_m,
                              mode_freqs_hz=snapshot.mode_freqs_hz, mode_track_ids=snapshot.mode_track_ids)
        return dataclasses.replace(snapshot, alarms=state)
