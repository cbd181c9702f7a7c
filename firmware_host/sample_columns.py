"""The open batch of a stream recorded one sample per write (``/gnss/fix``, ``/timesync/state``,
``/pps``), kept as one list per field instead of one payload per sample.

Why: the recorder joins a chunk's samples of these streams into one message
(``run_batches``: each sample a run of one). Kept as payloads, each sample was
copied into a dict of one-element lists (``sample_schemas.as_run``), its batch key
sorted out of it twice, and the lists joined again when the chunk closed: ~60 us a
fix, more than decoding it (issue 19). Here a sample's values are appended to the
columns as it comes (a few us), and the batch is encoded from the columns in one
constructor call. The message is the one ``run_batches.merge`` made, field for
field (``tests/firmware_host/test_sample_columns.py`` holds the bytes equal), so
readers and old files are untouched.

Only a payload of one sample (its time a number, not a list) is taken here; the
recorder sends any other through ``run_batches`` as before.
"""
from __future__ import annotations

import math
from typing import Any, Iterator, Mapping

import numpy as np

from . import run_batches, sample_schemas as ss

TOPICS = ("/gnss/fix", "/timesync/state", "/pps")
_ARRAY_KINDS = frozenset({ss.TIME, ss.F32, ss.F64S, ss.I64S, ss.COUNTS})
_FLOAT_KINDS = frozenset({ss.F32, ss.F64S})
_ONCE_KINDS = frozenset({ss.STR, ss.BOOL, ss.I64, ss.F64})  # one value a message (in the key)


def _layout(topic: str) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...], str]:
    """(float arrays, other arrays, values once a message, the time field) of ``topic``."""
    floats, others, once = [], [], []
    for name, kind in ((f[0], f[1]) for f in ss.STREAMS[topic][2] if f[1] != ss.RESERVED):
        if kind == ss.RUN_LEN:
            continue
        if kind in _FLOAT_KINDS:
            floats.append(name)
        elif kind in _ARRAY_KINDS:
            others.append(name)
        elif kind in _ONCE_KINDS:
            once.append(name)
        else:  # a slow state per run, sample indices: not a stream of single samples
            raise ValueError(f"{topic}: field {name!r} of kind {kind!r} has no column here")
    time_field = ss.STREAMS[topic][2][0][0]
    return tuple(floats), tuple(others), tuple(once), time_field


_LAYOUTS = {t: _layout(t) for t in TOPICS}


def _plain(v: Any) -> Any:
    # numpy scalars as Python numbers, as as_run made them (protobuf takes either; the key compares them)
    return v.item() if isinstance(v, np.generic) else v


def takes(topic: str, payload: Mapping[str, Any]) -> bool:
    """Whether ``payload`` is one sample of a stream batched here (its time a number)."""
    lay = _LAYOUTS.get(topic)
    if lay is None:
        return False
    t = payload.get(lay[3])
    return t is not None and not isinstance(t, (list, tuple, np.ndarray))


def key(topic: str, payload: Mapping[str, Any]) -> tuple:
    """What the samples of one batch share, as ``run_batches.key`` decides it on the payload
    ``as_run`` made: which integer arrays it has (an absent one starts a message of its own;
    a float array is always there, NaN for none) and its values once a message."""
    _floats, others, once, _t = _LAYOUTS[topic]
    get = payload.get
    return (tuple([get(k) is not None for k in others]), tuple([_plain(get(k)) for k in once]))


class SampleBatch:
    """One topic's open batch: ``add`` a sample, ``encode`` the message. Not thread-safe."""

    __slots__ = ("topic", "key", "log_ns", "seq", "n", "_cols", "_floats", "_others", "_once")

    def __init__(self, topic: str, key_: tuple, log_ns: int, seq: int, payload: Mapping[str, Any]):
        floats, others, once, _t = _LAYOUTS[topic]
        self.topic, self.key, self.log_ns, self.seq = topic, key_, int(log_ns), int(seq)
        self._floats = floats
        self._others = tuple(k for k, present in zip(others, key_[0]) if present)
        self._once = {k: v for k, v in zip(once, key_[1]) if v is not None}
        self._cols: dict[str, list] = {k: [] for k in floats + self._others}
        self.n = 0
        self.add(payload)

    def __len__(self) -> int:
        return self.n

    def add(self, payload: Mapping[str, Any]) -> None:
        """One more sample of the batch's key (``key(topic, payload) == self.key``)."""
        cols, get = self._cols, payload.get
        for k in self._floats:
            v = get(k)
            cols[k].append(math.nan if v is None else _plain(v))  # as_run: no value is NaN
        for k in self._others:
            cols[k].append(_plain(get(k)))
        self.n += 1

    def encode(self) -> bytes:
        """The batch's protobuf bytes: ``run_batches.merge``'s message of these runs of one."""
        return _message(self.topic, self._once, self._cols, self.n)


def _message(topic: str, once: Mapping[str, Any], cols: Mapping[str, list], n: int) -> bytes:
    """One batch's protobuf bytes: the values once a message, the columns of its ``n``
    samples, and ``run_len`` (each sample a run of one) when there is more than one."""
    payload: dict[str, Any] = dict(once)
    payload.update(cols)
    if n > 1:
        payload["run_len"] = [1] * n
    return ss.encode(topic, payload)


def limit() -> int:
    return run_batches.MAX_SAMPLES


def block_batches(topic: str, columns: Mapping[str, Any], log_ns: np.ndarray,
                  flush_ns: int) -> Iterator[tuple[int, int, bytes]]:
    """Consecutive samples of ``topic`` given as columns (every field one value per sample,
    None or NaN for no value), cut into the batches the recorder makes of them written one
    by one: a new batch where the key changes (``key``), at ``flush_ns`` of log time
    (``log_ns``, one per sample, in order) and at the sample limit. Yields (first sample,
    end, the batch's protobuf bytes), each message the one ``SampleBatch`` encodes."""
    floats, others, once, _t = _LAYOUTS[topic]
    n = len(log_ns)
    cols = {k: (v.tolist() if isinstance(v, np.ndarray) else list(v)) for k, v in columns.items()}
    for k, v in cols.items():
        if len(v) != n:
            raise ValueError(f"{topic}: column {k} has {len(v)} values for {n} samples")
    absent = [None] * n
    # the key of each sample: which integer arrays it has, its values once a message
    keys = list(zip(*[[x is not None for x in cols.get(k, absent)] for k in others],
                    *[[_plain(x) for x in cols.get(k, absent)] for k in once]))
    logs = [int(x) for x in log_ns]
    most = limit()
    closes = ss.batch_closes  # the cut of samples written one by one (times out of order too, as write takes them)
    i0 = 0
    while i0 < n:
        i1, k = i0 + 1, keys[i0]
        while i1 < n and not closes(logs[i0], i1 - i0, k, logs[i1], 1, keys[i1], flush_ns, most):
            i1 += 1
        part = {name: [math.nan if x is None else x for x in cols.get(name, absent)[i0:i1]] for name in floats}
        part.update({name: cols[name][i0:i1] for name, present in zip(others, k[:len(others)]) if present})
        once_values = {name: v for name, v in zip(once, k[len(others):]) if v is not None}
        yield i0, i1, _message(topic, once_values, part, i1 - i0)
        i0 = i1
