"""Remote commands: the allow-list, the Modbus writes' range checks, refusals answered, and off by default."""
from __future__ import annotations

import json
import logging
import time

from firmware_host.alarms import ThresholdStore
from firmware_host.datum import DatumStore
from firmware_host.mqtt import payloads
from firmware_host.mqtt.commands import CommandHandler
from firmware_host.mqtt.link import MqttSettings
from firmware_host.mqtt.publisher import Publisher
from tests.firmware_host.test_mqtt_broker import BOX, _cfg, _run_until, _summary
from tests.mqtt_broker import Subscriber, broker  # noqa: F401

ALLOWED = ("dynamic_limit_m", "datum_setpoint_m")


def _handler():
    return CommandHandler(BOX, ALLOWED, ThresholdStore(None), DatumStore(), utc_clock=lambda: 1_797_000_000 * 10**9)


def _cmd(values, rid="r1") -> bytes:
    return json.dumps({"id": rid, "values": values}).encode()


def _answer(m) -> dict:
    out = json.loads(payloads.encode({**m, "seq": 1}))
    payloads.check(out)
    return out


def test_an_allowed_value_in_range_is_applied_logged_and_answered(caplog):
    h = _handler()
    with caplog.at_level(logging.INFO):
        a = _answer(h("set", _cmd({"dynamic_limit_m": 0.08, "datum_setpoint_m": 45.5})))
    assert a["accepted"] and a["id"] == "r1" and a["applied"] == {"dynamic_limit_m": 0.08, "datum_setpoint_m": 45.5}
    assert h.thresholds.current().dynamic_limit_m == 0.08
    d = h.datum.current()
    assert d.height_m == 45.5 and d.source == "mqtt" and d.set_utc_ns == 1_797_000_000 * 10**9
    assert "accepted" in caplog.text and "datum set over mqtt" in caplog.text


def test_refusals_apply_nothing_and_say_why(caplog):
    h = _handler()
    cases = [
        (("set", _cmd({"dynamic_limit_m": 9.0})), "outside"),                # the Modbus range check
        (("set", _cmd({"dynamic_limit_m": 0.08, "hysteresis_frac": 0.1})), "allow-list"),  # all or nothing
        (("set", _cmd({"dynamic_limit_m": 0.08, "datum_setpoint_m": 1e6})), "outside"),
        (("set", b"{not json"), "not JSON"),
        (("set", b"[" * 100_000 + b"]" * 100_000), "not JSON"),   # nested past the parser's depth
        (("set", _cmd({})), "non-empty"),
        (("reboot", _cmd({"dynamic_limit_m": 0.08})), "unknown command"),
        (("set", _cmd({"dynamic_limit_m": "high"})), "not a number"),
    ]
    with caplog.at_level(logging.WARNING):
        for args, why in cases:
            a = _answer(h(*args))
            assert not a["accepted"] and why in a["reason"], (args, a)
        a = _answer(h("set", _cmd({"dynamic_limit_m": 0.08}), True))
        assert not a["accepted"] and "retained" in a["reason"]
    assert h.thresholds.current().dynamic_limit_m == 0.05 and h.datum.current() is None
    assert h.refused == len(cases) + 1 and caplog.text.count("refused") == len(cases) + 1


def test_commands_over_the_broker_are_answered_on_cmd_result(broker, tmp_path):
    office = Subscriber(broker, client_id="office-commands")
    try:
        h = _handler()
        s = MqttSettings.from_config(_cfg(tmp_path, broker, commands_enabled=True))
        pub = Publisher(s, on_command=h)
        assert _run_until(pub, lambda: pub.status.connected)
        _run_until(pub, lambda: False, timeout_s=0.3)  # the subscription's SUBACK
        office.client.publish(f"midspan/{BOX}/cmd/set", _cmd({"dynamic_limit_m": 0.07}, "a"), qos=1)
        office.client.publish(f"midspan/{BOX}/cmd/set", _cmd({"dynamic_limit_m": 7.0}, "b"), qos=1)
        assert _run_until(pub, lambda: len(office.of("/cmd_result")) == 2)
        pub.close()
        ans = {a["id"]: a for a in office.of("/cmd_result")}
        assert ans["a"]["accepted"] and not ans["b"]["accepted"] and "outside" in ans["b"]["reason"]
        assert h.thresholds.current().dynamic_limit_m == 0.07
    finally:
        office.close()


def test_commands_are_off_by_default(broker, tmp_path):
    office = Subscriber(broker, client_id="office-nocommands")
    try:
        h = _handler()
        pub = Publisher(MqttSettings.from_config(_cfg(tmp_path, broker)), on_command=h)
        assert not pub.s.commands_enabled
        assert _run_until(pub, lambda: pub.status.connected)
        office.client.publish(f"midspan/{BOX}/cmd/set", _cmd({"dynamic_limit_m": 0.07}), qos=1)
        time.sleep(0.2)
        pub.offer(lambda: _summary(0))  # a marker after the command: once it is through, so is the command
        assert _run_until(pub, lambda: len(office.of("/summary")) == 1)
        _run_until(pub, lambda: False, timeout_s=0.3)
        pub.close()
        assert office.of("/cmd_result") == [] and h.thresholds.current().dynamic_limit_m == 0.05
    finally:
        office.close()


def test_a_huge_request_id_is_answered_but_not_written_whole_into_the_log(caplog):
    h = _handler()
    rid = "x" * 1_000_000
    with caplog.at_level(logging.INFO):
        a = _answer(h("set", _cmd({"dynamic_limit_m": 0.08}, rid=rid)))
        _answer(h("set", _cmd({"dynamic_limit_m": 9.0}, rid=rid)))
    assert a["accepted"] and a["id"] == rid  # the answer carries it, for the sender to match
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) >= 2 and max(map(len, lines)) < 500, [len(m) for m in lines]
