"""The processor's datum: which one is in force, learning one, telling the recording.

A mixin of :class:`firmware_host.processor.Processor` (its ``datum`` store,
``learner``, ``rec`` and ``leap_s``). The datum may change under the running
box in three ways besides the learning: a Modbus write (another thread,
through the thread-safe store), ``midspan datum set`` (another process,
through the file: :meth:`DatumOutputs.poll_datum`, once a second) and
``midspan datum clear``. Whichever way, the processor notices at its next
output (the store's datum is not the one it last recorded) and writes a new
``datum`` metadata record into the open file, so a recording says which
datum its deflections are measured from from then on.
"""
from __future__ import annotations

import numpy as np

from timesync.gpstime import gps_to_unix_ns

from .datum import Datum, DatumError, datum_metadata


_UNREADABLE = "kept the datum in force, the file changed but cannot be read"
# the file could not be read when the box started: no datum, none learned over it, until it reads
_UNREADABLE_AT_START = "no datum in force, the file cannot be read (mend it, or clear it to learn anew)"


class DatumOutputs:
    """See the module docstring."""

    def _datum_for(self, t_gps_ns: np.ndarray, height_m: np.ndarray) -> Datum | None:
        """The datum in force for this run of fused samples: the store's, or one learned now."""
        datum = self.datum.current()
        if datum is None and self.learner is not None and not self.datum.unreadable:
            learned = self.learner.push(t_gps_ns, height_m, gps_to_unix_ns(int(t_gps_ns[-1]), self.leap_s))
            if learned is not None:
                try:
                    datum = self.datum.set(learned)
                except OSError as exc:  # in force for this run all the same; said in /health
                    self._device("datum", "degraded", f"learned datum not persisted: {exc}")
                    datum = self.datum.hold(learned)
        if datum is not self._datum_seen:
            self._datum_changed(datum)
        return datum

    def _datum_changed(self, datum: Datum | None) -> None:
        """A new datum (set by another process, over Modbus, or learned): into the recording now."""
        self._datum_seen = datum
        if datum is None and self.learner is not None:
            self.learner.restart()  # cleared: learn anew from here, not from what was averaged before
        if self.rec is not None and hasattr(self.rec, "set_metadata"):
            self.rec.set_metadata("datum", datum_metadata(datum))

    def poll_datum(self) -> None:
        """Pick up a datum file changed by another process (``midspan datum set`` on a running box)."""
        try:
            self.datum.reload_if_changed()
        except DatumError as exc:
            self._device("datum", "degraded", f"{_UNREADABLE_AT_START if self.datum.unreadable else _UNREADABLE}: {exc}")
            return
        entry = self.devices.get("datum")
        if entry is not None and entry.reason.startswith((_UNREADABLE, _UNREADABLE_AT_START)):
            self._device("datum", "ok", "the datum file is readable again")
        if self.datum.current() is not self._datum_seen:
            self._datum_changed(self.datum.current())
