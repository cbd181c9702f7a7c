"""PPS-disciplined model of the host's CLOCK_MONOTONIC against GPS time.

Inputs (plain integers, host monotonic ns as gpiod and the serial reads stamp
them):

* ``add_edge(t_mono_ns)`` - a PPS edge (1 pulse per second, on the GPS second);
* ``add_time_pulse(t_mono_ns, t_gps_pulse_ns)`` - UBX TIM-TP, read at
  ``t_mono_ns``, describing the *next* pulse;
* ``add_epoch(t_mono_ns, t_gps_ns)`` - a navigation/time epoch (NAV-PVT,
  NAV-TIMEGPS, ZDA converted to GPS by the caller) read at ``t_mono_ns``.

Model. Pulse ``n`` (an integer count of seconds) is seen at host time
``m_n = m_ref + phase + (n - n_ref) (1e9 + d)`` with ``d`` the host's rate
error in ns per GPS second (``d / 1e3`` ppm). A two-state Kalman filter
tracks ``[phase, d]``::

    x_{k+j} = F x_k + w,  F = [[1, j], [0, 1]]
    Q(j) = q_d [[j^3/3, j^2/2], [j^2/2, j]] + q_p [[j, 0], [0, 0]]
    m = [1 0] x + v,  v ~ N(0, jitter^2)

with ``j`` the number of seconds since the last accepted pulse (a missed pulse
is just ``j = 2``). An edge further than ``max(min_gate_ns, gate_sigmas *
sqrt(S))`` from its prediction is rejected (a glitch, a latency spike); the
jitter ``R`` is the median of the edges' second differences over sqrt(6), so
spikes that pass the gate cannot widen it. The first edges pass a wider
start-up gate with a matching ``R`` (one of the two pulses the first rate
rests on may carry a spike).

The GPS second of pulse ``n`` is ``n + K``; each receiver label votes for
``K`` and the most common vote over the last labels wins (two agreeing votes
at least), so a single mislabelled second (a receiver glitch, a UTC-derived
label with a stale leap count) is outvoted and counted, never followed.

Labels. An epoch ``E`` read at ``r`` is matched to the latest pulse at or
before ``r - (E mod 1 s)`` (plus 1 ms tolerance): messages arrive after their
epoch, by up to (not including) one second. TIM-TP is sent just after a pulse
and names the next one, so it labels the pulse before it:
``add_time_pulse(r, T)`` is ``add_epoch(r, T - 1 s)``. GPS time has no leap
seconds, so a UTC leap second changes nothing here.

Edges are host monotonic: a step of the host's realtime clock (NTP, an RTC
set) does not move them. A timestamp going backwards is refused; a phase step
(edges consistently far from the prediction, as realtime-stamped edges would
show) rebuilds the model after ``relock_after`` consistent edges.

Without PPS the clock falls back on the message read times, per message
stream (``source``): the newest messages' lower latency envelope, shifted by
the stream's smallest delay seen while PPS was locked (or the declared
``message_latency_ns``), with the envelope's error against PPS on the same
messages (or the declared ``message_sigma_ns``; never below 1 ms) as its
sigma. A conversion uses whichever of PPS model and messages has the smaller
sigma: PPS while locked and in holdover, the messages once holdover has run
out (``max_holdover_sigma_ns``).

Not thread-safe: one thread feeds it and asks it. Its parameters are fixed at
construction (a conversion is remembered until the next input).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .errors import TimeSyncError
from .gpstime import NS_PER_S
from .message_stream import MSG_SIGMA_FLOOR_NS as _MSG_SIGMA_FLOOR_NS
from .message_stream import _MessageStream
from .types import ClockState, ClockStatus, GpsTime, TimeSource

_LABEL_TOL_NS = 1_000_000  # a message cannot be read within 1 ms of its epoch


def _median(values) -> float:
    """The median of a few integers (numpy's for them, exactly: the middle one, or the mean of
    the two, each well below 2**53), without numpy's per-call cost: it ran on every PPS edge."""
    s = sorted(values)
    m = len(s) // 2
    return float(s[m]) if len(s) % 2 else (float(s[m - 1]) + float(s[m])) / 2.0


def _as_int(name: str, value) -> int:
    if isinstance(value, (bool, float)) or not isinstance(value, (int, np.integer)):
        raise TimeSyncError(f"{name} must be an integer number of nanoseconds, got {value!r}")
    return int(value)


@dataclass(frozen=True, slots=True)
class _PpsLine:
    """The PPS model's state as Python floats, rebuilt with each update of it.

    The per-call conversions read these rather than the numpy state:
    indexing a numpy array gives numpy scalars, several times slower in
    scalar arithmetic than floats.
    """

    phase_ns: float  # x[0]: the reference pulse's phase relative to m_ref
    rate_ns_per_s: float  # x[1]: d, the host's rate error (host ns per GPS s beyond 1e9)
    period_ns: float  # host ns per GPS second, 1e9 + d
    scale: float  # GPS ns per host ns
    p00: float  # the covariance's entries
    p01: float
    p11: float

    @classmethod
    def of(cls, x: np.ndarray, P: np.ndarray) -> "_PpsLine":
        d = float(x[1])
        period = NS_PER_S + d
        return cls(float(x[0]), d, period, NS_PER_S / period, float(P[0, 0]), float(P[0, 1]), float(P[1, 1]))


class PpsClock:
    """Host CLOCK_MONOTONIC to GPS time. See the module docstring for the model.

    Parameters (nanoseconds unless named otherwise):

    pps_sigma_ns: prior RMS jitter of the PPS timestamps (adapted from data).
    min_gate_ns: an edge further than max(min_gate_ns, gate_sigmas * sigma)
        from its prediction is rejected (a glitch or a latency spike).
    lock_pulses: consecutive accepted edges (and two agreeing labels) to LOCK.
    holdover_after_ns: no accepted edge for this long -> HOLDOVER.
    max_holdover_sigma_ns: holdover ends (UNLOCKED) when the PPS model's sigma
        passes this; conversions then use the messages if there are any.
    freq_walk: random walk of the host's rate, ns/s per sqrt(s) (q_d = freq_walk^2).
    max_freq_ppm: largest host rate error believed (the prior on the second edge).
    startup_gate_ns: the gate while the model rests on its first few edges.
    edge_latency_ns: the host's mean interrupt latency, subtracted from every
        edge (a bias no PPS statistic can see; measure it once on the box).
    relock_after: consecutive rejected but mutually consistent edges that
        rebuild the model (a phase step).
    label_votes: how many recent labels vote for the second.
    message_latency_ns / message_sigma_ns: declared delay of receiver messages
        after their epoch and its 1-sigma, for the no-PPS fallback until PPS
        has calibrated them.
    """

    def __init__(self, *, pps_sigma_ns: float = 2_000.0, min_gate_ns: float = 20_000.0,
                 gate_sigmas: float = 6.0, lock_pulses: int = 3,
                 holdover_after_ns: int = 1_500_000_000, max_holdover_sigma_ns: float = 1_000_000.0,
                 freq_walk: float = 10.0, phase_walk: float = 10.0, max_freq_ppm: float = 500.0,
                 relock_after: int = 4, label_votes: int = 9,
                 message_latency_ns: int = 0, message_sigma_ns: float = 100_000_000.0,
                 startup_gate_ns: float = 300_000.0, edge_latency_ns: int = 0):
        if lock_pulses < 2:
            raise TimeSyncError(f"lock_pulses must be at least 2 (rate needs two pulses), got {lock_pulses}")
        if min_gate_ns <= 0 or gate_sigmas <= 0 or pps_sigma_ns <= 0:
            raise TimeSyncError("pps_sigma_ns, min_gate_ns and gate_sigmas must be positive")
        self.pps_sigma_ns = float(pps_sigma_ns)
        self.min_gate_ns = float(min_gate_ns)
        self.startup_gate_ns = float(startup_gate_ns)
        self.edge_latency_ns = int(edge_latency_ns)
        self.gate_sigmas = float(gate_sigmas)
        self.lock_pulses = int(lock_pulses)
        self.holdover_after_ns = int(holdover_after_ns)
        self.max_holdover_sigma_ns = float(max_holdover_sigma_ns)
        self.q_d = float(freq_walk) ** 2
        self.q_p = float(phase_walk) ** 2
        self.max_freq_ppm = float(max_freq_ppm)
        self.relock_after = int(relock_after)
        self.message_latency_ns = int(message_latency_ns)
        self.message_sigma_ns = float(message_sigma_ns)

        # PPS model (None until the first edge)
        self._m_ref: int | None = None  # host ns of the last accepted edge
        self._n_ref = 0  # its pulse number
        # [phase relative to m_ref, d] and its covariance; _line is their float view
        self._set_state(np.zeros(2), np.zeros((2, 2)))
        self._jitter2 = self.pps_sigma_ns ** 2
        self._edges: deque[tuple[int, int]] = deque(maxlen=3)  # (pulse number, t_mono_ns) accepted
        self._d2: deque[float] = deque(maxlen=32)  # |second differences| of consecutive edges
        self._model_start_ns: int | None = None
        self._consecutive = 0
        self._was_locked = False
        self._last_edge_ns: int | None = None  # last edge seen (accepted or not)
        self._rejected: list[int] = []  # consecutive rejected edges, for relock
        self._first: list[int] | None = None  # the model's first edges, until checked together

        # labels: (read time minus the epoch's sub-second, GPS second)
        self._labels: deque[tuple[int, int]] = deque(maxlen=int(label_votes))
        # each label's vote under the model they were worked out with (None: before it), kept
        # beside the labels: a new label adds one vote, a new model works them out again
        self._votes: deque[int | None] = deque(maxlen=int(label_votes))
        self._votes_model: tuple | None = None
        self._labels_in = 0  # labels ever given
        self._votes_upto = 0  # the labels ever given that _votes has counted
        self._streams: dict[str, _MessageStream] = {}  # per message kind, for the fallback
        self._K: int | None = None

        # the last conversion (GpsTime is frozen), forgotten by every input: add_edge and add_epoch
        # are the only ways in, and the model changes only there
        self._last_t: int | None = None
        self._last_g: GpsTime | None = None
        self._last_ns_t: int | None = None  # gps_ns_or_none's last instant and answer, forgotten alike
        self._last_ns: int | None = None

        self.edges_accepted = 0
        self.edges_rejected = 0
        self.pulses_missed = 0
        self.labels_used = 0
        self.labels_conflicting = 0
        self.relocks = 0

    # ------------------------------------------------------------------ edges
    def add_edge(self, t_mono_ns: int) -> bool:
        """Feed one PPS edge; True if accepted, False if rejected as a glitch."""
        self._last_t = self._last_ns_t = None
        m = _as_int("PPS edge t_mono_ns", t_mono_ns) - self.edge_latency_ns
        if self._last_edge_ns is not None and m < self._last_edge_ns:
            raise TimeSyncError(
                f"PPS edge t_mono_ns={t_mono_ns} is before the previous edge "
                f"{self._last_edge_ns + self.edge_latency_ns}: edges must be CLOCK_MONOTONIC timestamps in order")
        self._last_edge_ns = m
        if self._m_ref is None:
            self._start(m)
            return True
        j, nu, S = self._innovation(m)
        gate = max(self.min_gate_ns, self.gate_sigmas * math.sqrt(S))
        if self._first is not None:
            # the first edges' rate rests on two or three pulses, one of which may carry a
            # latency spike: a narrow gate would throw out the good edges that follow
            gate = max(gate, self.startup_gate_ns)
        if j <= 0 or abs(nu) > gate:
            self.edges_rejected += 1
            self._rejected.append(m)
            del self._rejected[:-self.relock_after]
            if len(self._rejected) >= self.relock_after and self._consistent(self._rejected[-self.relock_after:]):
                self.relocks += 1
                pending = self._rejected[-self.relock_after:]
                self._start(pending[0])
                for e in pending[1:]:
                    self._accept(e, *self._innovation(e))
            return False
        self._rejected.clear()
        self._accept(m, j, nu, S)
        return self._m_ref == m  # False if the start-up check just dropped it

    def _start(self, m: int, startup: bool = True) -> None:
        self._m_ref = m
        self._n_ref = 0
        # a diffuse rate prior: the second edge alone sets the rate
        r0 = max(self._jitter2, (self.startup_gate_ns / self.gate_sigmas) ** 2)
        self._set_state(np.zeros(2), np.diag([r0, (100 * self.max_freq_ppm * 1e3) ** 2]))
        self._model_start_ns = m
        self._consecutive = 1
        self._K = None
        self._was_locked = False
        self._rejected.clear()
        self._edges.clear()
        self._edges.append((0, m))
        # the first edges are kept to be checked together before the model trusts them
        self._first = [m] if startup else None
        self.edges_accepted += 1
        self._revote()

    def _set_state(self, x: np.ndarray, P: np.ndarray) -> None:
        """The filter's state and covariance, and their plain-float view for the conversions."""
        self._x = x
        self._P = P
        self._line = _PpsLine.of(x, P)

    def _predict(self, j: float) -> tuple[np.ndarray, np.ndarray]:
        """State and covariance propagated j seconds from the reference pulse."""
        F = np.array([[1.0, j], [0.0, 1.0]])
        a = abs(j)
        Q = self.q_d * np.array([[a ** 3 / 3, a * a / 2], [a * a / 2, a]])
        Q[0, 0] += self.q_p * a
        x = F @ self._x
        return x, F @ self._P @ F.T + Q

    def _innovation(self, m: int) -> tuple[int, float, float]:
        per = NS_PER_S + self._x[1]
        j = int(round((m - self._m_ref - self._x[0]) / per))
        x, P = self._predict(j)
        pred = self._x[0] + j * per  # relative to m_ref
        return j, float((m - self._m_ref) - pred), float(P[0, 0] + self._jitter2)

    def _accept(self, m: int, j: int, nu: float, S: float) -> None:
        x, P = self._predict(j)
        x[0] += j * NS_PER_S
        R = self._jitter2
        if self._first is not None:
            # an edge let in by the wide start-up gate may carry a latency spike: weigh it so
            R = max(R, (self.startup_gate_ns / self.gate_sigmas) ** 2)
        S = P[0, 0] + R
        Kg = P[:, 0] / S
        x = x + Kg * nu
        # Joseph form keeps P symmetric and positive
        IKH = np.eye(2) - np.outer(Kg, [1.0, 0.0])
        P = IKH @ P @ IKH.T + np.outer(Kg, Kg) * R
        self._set_state(np.array([x[0] - (m - self._m_ref), x[1]]), P)  # re-referenced to this edge
        self._m_ref = m
        self._n_ref += j
        self.pulses_missed += max(0, j - 1)
        self.edges_accepted += 1
        self._consecutive += 1
        self._note_lock()
        if self._first is not None:
            self._first.append(m)
            if len(self._first) >= self.lock_pulses + 2:
                self._finish_startup()
                return
        # jitter from second differences of consecutive edges (sqrt(6) sigma for white
        # timing noise), by their median: spikes that pass the gate must not widen it
        self._edges.append((self._n_ref, m))
        if len(self._edges) >= 3:
            (na, a), (nb, b), (nc, c) = self._edges[-3], self._edges[-2], self._edges[-1]
            if nb - na == 1 and nc - nb == 1:
                self._d2.append(abs((c - b) - (b - a)))
                if len(self._d2) >= 5:
                    sd = 1.4826 * _median(self._d2) / math.sqrt(6.0)
                    self._jitter2 = max(sd * sd, 1e4)
        self._revote()

    def _finish_startup(self) -> None:
        """Check the first edges together (a robust line through them), drop any that a
        latency spike or glitch moved, and rebuild the model from the rest at full weight."""
        t = np.asarray(self._first, dtype=np.int64)
        self._first = None
        rel = (t - t[0]).astype(np.float64)
        n = np.rint(rel / self._line.period_ns)
        i, j = np.triu_indices(len(t), 1)
        per = float(np.median((rel[j] - rel[i]) / (n[j] - n[i])))  # Theil-Sen
        res = rel - float(np.median(rel - per * n)) - per * n
        good = np.abs(res) <= self.min_gate_ns
        if good.sum() < 3:
            good[:] = True  # no majority to trust: keep them all at the start-up weight
        kept = t[good]
        accepted, missed, rejected = self.edges_accepted, self.pulses_missed, self.edges_rejected
        self._start(int(kept[0]), startup=False)
        for e in kept[1:]:
            self._accept(int(e), *self._innovation(int(e)))
        dropped = int((~good).sum())
        self.edges_accepted = accepted - dropped
        self.pulses_missed = missed
        self.edges_rejected = rejected + dropped

    def _note_lock(self) -> None:
        if self._consecutive >= self.lock_pulses and self._K is not None:
            self._was_locked = True

    def _consistent(self, edges: list[int]) -> bool:
        """Edges spaced by whole seconds within the host rate and jitter bounds."""
        for a, b in zip(edges, edges[1:]):
            k = round((b - a) / NS_PER_S)
            if k < 1 or abs((b - a) - k * NS_PER_S) > k * self.max_freq_ppm * 1e3 + 3 * self.min_gate_ns:
                return False
        return True

    # ----------------------------------------------------------------- labels
    def add_epoch(self, t_mono_ns: int, t_gps_ns: int, source: str = "epoch") -> None:
        """A receiver epoch ``t_gps_ns`` (GPS time, no leap seconds) read at host ``t_mono_ns``.

        ``source`` names the message stream (e.g. "NAV-PVT", "ZDA"): each
        stream's delay is calibrated on its own for the no-PPS fallback.
        """
        self._last_t = self._last_ns_t = None
        r = _as_int("label t_mono_ns", t_mono_ns)
        e = _as_int("label t_gps_ns", t_gps_ns)
        if e < 0:
            raise TimeSyncError(f"label t_gps_ns={e} is before the GPS epoch")
        sec, frac = divmod(e, NS_PER_S)
        self._labels.append((r - frac, sec))
        self._labels_in += 1
        st = self._streams.get(source)
        if st is None:
            st = self._streams[source] = _MessageStream(self.message_latency_ns, self.message_sigma_ns)
        st.add(r, e)
        self.labels_used += 1
        self._revote(newest=True)
        if self._K is not None and self._pps_state(r) is ClockState.LOCKED:
            st.calibrate(r, e, self._pps_t_gps(r), self._line.scale)

    def add_time_pulse(self, t_mono_ns: int, t_gps_pulse_ns: int) -> None:
        """UBX TIM-TP read at ``t_mono_ns`` describing the next pulse at ``t_gps_pulse_ns``."""
        p = _as_int("TIM-TP t_gps_pulse_ns", t_gps_pulse_ns)
        # TIM-TP goes out just after a pulse and names the next: it labels the one before
        self.add_epoch(t_mono_ns, p - NS_PER_S, source="TIM-TP")

    def _revote(self, newest: bool = False) -> None:
        if self._m_ref is None:
            return
        ln = self._line  # the state as floats: numpy scalars are slow in scalar arithmetic
        n_ref, m_ref, phase, per = self._n_ref, self._m_ref, ln.phase_ns, ln.period_ns
        oldest = self._model_start_ns - NS_PER_S
        model = (n_ref, m_ref, phase, per, oldest)
        labels, kept = self._labels, self._votes
        if model != self._votes_model:  # a new model: every label's vote again
            kept.clear()
            self._votes_model = model
            self._votes_upto = self._labels_in - len(labels)
        new = self._labels_in - self._votes_upto  # the newest labels, not yet counted
        self._votes_upto = self._labels_in
        for r, sec in list(labels)[len(labels) - new:] if new else ():
            # the label's pulse: the latest at or before its epoch (1 ms tolerance); one from
            # before this model votes not: its pulse numbers mean nothing now
            kept.append(None if r < oldest else
                        sec - (n_ref + math.floor((r + _LABEL_TOL_NS - m_ref - phase) / per)))
        last = kept[-1] if kept else None
        if last is not None and kept.count(last) == len(kept):
            votes = {last: len(kept)}  # the usual case: every label agrees
        else:
            votes: dict[int, int] = {}
            last = None
            for v in kept:
                if v is not None:
                    last = v
                    votes[v] = votes.get(v, 0) + 1
        if not votes:
            self._K = None
            return
        best = max(votes.items(), key=lambda kv: (kv[1], kv[0] == self._K))
        if best[1] >= 2:  # two agreeing labels at least: one receiver glitch cannot set the second
            self._K = best[0]
        self._note_lock()
        if newest and self._K is not None and last is not None and last != self._K:
            self.labels_conflicting += 1

    # ------------------------------------------------------------- conversion
    def _pps_gps(self, t: int) -> tuple[int, float]:
        """GPS ns and sigma from the PPS model (requires a model and K)."""
        ln = self._line
        rel = t - self._m_ref - ln.phase_ns
        t_gps = (self._n_ref + self._K) * NS_PER_S + int(round(rel * ln.scale))
        return t_gps, self._pps_sigma(rel / ln.period_ns)

    def _pps_t_gps(self, t: int) -> int:
        """:meth:`_pps_gps`'s GPS ns alone."""
        ln = self._line
        return (self._n_ref + self._K) * NS_PER_S + int(round((t - self._m_ref - ln.phase_ns) * ln.scale))

    def _pps_sigma(self, j: float) -> float:
        """1-sigma of the PPS model j seconds from its reference pulse (F P F' + Q, phase term)."""
        a = abs(j)
        ln = self._line
        var = (ln.p00 + 2.0 * j * ln.p01 + j * j * ln.p11
               + self.q_d * a * a * a / 3.0 + self.q_p * a)
        return math.sqrt(var) if var > 0.0 else 0.0

    def _pps_state(self, t: int) -> ClockState:
        if self._m_ref is None:
            return ClockState.UNLOCKED
        age = t - self._m_ref
        if age <= self.holdover_after_ns:
            if self._consecutive >= self.lock_pulses and self._K is not None:
                return ClockState.LOCKED
            return ClockState.LOCKING
        if self._was_locked:
            if self._pps_gps(t)[1] <= self.max_holdover_sigma_ns:
                return ClockState.HOLDOVER
            return ClockState.UNLOCKED
        return ClockState.UNLOCKED if age > 2 * self.holdover_after_ns else ClockState.LOCKING

    def _msg_gps(self, t: int) -> tuple[int, float] | None:
        """The best message stream's estimate at host t: (GPS ns, sigma)."""
        known = self._m_ref is not None and self._consecutive >= 2
        scale = self._line.scale if known else 1.0
        # the rate error between a stream's newest message and t adds to its spread
        freq_sigma_ns_per_s = 1e3 if known else self.max_freq_ppm * 1e3
        best = None
        for st in self._streams.values():
            latency, sigma = st.floor_sigma
            sigma += abs(t - st.last_read_ns) / NS_PER_S * freq_sigma_ns_per_s
            if best is None or sigma < best[1]:
                best = (int(round(st.estimate(t, latency, scale))), sigma)
        return best

    def can_convert(self) -> bool:
        """Whether :meth:`to_gps_ns` answers now, at any instant: it does once there is a
        labelled PPS model or a receiver message (the cheap question, no conversion made)."""
        return (self._m_ref is not None and self._K is not None) or bool(self._streams)

    def to_gps_ns(self, t_mono_ns: int) -> GpsTime:
        """GPS time of a host monotonic instant, with its 1-sigma and what it rests on.

        Raises :class:`TimeSyncError` when nothing is known yet (no labelled
        PPS model and no receiver message); check ``status(t).source``.
        """
        t = t_mono_ns if type(t_mono_ns) is int else _as_int("t_mono_ns", t_mono_ns)
        if t == self._last_t:  # the same instant again, no input since (a processor asks 2-3 times per read)
            return self._last_g
        g = self._convert(t)
        if g is None:
            raise TimeSyncError(f"no GPS time for t_mono_ns={t}: no labelled PPS and no receiver message yet")
        self._last_t, self._last_g = t, g
        return g

    def gps_ns_or_none(self, t_mono_ns: int) -> int | None:
        """``to_gps_ns(t_mono_ns).t_gps_ns``, or None where that raises: the GPS time alone, for the
        callers that need no more (the processor asks for it per input, ~70 times a second), without
        the state and the ``GpsTime`` it would build where the PPS model answers (the common case)."""
        t = t_mono_ns if type(t_mono_ns) is int else _as_int("t_mono_ns", t_mono_ns)
        if t == self._last_ns_t:  # the same instant again, no input since (a read's, then the step's)
            return self._last_ns
        g = None
        if self._K is not None and self._m_ref is not None:
            g, sigma = self._pps_gps(t)
            if sigma > _MSG_SIGMA_FLOOR_NS:  # as _convert: below it messages cannot beat it
                g = None
        if g is None:
            try:
                g = self.to_gps_ns(t).t_gps_ns
            except TimeSyncError:
                pass
        self._last_ns_t, self._last_ns = t, g
        return g

    def _convert(self, t: int) -> GpsTime | None:
        state = self._pps_state(t)
        pps = self._pps_gps(t) if (self._m_ref is not None and self._K is not None) else None
        if pps is not None and pps[1] <= _MSG_SIGMA_FLOOR_NS:
            return GpsTime(pps[0], pps[1], state, TimeSource.PPS)  # messages cannot beat it
        msg = self._msg_gps(t)
        # whichever is better: PPS in lock and holdover, messages once holdover has run out
        if pps is not None and (msg is None or pps[1] <= msg[1]):
            return GpsTime(pps[0], pps[1], state, TimeSource.PPS)
        if msg is not None:
            return GpsTime(msg[0], msg[1], state, TimeSource.MESSAGES)
        return None

    def to_gps_ns_array(self, t_mono_ns: np.ndarray) -> tuple[np.ndarray, float, TimeSource]:
        """Vectorised :meth:`to_gps_ns`: (t_gps_ns int64 array, largest sigma_ns, source).

        All instants use the model chosen at the newest one (meant for
        instants within seconds of each other, such as one batch); raises like
        :meth:`to_gps_ns` when nothing is known.
        """
        t = np.asarray(t_mono_ns, dtype=np.int64)
        if t.size == 0:
            return np.empty(0, np.int64), 0.0, TimeSource.NONE
        t_lo, t_hi = int(t.min()), int(t.max())
        g0, sigma, slope, source = self.affine_at(t_hi)
        out = g0 + np.rint((t - t_hi) * slope).astype(np.int64)
        if source is TimeSource.PPS and t_lo != t_hi:
            sigma = max(sigma, self._pps_sigma((t_lo - self._m_ref - self._line.phase_ns) / self._line.period_ns))
        return out, sigma, source

    def affine_at(self, t_mono_ns: int) -> tuple[int, float, float, TimeSource]:
        """:meth:`to_gps_ns` at one instant as ``(t_gps_ns, sigma_ns, slope, source)``.

        ``slope`` is GPS ns per host ns there: near ``t_mono_ns`` GPS time is
        ``t_gps_ns + (t - t_mono_ns) * slope``, so vectorised callers build
        whole batches from one call. Raises like :meth:`to_gps_ns`.
        """
        t = t_mono_ns
        if self._K is not None and self._m_ref is not None and t - self._m_ref <= self.holdover_after_ns:
            t_gps, sigma = self._pps_gps(t)  # the common case, kept cheap
            if sigma <= _MSG_SIGMA_FLOOR_NS:
                return t_gps, sigma, self._line.scale, TimeSource.PPS
        g = self.to_gps_ns(t)
        if g.source is TimeSource.PPS or (self._m_ref is not None and self._consecutive >= 2):
            return g.t_gps_ns, g.sigma_ns, self._line.scale, g.source
        return g.t_gps_ns, g.sigma_ns, 1.0, g.source

    @property
    def freq_ppm(self) -> float | None:
        """Host clock rate error against GPS, ppm (+: the host runs fast); None before two pulses."""
        if self._m_ref is None or self._consecutive < 2:
            return None
        return self._line.rate_ns_per_s / 1e3

    def status(self, t_mono_ns: int) -> ClockStatus:
        """The model as of host ``t_mono_ns`` (state, offset, rate error, jitter, counters)."""
        t = _as_int("t_mono_ns", t_mono_ns)
        g = self._convert(t)
        return ClockStatus(
            t_mono_ns=t, state=self._pps_state(t),
            source=g.source if g else TimeSource.NONE,
            offset_ns=(g.t_gps_ns - t) if g else None,
            freq_ppm=self.freq_ppm,
            jitter_ns=math.sqrt(self._jitter2) if self.edges_accepted >= 4 else None,
            sigma_ns=g.sigma_ns if g else math.inf,
            edges_accepted=self.edges_accepted, edges_rejected=self.edges_rejected,
            pulses_missed=self.pulses_missed, labels_used=self.labels_used,
            labels_conflicting=self.labels_conflicting, relocks=self.relocks,
            message_latency_ns=min((st.floor_sigma[0] for st in self._streams.values() if st.lat),
                                   default=None),
            last_edge_mono_ns=self._m_ref)
