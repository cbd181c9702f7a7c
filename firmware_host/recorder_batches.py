"""The recorder's open batches: per topic, what it has been given and not yet written,
kept in memory until the batch closes (``flush_s`` of log time, its size limit, a
change of what its items share) or the chunk does.

Two kinds of batch (``sample_schemas.BATCHED``): the reads of a raw input
(``raw_batches``) or the runs of a sample stream (``run_batches``), kept as
[(log_ns, sequence, payload)]; and the one-sample streams taken column by column
(``sample_columns.SampleBatch``). Either is written as one message with the log
time and sequence number of its first item; each item keeps its own sequence
number, so a reader sees lost ones. No I/O here: the recorder writes what
:meth:`OpenBatches.pop` gives. Not thread-safe.
"""
from __future__ import annotations

from typing import Any, Mapping

from . import sample_columns, sample_schemas


class OpenBatches:
    """The open batch of each batched topic, in the order they were opened."""

    def __init__(self) -> None:
        # a list of (log_ns, sequence, payload), or a sample_columns.SampleBatch
        self._items: dict[str, Any] = {}
        self._sizes: dict[str, int] = {}  # samples (runs) or reads in each open batch of a list
        # what the reads of each open batch share (sample_schemas.batch_key), worked out once
        # for the batch's first read rather than again for it at every read after it
        self._keys: dict[str, tuple] = {}
        self._limits = {t: sample_schemas.batch_limit(t) for t in sample_schemas.BATCHED}

    def __bool__(self) -> bool:
        return bool(self._items)

    def __contains__(self, topic: str) -> bool:
        return topic in self._items

    def topics(self) -> list[str]:
        return list(self._items)

    def read_closes(self, topic: str, log_ns: int, size: int, key: tuple, flush_ns: int) -> bool:
        """Whether ``topic``'s open batch must be written before a read (run) of ``size``
        samples and ``key`` at ``log_ns`` joins: it spans ``flush_ns`` of log time, would pass
        its limit, or shares other strings (or is of the other kind)."""
        items = self._items.get(topic)
        return bool(items) and (not isinstance(items, list) or sample_schemas.batch_closes(
            items[0][0], self._sizes[topic], self._keys[topic], log_ns, size, key, flush_ns, self._limits[topic]))

    def add_read(self, topic: str, log_ns: int, seq: int, payload: Mapping[str, Any], size: int,
                 key: tuple) -> None:
        """A read (run) into ``topic``'s open batch, opening one if there is none."""
        items = self._items.get(topic)
        if not items:
            items = self._items[topic] = []
            self._keys[topic] = key
            self._sizes[topic] = 0
        items.append((log_ns, seq, payload))
        self._sizes[topic] += size

    def sample_closes(self, topic: str, log_ns: int, key: tuple, flush_ns: int) -> bool:
        """Whether ``topic``'s open batch must be written before a one-sample payload of ``key``
        (``sample_columns.key``) at ``log_ns`` joins: the same rule as :meth:`read_closes`."""
        b = self._items.get(topic)
        return b is not None and (not isinstance(b, sample_columns.SampleBatch) or sample_schemas.batch_closes(
            b.log_ns, b.n, b.key, log_ns, 1, key, flush_ns, self._limits[topic]))

    def add_sample(self, topic: str, log_ns: int, seq: int, payload: Mapping[str, Any], key: tuple) -> None:
        """A one-sample payload into ``topic``'s open column batch, opening one if there is none."""
        b = self._items.get(topic)
        if b is None:
            self._items[topic] = sample_columns.SampleBatch(topic, key, log_ns, seq, payload)
        else:
            b.add(payload)

    def pop(self, topic: str) -> tuple[bytes, int, int, int] | None:
        """Close ``topic``'s open batch: (its message, log time and sequence of its first item,
        the items it holds), or None if none is open."""
        items = self._items.pop(topic, None)
        self._sizes.pop(topic, None)
        self._keys.pop(topic, None)
        if not items:
            return None
        if isinstance(items, sample_columns.SampleBatch):
            return items.encode(), items.log_ns, items.seq, len(items)
        data = sample_schemas.encode_batch(topic, [(t, p) for t, _s, p in items])
        return data, items[0][0], items[0][1], len(items)

    def drop_all(self) -> dict[str, int]:
        """Forget every open batch (their file failed): the items each held, per topic."""
        lost = {topic: len(items) for topic, items in self._items.items()}
        self._items.clear()
        self._sizes.clear()
        self._keys.clear()
        return lost
