"""A replay's output MCAP as Arrow tables, one row per thing, each with its UTC ``day``:

- ``state``: the fused state per sample (every ``decimate``-th), from ``/fusion/state``;
- ``windows``: per window of ``window_s`` of fused samples: how many there are against how
  many the rate gives (completeness), and the deflection's range, RMS and the height's mean;
- ``modes``: one row per mode per analysis window, from ``/fusion/modes`` (frequency,
  damping and their 1-sigma, amplitude, track);
- ``events``: each change of the overall health, of a device's state or reason, and of
  an alarm's activity, from ``/health``: the replay's (``exact`` writes it again), else the
  source recording's (``best`` writes none: what the box's devices did is the source's fact).

Days are UTC (GPS time less the recording's leap seconds): the archive's folders are too.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from timesync.gpstime import DEFAULT_LEAP_S, GPS_EPOCH_UNIX_S, NS_PER_S

from ..mcap_read import iter_messages, read_metadata
from ..recorded_config import INTEGER, TEXT, DamagedRecord, recorded, recorded_own

STATE_FIELDS = ("height_m", "sigma_m", "dynamic_m", "vel_mps", "long_period_m", "long_period_deflection_m",
                "bias_mps2", "scale")
MODE_FIELDS = ("freq_hz", "damping", "freq_std_hz", "damping_std", "amplitude_m", "track_id")
TABLES = ("state", "windows", "modes", "events")
DAY_NS = 86_400 * NS_PER_S


@dataclass(frozen=True)
class RecordingInfo:
    box_id: str  # the recorder's configuration metadata (``box.id``), else the archive's folder
    leap_s: int
    warnings: tuple[str, ...] = ()  # what was damaged and what stands in for it


def recording_info(path: str, fallback_box: str = "") -> RecordingInfo:
    """The box and leap seconds a recording states (``config`` and ``midspan`` metadata records);
    a damaged value gives way to the archive folder's box and the default leap seconds, said in
    ``warnings``."""
    meta = read_metadata(path)
    said = []
    try:
        box = recorded(meta, "box.id", TEXT)
    except DamagedRecord as exc:
        box = None
        said.append(f"{exc}: the box is taken as {fallback_box or 'unknown'!r}")
    try:
        leap = recorded_own(meta, "leap_s", INTEGER)
        leap = DEFAULT_LEAP_S if leap is None else leap
    except DamagedRecord as exc:
        leap = DEFAULT_LEAP_S
        said.append(f"{exc}: {DEFAULT_LEAP_S} s is used")
    return RecordingInfo(str(box or fallback_box or "unknown"), leap, tuple(said))


def utc_day_index(t_gps_ns: np.ndarray, leap_s: int) -> tuple[list[str], np.ndarray]:
    """The UTC dates (``YYYY-MM-DD``) the GPS times fall on, each once, and each time's index
    into them: a day's text is made once, not once per sample."""
    t_unix_ns = np.asarray(t_gps_ns, dtype=np.int64) + (GPS_EPOCH_UNIX_S - int(leap_s)) * NS_PER_S
    day, inverse = np.unique(t_unix_ns // DAY_NS, return_inverse=True)
    names = np.datetime_as_string((day * DAY_NS).astype("datetime64[ns]"), unit="D").tolist()
    return names, inverse.reshape(-1)


def utc_days(t_gps_ns: np.ndarray, leap_s: int) -> np.ndarray:
    """The UTC date (``YYYY-MM-DD``) of each GPS time."""
    names, inverse = utc_day_index(t_gps_ns, leap_s)
    return np.asarray(names, dtype="U10")[inverse] if len(inverse) else np.array([], "U10")


class TableBuilder:
    """The four tables of one re-processed recording, built as its stream goes by.

    Fed by the best path directly (a :class:`firmware_host.reprocess.outputs.StreamSink`:
    ``state`` and ``modes`` as they are made, the source's ``/health`` in the same pass over
    the file), or from a replay's MCAP read back (:func:`tables_from_replay`, exact mode).
    The state is kept as arrays (the table holds every ``decimate``-th sample anyway).
    """

    source_topics = ("/health",)

    def __init__(self, info: RecordingInfo, *, decimate: int = 1, window_s: float = 60.0):
        self.info = info
        self.decimate = max(1, int(decimate))
        self.window_s = float(window_s)
        self._state: dict[str, list[np.ndarray]] = {k: [] for k in ("t_gps_ns", *STATE_FIELDS)}
        self._modes: list[dict] = []
        self._health: list[dict] = []

    # the best path's stream (StreamSink)
    def state(self, run, deflection_m: np.ndarray) -> None:
        """A :class:`firmware_host.reprocess.chunks.FusedRun`: full precision, a sigma per sample."""
        cols = self._state
        cols["t_gps_ns"].append(np.asarray(run.t_gps_ns, dtype=np.int64))
        for k in ("height_m", "sigma_m", "dynamic_m", "vel_mps", "long_period_m", "bias_mps2"):
            cols[k].append(np.asarray(getattr(run, k), dtype=np.float64))
        cols["long_period_deflection_m"].append(np.asarray(deflection_m, dtype=np.float64))
        cols["scale"].append(1.0 + np.asarray(run.scale, dtype=np.float64))  # the factor, as /fusion/state has it

    def modes(self, d: dict) -> None:
        """A ``/fusion/modes`` payload: one row per mode."""
        for i, _f in enumerate(d.get("freq_hz") or []):
            row = {"t_gps_ns": int(d["t_gps_ns"]), "window_s": float(d.get("window_s") or 0.0), "mode": i}
            for k in MODE_FIELDS:
                v = d.get(k)
                row[k] = v[i] if isinstance(v, list) and i < len(v) else None
            self._modes.append(row)

    def source_message(self, m) -> None:
        if m.topic == "/health":
            self.health(m.data)

    def health(self, d: dict) -> None:
        self._health.append(d)

    # a /fusion/state message read back from an MCAP
    def state_payload(self, d: dict) -> None:
        t = d["t_gps_ns"]
        n = len(t)
        self._state["t_gps_ns"].append(np.asarray(t, dtype=np.int64))
        for k in STATE_FIELDS:
            v = d.get(k)
            # a per-message value (sigma, bias, scale: at the run's last sample) stands for the run;
            # None (NaN on disk, or a field the file lacks) is NaN
            col = np.asarray(v if isinstance(v, list) and len(v) == n else [v] * n, dtype=np.float64)
            self._state[k].append(col)

    def tables(self) -> dict[str, pa.Table]:
        cols = {k: (np.concatenate(v) if v else np.zeros(0, np.int64 if k == "t_gps_ns" else np.float64))
                for k, v in self._state.items()}
        t = cols.pop("t_gps_ns")
        if len(t) > 1 and np.any(np.diff(t) < 0):  # messages of two streams interleaved: in time order
            order = np.argsort(t, kind="stable")
            t, cols = t[order], {k: v[order] for k, v in cols.items()}
        out = {"windows": _windows(t, cols, self.info, self.window_s)}
        keep = slice(None, None, self.decimate)
        out["state"] = _with_day(pa.table({"t_gps_ns": t[keep], **{k: v[keep] for k, v in cols.items()}}),
                                 self.info)
        out["modes"] = _with_day(pa.Table.from_pylist(self._modes, schema=_MODES_SCHEMA), self.info)
        out["events"] = _with_day(pa.Table.from_pylist(_events(self._health), schema=_EVENTS_SCHEMA), self.info)
        return out


def tables_from_replay(path: str, info: RecordingInfo, *, decimate: int = 1, window_s: float = 60.0,
                       source: str | None = None) -> dict[str, pa.Table]:
    """The four tables of one replayed recording read back (see the module docstring); ``source``:
    the recording it was replayed from, whose ``/health`` gives the events when the replay has none."""
    b = TableBuilder(info, decimate=decimate, window_s=window_s)
    for m in iter_messages([path], topics=["/fusion/state", "/fusion/modes", "/health"]):
        if m.topic == "/fusion/state":
            b.state_payload(m.data)
        elif m.topic == "/fusion/modes":
            b.modes(m.data)
        else:
            b.health(m.data)
    if not b._health and source is not None:
        for m in iter_messages([source], topics=["/health"]):
            b.health(m.data)
    return b.tables()


_MODES_SCHEMA = pa.schema([("t_gps_ns", pa.int64()), ("window_s", pa.float64()), ("mode", pa.int32()),
                           ("freq_hz", pa.float64()), ("damping", pa.float64()), ("freq_std_hz", pa.float64()),
                           ("damping_std", pa.float64()), ("amplitude_m", pa.float64()), ("track_id", pa.int64())])
# t_gps_ns: the window's start (windows aligned to GPS time, so the files of one day share them)
_WINDOWS_SCHEMA = pa.schema([("t_gps_ns", pa.int64()), ("window_s", pa.float64()), ("samples", pa.int64()),
                             ("expected_samples", pa.int64()), ("completeness", pa.float64())]
                            + [(n, pa.float64()) for n in ("height_mean_m", "sigma_mean_m", "dynamic_min_m",
                                                          "dynamic_max_m", "dynamic_rms_m", "deflection_min_m",
                                                          "deflection_max_m")])
_EVENTS_SCHEMA = pa.schema([("t_gps_ns", pa.int64()), ("kind", pa.string()), ("name", pa.string()),
                            ("state", pa.string()), ("reason", pa.string()), ("value", pa.float64())])


def _with_day(table: pa.Table, info: RecordingInfo) -> pa.Table:
    """``box`` and ``day`` columns appended (Arrow takes them per row from one string each)."""
    names, inverse = utc_day_index(table.column("t_gps_ns").to_numpy(), info.leap_s)
    days = pc.take(pa.array(names, pa.string()), pa.array(inverse, pa.int64()))
    box = pc.take(pa.array([info.box_id], pa.string()), pa.array(np.zeros(table.num_rows, np.int64)))
    return table.append_column("box", box).append_column("day", days)


def _windows(t: np.ndarray, cols: dict[str, np.ndarray], info: RecordingInfo, window_s: float) -> pa.Table:
    """Per window of ``window_s`` (aligned to GPS time, so files of one day share windows)."""
    rows: dict[str, list] = {n: [] for n in _WINDOWS_SCHEMA.names}
    if len(t) < 2:
        return _with_day(pa.Table.from_pydict(rows, schema=_WINDOWS_SCHEMA), info)
    w_ns = int(window_s * NS_PER_S)
    dt_ns = float(np.median(np.diff(t)))
    idx = t // w_ns
    starts, first = np.unique(idx, return_index=True)
    bounds = np.append(first, len(t))

    def _ext(fn, x):
        x = x[np.isfinite(x)]
        return float(fn(x)) if len(x) else np.nan

    for w, lo, hi in zip(starts, bounds[:-1], bounds[1:]):
        dyn, lp = cols["dynamic_m"][lo:hi], cols["long_period_deflection_m"][lo:hi]
        rows["t_gps_ns"].append(int(w) * w_ns)
        rows["window_s"].append(float(window_s))
        rows["samples"].append(int(hi - lo))
        rows["expected_samples"].append(int(round(w_ns / dt_ns)))
        rows["completeness"].append(min(1.0, (hi - lo) * dt_ns / w_ns))
        rows["height_mean_m"].append(_ext(np.mean, cols["height_m"][lo:hi]))
        rows["sigma_mean_m"].append(_ext(np.mean, cols["sigma_m"][lo:hi]))
        rows["dynamic_min_m"].append(_ext(np.min, dyn))
        rows["dynamic_max_m"].append(_ext(np.max, dyn))
        rows["dynamic_rms_m"].append(_ext(lambda x: np.sqrt(np.mean(x * x)), dyn))
        rows["deflection_min_m"].append(_ext(np.min, lp))
        rows["deflection_max_m"].append(_ext(np.max, lp))
    return _with_day(pa.Table.from_pydict(rows, schema=_WINDOWS_SCHEMA), info)


def _events(health: list[dict]) -> list[dict]:
    """Each change in the health messages, in order: overall state, per device, per alarm."""
    out: list[dict] = []
    last: dict[tuple[str, str], tuple] = {}

    def changed(t, kind, name, state, reason, value=None):
        key, now = (kind, name), (state, reason)
        if last.get(key) != now:
            last[key] = now
            out.append({"t_gps_ns": t, "kind": kind, "name": name, "state": state, "reason": reason,
                        "value": None if value is None else float(value)})

    for d in health:
        t = int(d["t_gps_ns"])
        changed(t, "health", "box", str(d.get("state")), "")
        for name, dev in sorted((d.get("devices") or {}).items()):
            changed(t, "device", name, str(dev.get("state")), str(dev.get("reason") or ""))
        for name, alarm in sorted((d.get("alarms") or {}).items()):
            if isinstance(alarm, dict) and "active" in alarm:
                value = alarm.get("peak_m", alarm.get("abs_m", alarm.get("shift_pct")))
                changed(t, "alarm", name, "active" if alarm["active"] else "clear", "", value)
    return out
