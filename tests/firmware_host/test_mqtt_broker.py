"""The publisher against a real Mosquitto on 127.0.0.1 (tests/mqtt_broker.py): TLS with the server
verified, user name and password or a client certificate, the broker stopped and started again, refused
credentials, a wrong CA or certificate, the outbox at its bound, a slow subscriber, and a publisher
restarted in the middle of its backlog. Every test is bounded (messages and waits)."""
from __future__ import annotations

import json
import re
import time

import pytest

from firmware_host import config
from firmware_host.alarms import AlarmState
from firmware_host.live_state import LiveSnapshot
from firmware_host.errors import ConfigError
from firmware_host.mqtt import payloads
from firmware_host.mqtt.link import MqttSettings
from firmware_host.mqtt.outbox import Outbox
from firmware_host.mqtt.publisher import Publisher
from tests.mqtt_broker import USERS, Subscriber, broker, write_password_file  # noqa: F401

BOX = "test-box"


def _cfg(tmp_path, b, **mqtt):
    """A configuration for ``b`` (TLS, the box's user and password file, the test CA) with ``mqtt`` changes."""
    pw = write_password_file(tmp_path / "mqtt-password", USERS["box"])
    m = {"enabled": True, "url": b.url, "username": "box", "password_file": str(pw),
         "ca_file": str(b.certs["ca.pem"]), "outbox_file": str(tmp_path / "outbox.sqlite"), **mqtt}
    return config.validate({"box": {"id": BOX}, "mqtt": m})


def _summary(i: int) -> dict:
    return payloads.summary(BOX, LiveSnapshot(t_gps_ns=10**18 + i * 10**9, height_m=100.0 + i * 1e-4))


def _alarm(i: int) -> dict:
    return payloads.alarm(BOX, LiveSnapshot(t_gps_ns=10**18 + i * 10**9,
                                            alarms=AlarmState(dynamic=True, changed=("dynamic",))))


def _run_until(pub: Publisher, cond, timeout_s: float = 20.0) -> bool:
    """Drive the publisher on its own clock (no thread) until ``cond()``; False after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pub.run_once(time.monotonic_ns(), io_timeout_s=0.01)
        if cond():
            return True
    return False


def _check_stream(sub: Subscriber, first_seq: int, last_seq: int) -> dict:
    """Every seq in [first, last] arrived once or as a duplicate; first arrivals in order on each topic."""
    seen: dict[int, int] = {}
    per_topic: dict[str, list[int]] = {}
    with sub.lock:
        msgs = [(t, p) for t, p, _ in sub.messages if not t.endswith("/state")]
    for t, p in msgs:
        seen[p["seq"]] = seen.get(p["seq"], 0) + 1
        if seen[p["seq"]] == 1:
            per_topic.setdefault(t, []).append(p["seq"])
    missing = sorted(set(range(first_seq, last_seq + 1)) - set(seen))
    assert not missing, f"{len(missing)} seq never arrived, e.g. {missing[:10]}"
    for t, seqs in per_topic.items():
        assert seqs == sorted(seqs), f"{t}: out of order: {seqs}"
    return {"duplicates": sum(n - 1 for n in seen.values()), "topics": sorted(per_topic)}


@pytest.fixture
def office(broker, request):
    sub = Subscriber(broker, client_id=f"office-{request.node.name}"[:60])
    yield sub
    sub.close()


def test_tls_and_password_deliver_every_kind_valid_and_numbered(broker, office, tmp_path):
    pub = Publisher(MqttSettings.from_config(_cfg(tmp_path, broker)), gps_now_ns=lambda: 10**18,
                    datum=lambda: (101.25, "config"))
    assert _run_until(pub, lambda: pub.status.connected)
    for i in range(10):
        pub.offer(lambda i=i: _summary(i))
    pub.offer(lambda: _alarm(10))
    assert _run_until(pub, lambda: pub.status.acked == 11 and len(office.of(f"{BOX}/event/alarm")) == 1)
    assert office.wait_for(lambda m: len(m) >= 12)
    pub.close()
    assert office.wait_for(lambda m: any(p.get("state") == "offline" for t, p, _ in m))
    with office.lock:
        msgs = list(office.messages)
    for t, p, _ in msgs:
        payloads.check(p)
        assert p["box_id"] == BOX
    live = [p["seq"] for t, p, _ in msgs if t == f"midspan/{BOX}/summary"]
    assert live == list(range(1, 11))  # gap-free from the first message of this outbox
    states = [p for t, p, _ in msgs if t == f"midspan/{BOX}/state"]
    assert states[0]["state"] == "online" and states[0]["datum"] == {"height_m": 101.25, "source": "config"}
    assert states[-1]["state"] == "offline" and states[-1]["seq"] == 11


def test_a_client_certificate_is_accepted_and_one_from_another_ca_refused(broker, office, tmp_path):
    ok = config.validate({"box": {"id": BOX}, "mqtt": {
        "enabled": True, "url": f"mqtts://127.0.0.1:{broker.cert_port}", "ca_file": str(broker.certs["ca.pem"]),
        "cert_file": str(broker.certs["client.pem"]), "key_file": str(broker.certs["client.key"]),
        "outbox_file": str(tmp_path / "a.sqlite")}})
    pub = Publisher(MqttSettings.from_config(ok))
    pub.offer(lambda: _summary(0))
    assert _run_until(pub, lambda: pub.status.acked == 1)
    pub.close()
    bad = ok.with_(mqtt__cert_file=str(broker.certs["other-client.pem"]),
                   mqtt__key_file=str(broker.certs["other-client.key"]), mqtt__outbox_file=str(tmp_path / "b.sqlite"))
    pub = Publisher(MqttSettings.from_config(bad))
    pub.offer(lambda: _summary(0))
    assert not _run_until(pub, lambda: pub.status.connected, timeout_s=3.0)
    assert pub.status.last_error and pub.status.backlog_messages == 1
    pub.close()


def test_refused_credentials_keep_the_messages_and_say_why(broker, tmp_path):
    cfg = _cfg(tmp_path, broker)
    write_password_file(tmp_path / "mqtt-password", "not-the-password")
    pub = Publisher(MqttSettings.from_config(cfg))
    pub.offer(lambda: _summary(0))
    assert _run_until(pub, lambda: "refused" in pub.status.last_error, timeout_s=10.0), pub.status.last_error
    state, reason, extra = pub.status.entry()
    assert not pub.status.connected and state == "degraded" and "refused" in reason
    assert extra["backlog_messages"] == 1
    pub.close()


def test_a_server_certificate_from_another_ca_is_refused(broker, tmp_path):
    cfg = _cfg(tmp_path, broker, ca_file=str(broker.certs["other-ca.pem"]))
    pub = Publisher(MqttSettings.from_config(cfg))
    assert _run_until(pub, lambda: "certificate verify failed" in pub.status.last_error, timeout_s=10.0), \
        pub.status.last_error
    assert not pub.status.connected
    pub.close()


def test_the_broker_stopped_and_started_again_loses_nothing(broker, office, tmp_path):
    pub = Publisher(MqttSettings.from_config(_cfg(tmp_path, broker, drain_rate_per_s=200.0)))
    pub.start()
    n = 0
    try:
        for _ in range(40):
            pub.offer(lambda i=n: _summary(i))
            n += 1
            time.sleep(0.01)
        broker.stop()
        for _ in range(60):  # the link is down: the outbox keeps them
            pub.offer(lambda i=n: _summary(i))
            n += 1
            time.sleep(0.01)
        assert not pub.status.connected or pub.status.backlog_messages > 0
        broker.start()
        for _ in range(40):
            pub.offer(lambda i=n: _summary(i))
            n += 1
            time.sleep(0.02)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not (pub.status.connected and pub.status.backlog_messages == 0):
            time.sleep(0.05)
        assert pub.status.backlog_messages == 0 and pub.status.session >= 2
    finally:
        pub.stop()
    assert office.wait_for(lambda m: len({p["seq"] for t, p, _ in m if "seq" in p and not t.endswith("state")}) >= n,
                           timeout_s=30)
    got = _check_stream(office, 1, n)
    assert f"midspan/{BOX}/backlog/summary" in got["topics"]  # what waited went out as backlog


def test_the_outbox_bound_drops_summaries_keeps_alarms_and_counts(broker, office, tmp_path):
    cfg = _cfg(tmp_path, broker, outbox_max_bytes=64 * 1024)
    settings = MqttSettings.from_config(cfg)
    with Outbox(settings.outbox_file, settings.outbox_max_bytes) as ob:  # the link is down: all stored
        for i in range(2000):
            ob.append([_alarm(i) if i % 100 == 0 else _summary(i)])
        st = ob.stats()
    assert st.payload_bytes <= 64 * 1024 and st.dropped["summary"] > 1000
    pub = Publisher(settings)
    assert pub.status.dropped["summary"] == st.dropped["summary"]  # reported after the restart
    assert _run_until(pub, lambda: pub.status.backlog_messages == 0, timeout_s=30)
    pub.close()
    assert office.wait_for(lambda m: len(m) >= st.messages)
    alarms = office.of(f"{BOX}/backlog/event/alarm")
    assert [p["seq"] for p in alarms] == list(range(1, 2001, 100))  # every alarm, the oldest too
    summaries = office.of(f"{BOX}/backlog/summary")
    assert len(summaries) + len(alarms) + st.dropped["summary"] == 2000  # arrived + dropped = made
    assert [p["seq"] for p in summaries] == sorted(p["seq"] for p in summaries)
    assert summaries[-1]["seq"] == 2000  # the newest kept, the oldest dropped


def test_a_slow_subscriber_does_not_hold_the_publisher(broker, tmp_path):
    slow = Subscriber(broker, client_id="office-slow", delay_s=0.02)
    try:
        pub = Publisher(MqttSettings.from_config(_cfg(tmp_path, broker)))
        assert _run_until(pub, lambda: pub.status.connected)
        inflight = []
        for i in range(150):
            assert pub.offer(lambda i=i: _summary(i))
            pub.run_once(time.monotonic_ns(), io_timeout_s=0.0)
            inflight.append(pub.status.sent - pub.status.acked)
        assert _run_until(pub, lambda: pub.status.acked == 150)
        received_when_all_acked = len(slow.of("/summary"))
        pub.close()
        assert max(inflight) <= pub.s.max_inflight  # the window holds
        assert received_when_all_acked < 150  # the broker took them all while the subscriber was still reading
        assert slow.wait_for(lambda m: len([1 for t, *_ in m if t.endswith("/summary")]) == 150, timeout_s=30)
    finally:
        slow.close()


def test_a_publisher_restarted_mid_backlog_sends_the_rest(broker, office, tmp_path):
    cfg = _cfg(tmp_path, broker, drain_rate_per_s=100.0)
    settings = MqttSettings.from_config(cfg)
    with Outbox(settings.outbox_file, settings.outbox_max_bytes) as ob:
        ob.append([_summary(i) for i in range(300)])
    first = Publisher(settings)
    assert _run_until(first, lambda: first.status.acked >= 80)
    first.close()  # a restart: 300 - acked still in the outbox
    left = Outbox(settings.outbox_file, settings.outbox_max_bytes)
    remaining = len(left)
    left.close()
    assert 0 < remaining < 300
    second = Publisher(settings)
    assert _run_until(second, lambda: second.status.backlog_messages == 0, timeout_s=30)
    second.close()
    assert office.wait_for(lambda m: len({p.get("seq") for t, p, _ in m if t.endswith("summary")}) >= 300)
    got = _check_stream(office, 1, 300)
    assert got["duplicates"] <= settings.max_inflight  # at most what was in flight at the restart


def test_plain_tcp_and_loose_password_files_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="allow_plain"):
        config.validate({"mqtt": {"enabled": True, "url": "mqtt://127.0.0.1"}})
    assert config.validate({"mqtt": {"enabled": True, "url": "mqtt://127.0.0.1", "allow_plain": True}})
    pw = tmp_path / "pw"
    pw.write_text("secret\n")
    pw.chmod(0o644)
    cfg = config.validate({"mqtt": {"enabled": True, "url": "broker", "username": "u", "password_file": str(pw)}})
    with pytest.raises(ConfigError, match="group or others may read.*chmod 600"):
        MqttSettings.from_config(cfg)
    pw.chmod(0o600)
    s = MqttSettings.from_config(cfg)
    assert s.password == "secret" and s.broker.tls and s.broker.port == 8883 and "secret" not in repr(s)


def test_drops_while_the_link_is_down_degrade_the_link_entry(broker, tmp_path):
    from tests.mqtt_broker import free_port

    cfg = _cfg(tmp_path, broker, url=f"mqtts://127.0.0.1:{free_port()}", outbox_max_bytes=64 * 1024)
    pub = Publisher(MqttSettings.from_config(cfg))
    for i in range(300):  # ~0.6 KB each: about a third fits
        pub.offer(lambda i=i: _summary(i))
    pub.offer(lambda: _alarm(300))
    pub.run_once(time.monotonic_ns())
    st = pub.status
    state, reason, extra = st.entry()
    assert not st.connected and "cannot connect" in st.last_error
    assert st.dropped_this_run == st.dropped["summary"] > 100 and st.backlog_bytes <= 64 * 1024
    assert state == "degraded" and extra["backlog_messages"] == 301 - st.dropped["summary"]
    assert [r.kind for r in pub.outbox.rows(limit=1000)][-1] == "alarm"
    pub.close()


@pytest.mark.parametrize("url, says", [
    ("mqtts://[::1", "expected SCHEME://HOST[:PORT]"),        # urllib's ValueError 'Invalid IPv6 URL'
    ("mqtts://broker:0", "the port is not a number in 1..65535"),  # 0 had become the default 8883
    ("mqtts://bro ker", "expected SCHEME://HOST[:PORT]"),
    ("mqtts://broker:8883#x", "expected SCHEME://HOST[:PORT]"),
])
def test_a_broker_url_that_is_not_one_is_a_configuration_error(url, says):
    with pytest.raises(ConfigError, match=re.escape(says)):
        config.validate({"mqtt": {"enabled": True, "url": url}})


def test_a_broker_in_brackets_is_its_ipv6_address():
    from firmware_host.mqtt.link import parse_url

    assert parse_url("mqtts://[::1]:8884", allow_plain=False) == parse_url("[::1]:8884", allow_plain=False)
    assert parse_url("mqtts://[::1]:8884", allow_plain=False).host == "::1"
