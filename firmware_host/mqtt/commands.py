"""Remote commands over MQTT: off by default, an allow-list, the Modbus writes' range checks.

One command, ``midspan/<box_id>/cmd/set``, with a JSON payload
``{"id": "<any string or integer>", "values": {"<holding value>": <number>, ...}}``.
Its values are holding values of the Modbus map (alarm thresholds,
``datum_setpoint_m``); only those in ``mqtt.commands`` are accepted, and they
are checked and applied by the code Modbus writes use
(:func:`firmware_host.holding_writes.apply_holding_writes`): all or nothing.
A retained command is refused (it would be applied again at every
reconnection). Every command is logged, accepted or refused, and answered on
``midspan/<box_id>/cmd_result`` with its ``id``.
"""
from __future__ import annotations

import json
import logging
import time
from typing import Any, Callable

from ..alarms import ThresholdError, ThresholdStore
from ..datum import DatumError, DatumStore
from ..holding_writes import apply_holding_writes
from . import payloads

log = logging.getLogger("midspan.mqtt.commands")

COMMANDS = ("set",)


class CommandHandler:
    """``handler(name, payload_bytes, retained) -> cmd_result message`` (without ``seq``)."""

    def __init__(self, box_id: str, allowed: tuple[str, ...], thresholds: ThresholdStore, datum: DatumStore,
                 utc_clock: Callable[[], int] = time.time_ns, gps_now_ns: Callable[[], int] = lambda: 0) -> None:
        self.box_id = box_id
        self.allowed = tuple(allowed)
        self.thresholds = thresholds
        self.datum = datum
        self.utc_clock = utc_clock
        self.gps_now_ns = gps_now_ns
        self.accepted = self.refused = 0

    def __call__(self, name: str, payload: bytes, retained: bool = False) -> dict[str, Any]:
        request_id = None
        try:
            if name not in COMMANDS:
                raise _Refused(f"unknown command {name!r}; known: {', '.join(COMMANDS)}")
            if retained:
                raise _Refused("a retained command is not accepted (it would be applied again at every "
                               "reconnection): publish it with retain = false")
            try:
                body = json.loads(payload)
            except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
                # (RecursionError: nested past what the parser recurses)
                raise _Refused(f"the payload is not JSON: {exc}") from None
            if not isinstance(body, dict):
                raise _Refused("the payload must be a JSON object {\"id\": ..., \"values\": {...}}")
            request_id = body.get("id")
            values = body.get("values")
            if not isinstance(values, dict) or not values:
                raise _Refused("\"values\" must be a non-empty object of holding value names and numbers")
            outside = [k for k in values if k not in self.allowed]
            if outside:
                raise _Refused(f"not in mqtt.commands (the allow-list): {', '.join(map(str, outside))}; "
                               f"allowed: {', '.join(self.allowed) or 'nothing'}")
            try:
                applied = apply_holding_writes(values, self.thresholds, self.datum, int(self.utc_clock()), "mqtt")
            except (ThresholdError, DatumError) as exc:
                raise _Refused(str(exc)) from None
            except OSError as exc:
                log.error("mqtt command %s (id %s) not persisted: %s", name, _short(request_id), exc)
                self.refused += 1
                return self._answer(name, request_id, False, f"not persisted: {exc}")
        except _Refused as exc:
            self.refused += 1
            log.warning("mqtt command %s (id %s) refused: %s", name, _short(request_id), exc)
            return self._answer(name, request_id, False, str(exc))
        self.accepted += 1
        done = {**applied.thresholds, **({} if applied.datum is None else {"datum_setpoint_m": applied.datum.height_m})}
        log.warning("mqtt command %s (id %s) accepted: %s", name, _short(request_id), done)
        return self._answer(name, request_id, True, "applied", done)

    def _answer(self, name, request_id, accepted, reason, applied=None) -> dict[str, Any]:
        return payloads.cmd_result(self.box_id, self.gps_now_ns(), name, request_id, accepted, reason, applied)


class _Refused(Exception):
    pass


def _short(request_id: Any, most: int = 80) -> str:
    """A request id for the log: whatever the sender chose (any JSON), at most ``most`` characters
    of its repr, so that one command cannot write a megabyte into the journal."""
    text = repr(request_id)
    return text if len(text) <= most else f"{text[:most]}... ({len(text)} characters)"
