"""What the processor hands the status page: published values, never live state.

The processor's loop is the only writer; the web server's thread only reads.
Each published item is either immutable (JSON bytes encoded once by the
writer, tuples) or copied out under a lock held for a copy of a few
kilobytes, so the processor never waits on the page and the page never sees
half an update. The acquisition thread does not touch any of this.

- :class:`SeriesRing`: the recent fused stream, thinned to
  :data:`PLOT_RATE_HZ`, in a bounded ring (``web.history_s``): GPS time,
  height, deflection (when the pipeline computes one), dynamic and
  long-period parts.
- :class:`WebFeed`: the ring plus the latest device health, ``/health``
  payload, ``/fusion/modes`` payload, spectrum and recording files.
"""
from __future__ import annotations

import math
import threading
from typing import Mapping

import numpy as np

from fusion.resolution import damping_floor
from timesync.gpstime import NS_PER_S as NS

from ..schemas import encode

# The plot's rate: the deck's modes are 0.5-5 Hz and a phone draws a few
# thousand points smoothly; 20 Hz keeps a 5 Hz mode's shape in 4 points and
# 5 minutes in 6000.
PLOT_RATE_HZ = 20.0
# The columns of the ring besides t_gps_ns, in metres; a column the pipeline
# does not hand over (deflection_m before the datum exists) stays NaN.
SERIES_COLUMNS = ("height_m", "deflection_m", "dynamic_m", "long_period_m")
# Spectrum bins sent to the page (the Welch spectrum has one per 1/window_s Hz)
MAX_SPECTRUM_BINS = 1200


def _json(obj) -> bytes:
    """The recorder's JSON (one encoder for what is recorded and what is shown): NaN and
    infinities as null, numpy values plain, what orjson refuses by the standard path."""
    return encode(obj)


class SeriesRing:
    """A bounded ring of the recent stream at :data:`PLOT_RATE_HZ`.

    One writer (:meth:`push`), any number of readers (:meth:`since`).
    ``seq`` counts the points ever written, so a reader asks for what came
    after the last point it has.
    """

    def __init__(self, history_s: float, rate_hz: float = PLOT_RATE_HZ) -> None:
        if not (math.isfinite(history_s) and history_s > 0):
            raise ValueError(f"SeriesRing: history_s must be > 0, got {history_s!r}")
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"SeriesRing: rate_hz must be > 0, got {rate_hz!r}")
        self.history_s = float(history_s)
        self.capacity = max(2, int(round(history_s * rate_hz)))
        self.step_ns = int(round(NS / rate_hz))
        self._t = np.zeros(self.capacity, dtype=np.int64)
        self._v = np.full((self.capacity, len(SERIES_COLUMNS)), np.nan)
        self._seq = 0  # points written since construction
        self._last_bin: int | None = None  # the plot-rate bin of the last point kept
        self._lock = threading.Lock()

    @property
    def seq(self) -> int:
        return self._seq

    def push(self, t_gps_ns: np.ndarray, **columns: np.ndarray) -> None:
        """One run of the stream: GPS times and the columns named in :data:`SERIES_COLUMNS`.

        Keeps the first sample of each plot-rate bin; an unknown column is a
        programming error and raises ``ValueError``.
        """
        unknown = set(columns).difference(SERIES_COLUMNS)
        if unknown:
            raise ValueError(f"SeriesRing.push: unknown column(s) {', '.join(sorted(unknown))} "
                             f"(known: {', '.join(SERIES_COLUMNS)})")
        t = np.asarray(t_gps_ns, dtype=np.int64)
        if len(t) == 0:
            return
        bins = t // self.step_ns
        prev = bins[0] - 1 if self._last_bin is None else self._last_bin
        keep = np.flatnonzero(np.diff(bins, prepend=prev) > 0)
        if len(keep) == 0:
            return
        self._last_bin = int(bins[keep[-1]])
        rows = np.full((len(keep), len(SERIES_COLUMNS)), np.nan)
        for j, name in enumerate(SERIES_COLUMNS):
            if name in columns:
                rows[:, j] = np.asarray(columns[name], dtype=float)[keep]
        tk, n = t[keep], len(keep)
        if n > self.capacity:  # (only the newest fit; seq still counts them all)
            tk, rows = tk[-self.capacity:], rows[-self.capacity:]
        with self._lock:
            pos = (self._seq + (n - len(tk)) + np.arange(len(tk))) % self.capacity
            self._t[pos] = tk
            self._v[pos] = rows
            self._seq += n

    def since(self, seq: int = 0) -> tuple[int, np.ndarray, np.ndarray]:
        """(seq now, GPS times, values[n, column]) of the points after ``seq`` still held."""
        with self._lock:
            end = self._seq
            # (a seq past the current one, as a client of an earlier run may hold: nothing new)
            start = min(max(int(seq), end - self.capacity, 0), end)
            pos = np.arange(start, end) % self.capacity
            return end, self._t[pos], self._v[pos]

    def as_json(self, seq: int = 0) -> bytes:
        """:meth:`since` as JSON: seq, t_gps_ns and one list per column (null where unknown)."""
        end, t, v = self.since(seq)
        cols = np.ascontiguousarray(v.T)  # (orjson writes contiguous arrays itself, ~50x faster)
        return _json({"seq": end, "t_gps_ns": t, **{name: cols[j] for j, name in enumerate(SERIES_COLUMNS)}})


class WebFeed:
    """The latest published values the status page reads; see the module docstring.

    ``publish_*`` are called from the processor's loop and encode their
    payload once; the ``*_json`` readers return those bytes (immutable).
    """

    def __init__(self, history_s: float) -> None:
        self.series = SeriesRing(history_s)
        self._devices: tuple[bytes, str] = (b"{}", "ok")  # (JSON, worst state): one reference
        self._health = b"null"
        self._modes = b"null"
        self._spectrum = b"null"
        self._recording: tuple[str | None, tuple[str, ...]] = (None, ())

    # ---------------------------------------------------------- the writer's side
    def publish_devices(self, devices: Mapping[str, Mapping], state: str) -> None:
        """Every device's health entry (``DeviceHealth.as_dict()``) and the worst state."""
        self._devices = (_json(dict(devices)), state)

    def publish_health(self, payload: Mapping, leap_s: int) -> None:
        """The ``/health`` payload as recorded but its devices (:meth:`publish_devices` has
        them): alarms with their limits, losses; with GPS - UTC (``leap_s``, what the
        receiver last said) so the page shows UTC."""
        self._health = _json({**{k: v for k, v in payload.items() if k != "devices"}, "leap_s": int(leap_s)})

    def publish_modes(self, payload: Mapping, freq_hz: np.ndarray | None = None,
                      psd: np.ndarray | None = None) -> None:
        """The ``/fusion/modes`` payload and the spectrum the modes were found in (m^2/Hz), with
        each mode's ``damping_floor``: the least damping its window resolves (the page shows a
        damping below it as that bound)."""
        window_s, freq = payload.get("window_s"), payload.get("freq_hz")
        if freq is not None and window_s:
            payload = {**payload, "damping_floor": damping_floor(np.asarray(freq, dtype=float), float(window_s))}
        self._modes = _json(payload)
        if freq_hz is not None and psd is not None:
            f, p = np.asarray(freq_hz, dtype=float), np.asarray(psd, dtype=float)
            if len(f) > MAX_SPECTRUM_BINS:
                f, p = f[:MAX_SPECTRUM_BINS], p[:MAX_SPECTRUM_BINS]
            self._spectrum = _json({"t_gps_ns": payload.get("t_gps_ns"), "freq_hz": f, "psd_m2_per_hz": p})

    def publish_recording(self, current_file: str | None, finished: tuple[str, ...]) -> None:
        """The recorder's open file and the files it finished (oldest first)."""
        self._recording = (current_file, tuple(finished))

    # ---------------------------------------------------------- the reader's side
    def devices_json(self) -> tuple[bytes, str]:
        """(every device's entry as JSON, the worst state), published together."""
        return self._devices

    def health_json(self) -> bytes:
        return self._health

    def modes_json(self) -> bytes:
        return self._modes

    def spectrum_json(self) -> bytes:
        return self._spectrum

    def recording(self) -> tuple[str | None, tuple[str, ...]]:
        return self._recording
