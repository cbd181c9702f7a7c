"""What a recording says of the box that recorded it: its ``config`` metadata record, and the
recorder's own record about itself (``midspan``: leap seconds, chunk period), read here and
nowhere else.

Two forms exist. ``midspan run`` (and ``simulate``) record the flat configuration: every key
(``accel.part``, ``box.id``) with a JSON value. Older files and hand-made ones give short keys
(``part``, ``odr_hz``, ``range_g``) as plain text. A key the record lacks reads as None.

A key that is there but cannot be read (not JSON in the flat form, or not of the key's kind:
a part that is a number, a rate that is text) is a damaged file. :class:`DamagedRecord` names
the key and its text, and the caller decides what stands in for it, and says so: a
configuration given with ``--config`` (``reprocess.run.hold_to_recording``), the archive
folder's box id (``fleet.tables.recording_info``); with nothing to stand in, the refusal is
the message.
"""
from __future__ import annotations

import json
import math
from typing import Any, Callable

from .errors import ConfigError
from .recorder_metadata import OWN

# the flat keys of `midspan run` the older files gave under a short name
SHORT_KEYS = {"accel.part": "part", "accel.odr_hz": "odr_hz", "accel.range_g": "range_g",
              "accel.i2c_clock_hz": "i2c_clock_hz", "timesync.merge_delay_s": "merge_delay_s",
              "timesync.leap_s": "leap_s", "fusion.sensor_profile": "fusion_profile"}


class DamagedRecord(ConfigError):
    """A key of the recording's configuration metadata is present but unreadable."""

    def __init__(self, key: str, text: Any, why: str, record: str = "configuration metadata") -> None:
        self.key = key
        shown = str(text)
        shown = shown if len(shown) <= 40 else shown[:37] + "..."
        super().__init__(f"the recording's {record} has an unreadable {key!r} ({shown!r}: {why})")


def _number(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TypeError(f"a number, not {type(v).__name__}")
    if not math.isfinite(v):  # (JSON's NaN and Infinity, 1e999; int() of one is an OverflowError)
        raise ValueError("not a finite number")
    return float(v)


def _text(v: Any) -> str:
    if not isinstance(v, str):
        raise TypeError(f"text, not {type(v).__name__}")
    return v


def _integer(v: Any) -> int:
    if _number(v) != int(v):
        raise ValueError("not a whole number")
    return int(v)


def _part(v: Any) -> str:
    from drivers.accel import PARTS

    if _text(v) not in PARTS:
        raise ValueError(f"not a part the drivers read ({', '.join(PARTS)})")
    return v


NUMBER: Callable[[Any], float] = _number
TEXT: Callable[[Any], str] = _text
INTEGER: Callable[[Any], int] = _integer
PART: Callable[[Any], str] = _part  # an accelerometer part the drivers have


def recorded(meta: dict, key: str, kind: Callable[[Any], Any]) -> Any:
    """The recording's value of the flat configuration key ``key`` as ``kind`` (``NUMBER``,
    ``TEXT``, ``PART``), from the flat form or, failing that, the older short one; None if it has neither.

    ``meta``: the recording's metadata records by name. Raises :class:`DamagedRecord`."""
    cfg = meta.get("config") or {}
    if key in cfg:
        text = cfg[key]
        try:
            value = json.loads(text)
        except (TypeError, ValueError):
            raise DamagedRecord(key, text, "not a JSON value") from None
    elif SHORT_KEYS.get(key) in cfg:
        return _plain(SHORT_KEYS[key], cfg[SHORT_KEYS[key]], kind)
    else:
        return None
    try:
        return kind(value)
    except (TypeError, ValueError) as exc:
        raise DamagedRecord(key, text, f"{exc}") from None


def recorded_own(meta: dict, key: str, kind: Callable[[Any], Any] = NUMBER) -> Any:
    """A value of the recorder's own record (``midspan``: ``leap_s``, ``flush_s``, plain text) as
    ``kind``; None if absent. Raises :class:`DamagedRecord`."""
    text = (meta.get(OWN) or {}).get(key)
    return None if text is None else _plain(f"{OWN}.{key}", text, kind, "recorder's own metadata")


def _plain(key: str, text: Any, kind: Callable[[Any], Any], record: str = "configuration metadata") -> Any:
    """A value written as plain text (the older short keys, the recorder's own record) as ``kind``:
    a number read from its text first."""
    value = text
    if kind in (NUMBER, INTEGER):
        try:
            value = float(text)
        except (TypeError, ValueError):
            raise DamagedRecord(key, text, "not a number", record) from None
    try:
        return kind(value)
    except (TypeError, ValueError) as exc:
        raise DamagedRecord(key, text, f"{exc}", record) from None
