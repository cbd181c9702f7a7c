"""Edges of a GPIO line (the receiver's PPS, or the accelerometer's DRDY) via libgpiod v2.

An *edge source* is anything with::

    read_edges(timeout_s: float | None = 0.0) -> list[Edge]   # waits up to timeout_s
    read_edge_times(timeout_s=0.0) -> np.ndarray             # their t_mono_ns only, int64
    counters -> EdgeCounters                                 # edges, missed
    close()

:class:`GpiodEdgeSource` is the real backend (``gpiod`` is imported only
there); :class:`drivers.sim.pps_source.SimPpsSource` is its twin. The same
class serves the accelerometer's DRDY/INT line: build a second source with
that line's offset.

Events the kernel could not hand on (its event buffer overflowed, or the
reader was late) show up as jumps of ``line_seqno``; they are counted in
``counters.missed``, never hidden.
"""
from __future__ import annotations

import errno
import os
from dataclasses import dataclass
from datetime import timedelta
from typing import Protocol

import numpy as np

from drivers.errors import DeviceNotFound, DriverError
from drivers.types import Edge


class LineBusy(DriverError):
    """The GPIO line is already requested by someone else (another process, a kernel driver)."""


@dataclass
class EdgeCounters:
    edges: int = 0  # edges handed on
    missed: int = 0  # edges the kernel counted but we never got (line_seqno gaps)
    reads: int = 0


class EdgeSource(Protocol):
    counters: EdgeCounters

    def read_edges(self, timeout_s: float | None = 0.0) -> list[Edge]: ...

    def read_edge_times(self, timeout_s: float | None = 0.0) -> np.ndarray: ...

    def close(self) -> None: ...


class SeqnoTracker:
    """Counts events lost between deliveries from the line sequence numbers."""

    def __init__(self, counters: EdgeCounters):
        self.counters = counters
        self._last_line: int | None = None

    def accept(self, edge: Edge) -> None:
        if self._last_line is not None and edge.line_seqno > self._last_line + 1:
            self.counters.missed += edge.line_seqno - self._last_line - 1
        self._last_line = edge.line_seqno
        self.counters.edges += 1


EVENT_CLOCKS = ("monotonic", "realtime", "hte")


class GpiodEdgeSource:
    """Rising (or both) edges of one line of a GPIO chip, timestamped by the kernel.

    ``event_clock`` is the clock the kernel stamps edges with: "monotonic"
    (default; what the rest of the appliance calls ``t_mono_ns``), "realtime"
    or "hte" (a hardware timestamp engine, where the SoC has one).

    Not thread-safe (a libgpiod LineRequest needs external synchronisation):
    one thread reads a source.
    """

    def __init__(self, chip: str, line: int | str, *, event_clock: str = "monotonic",
                 edge: str = "rising", consumer: str = "midspan-pps",
                 event_buffer_size: int = 64, debounce_us: int = 0):
        if event_clock not in EVENT_CLOCKS:
            raise ValueError(f"event_clock must be one of {EVENT_CLOCKS}, got {event_clock!r}")
        if edge not in ("rising", "falling", "both"):
            raise ValueError(f"edge must be rising, falling or both, got {edge!r}")
        import gpiod  # the real backend only: the simulation runs without libgpiod
        from gpiod.line import Clock, Direction, Edge as GEdge

        self.chip_path, self.line = chip, line
        self.counters = EdgeCounters()
        self._seq = SeqnoTracker(self.counters)
        self._gpiod = gpiod
        self._rising_type = gpiod.EdgeEvent.Type.RISING_EDGE
        if not os.path.exists(chip):
            raise DeviceNotFound(
                f"GPIO chip {chip} does not exist; list the chips with `gpiodetect` "
                f"(the 40-pin header of a Raspberry Pi 5 is /dev/gpiochip4 on older kernels, "
                f"/dev/gpiochip0 on newer) and set the configured chip")
        try:
            self._chip = gpiod.Chip(chip)
        except PermissionError as err:
            raise DeviceNotFound(f"GPIO chip {chip}: permission denied; add the service user "
                                 f"to the 'gpio' group") from err
        except OSError as err:
            raise DeviceNotFound(f"GPIO chip {chip} cannot be opened: {err}") from err
        try:
            try:
                offset = self._chip.line_offset_from_id(line)
            except (ValueError, OSError) as err:
                n = self._chip.get_info().num_lines
                raise DeviceNotFound(
                    f"GPIO line {line!r} is not on {chip} ({n} lines, offsets 0-{n - 1}); "
                    f"`gpioinfo {os.path.basename(chip)}` lists their names") from err
            self.line_offset = offset
            info = self._chip.get_line_info(offset)
            if info.used:
                raise LineBusy(self._busy_message(chip, offset, info.consumer))
            settings = gpiod.LineSettings(
                direction=Direction.INPUT,
                edge_detection={"rising": GEdge.RISING, "falling": GEdge.FALLING,
                                "both": GEdge.BOTH}[edge],
                event_clock={"monotonic": Clock.MONOTONIC, "realtime": Clock.REALTIME,
                             "hte": Clock.HTE}[event_clock],
                debounce_period=timedelta(microseconds=debounce_us))
            try:
                self._req = self._chip.request_lines({offset: settings}, consumer=consumer,
                                                     event_buffer_size=event_buffer_size)
            except NotImplementedError as err:
                # gpiod raises this (not OSError) for EOPNOTSUPP: a kernel built without
                # CONFIG_HTE answers an HTE request so (seen on gpio-sim in tests/hil)
                if event_clock == "hte":
                    raise DriverError(f"GPIO line {offset} on {chip}: this kernel/SoC has no "
                                      f"hardware timestamp engine; use event_clock=monotonic") from err
                raise DriverError(f"GPIO line {offset} on {chip} cannot be requested: {err}") from err
            except OSError as err:
                if err.errno == errno.EBUSY:
                    consumer_now = self._chip.get_line_info(offset).consumer
                    raise LineBusy(self._busy_message(chip, offset, consumer_now)) from err
                if event_clock == "hte" and err.errno in (errno.EINVAL, errno.EOPNOTSUPP):
                    raise DriverError(f"GPIO line {offset} on {chip}: this kernel/SoC has no "
                                      f"hardware timestamp engine; use event_clock=monotonic") from err
                raise DriverError(f"GPIO line {offset} on {chip} cannot be requested: {err}") from err
        except BaseException:
            self._chip.close()
            raise

    @staticmethod
    def _busy_message(chip: str, offset: int, consumer: str) -> str:
        who = consumer or "an unnamed consumer"
        hint = ("the pps-gpio overlay owns it: remove `dtoverlay=pps-gpio,...` from "
                "/boot/firmware/config.txt and reboot, or wire PPS to another pin"
                if "pps" in who.lower() else
                "stop the process using it (`gpioinfo` shows the consumer) or choose another line")
        return f"GPIO line {offset} on {chip} is already claimed by '{who}': {hint}"

    def read_edges(self, timeout_s: float | None = 0.0) -> list[Edge]:
        """Edges available now, waiting up to ``timeout_s`` (None: forever) for the first."""
        self.counters.reads += 1
        if not self._req.wait_edge_events(timeout_s):
            return []
        out = []
        for ev in self._req.read_edge_events():
            edge = Edge(t_mono_ns=int(ev.timestamp_ns), line_offset=int(ev.line_offset),
                        global_seqno=int(ev.global_seqno), line_seqno=int(ev.line_seqno),
                        rising=ev.event_type == self._rising_type)
            self._seq.accept(edge)
            out.append(edge)
        return out

    def read_edge_times(self, timeout_s: float | None = 0.0) -> np.ndarray:
        """The ``t_mono_ns`` of ``read_edges`` as an int64 array (sequence numbers are
        still checked): for a line where only the instants matter, such as DRDY."""
        return np.array([e.t_mono_ns for e in self.read_edges(timeout_s)], dtype=np.int64)

    def fileno(self) -> int:
        """For select/poll loops: readable when edges are waiting."""
        return self._req.fd

    def close(self) -> None:
        req, self._req = getattr(self, "_req", None), None
        if req is not None:
            req.release()
        chip, self._chip = getattr(self, "_chip", None), None
        if chip is not None:
            chip.close()

    def __enter__(self) -> "GpiodEdgeSource":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
