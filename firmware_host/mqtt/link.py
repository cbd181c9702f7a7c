"""The ``[mqtt]`` settings: where the broker is, how the box proves who it is, what it may do.

Secure by default: ``mqtts://`` (TLS, the server's certificate verified
against ``ca_file`` or the system's CAs, and its host name checked) is the
default scheme; ``mqtt://`` (plain TCP) is refused unless ``allow_plain``
says so. A password is read from ``password_file``, which must be readable
by its owner only (the same rule ssh applies to a private key), so it never
sits in the configuration or in a recording.
"""
from __future__ import annotations

import os
import urllib.parse
from dataclasses import dataclass, field

from ..errors import ConfigError
from ..private_file import check_owner_only

DEFAULT_PORT = {"mqtts": 8883, "mqtt": 1883}
#: messages handed to the client and not yet acknowledged, at most (the in-flight window)
MAX_INFLIGHT = 20
KEEPALIVE_S = 30


@dataclass(frozen=True)
class BrokerAddress:
    host: str
    port: int
    tls: bool

    @property
    def url(self) -> str:
        return f"{'mqtts' if self.tls else 'mqtt'}://{self.host}:{self.port}"


def parse_url(url: str, allow_plain: bool, where: str = "mqtt.url") -> BrokerAddress:
    """``mqtts://host[:port]`` (or a bare ``host[:port]``: TLS), ``mqtt://`` only with ``allow_plain``."""
    text = url.strip()
    if not text:
        raise ConfigError(f"{where} = {url!r} is empty: give the broker as mqtts://HOST[:PORT]")
    if "://" not in text:
        text = "mqtts://" + text
    shape = (f"{where} = {url!r}: expected SCHEME://HOST[:PORT] with nothing else (the user name "
             f"goes in mqtt.username, the password in mqtt.password_file)")
    try:
        u = urllib.parse.urlsplit(text)
    except ValueError:  # an unclosed [IPv6 bracket
        raise ConfigError(shape) from None
    if u.scheme not in DEFAULT_PORT:
        raise ConfigError(f"{where} = {url!r}: scheme {u.scheme!r} is not allowed; use mqtts:// (TLS) "
                          f"or, with mqtt.allow_plain = true, mqtt://")
    if u.scheme == "mqtt" and not allow_plain:
        raise ConfigError(f"{where} = {url!r} is plain TCP (mqtt://): credentials and values would cross the "
                          f"network unencrypted; use mqtts://, or set mqtt.allow_plain = true to accept it")
    try:
        port = u.port
    except ValueError:
        port = 0
    if port == 0:  # (0 is no broker's port; it had stood for the default)
        raise ConfigError(f"{where} = {url!r}: the port is not a number in 1..65535")
    port = port or DEFAULT_PORT[u.scheme]
    if (not u.hostname or u.path not in ("", "/") or u.query or u.fragment or u.username or u.password
            or any(c.isspace() for c in u.hostname)):
        raise ConfigError(shape)
    return BrokerAddress(u.hostname, int(port), u.scheme == "mqtts")


def read_password_file(path: str, where: str = "mqtt.password_file") -> str:
    """The password in ``path`` (its first line), if only its owner may read it; else a ConfigError."""
    check_owner_only(path, where, ConfigError)
    with open(path, encoding="utf-8") as fh:
        lines = fh.read().splitlines()
    if not lines or not lines[0]:
        raise ConfigError(f"{where} = {path!r} is empty: its first line is the password")
    return lines[0]


@dataclass(frozen=True)
class MqttSettings:
    """What the publisher needs, checked: see :meth:`from_config`."""

    broker: BrokerAddress
    box_id: str
    outbox_file: str
    outbox_max_bytes: int
    drain_rate_per_s: float
    summary_every_s: float = 1.0
    username: str = ""
    password: str = field(default="", repr=False)
    ca_file: str = ""
    cert_file: str = ""
    key_file: str = ""
    commands_enabled: bool = False
    commands: tuple[str, ...] = ()
    max_inflight: int = MAX_INFLIGHT
    keepalive_s: int = KEEPALIVE_S

    @classmethod
    def from_config(cls, cfg, url: str | None = None) -> "MqttSettings":
        """From a validated Config (``url``: the command line's ``--mqtt``, which wins over mqtt.url)."""
        m = cfg.section("mqtt")
        broker = parse_url(m["url"] if url is None else url, m["allow_plain"], "mqtt.url" if url is None else "--mqtt")
        for key in ("ca_file", "cert_file", "key_file"):
            if m[key] and not os.access(m[key], os.R_OK):
                raise ConfigError(f"mqtt.{key} = {m[key]!r}: cannot read it")
        if bool(m["cert_file"]) != bool(m["key_file"]):
            raise ConfigError("mqtt.cert_file and mqtt.key_file go together (a client certificate and its key)")
        if not broker.tls and (m["ca_file"] or m["cert_file"]):
            raise ConfigError("mqtt.ca_file/cert_file are set but mqtt.url is plain TCP (mqtt://): use mqtts://")
        password = read_password_file(m["password_file"]) if m["password_file"] else ""
        if password and not m["username"]:
            raise ConfigError("mqtt.password_file is set without mqtt.username")
        return cls(broker=broker, box_id=m["box_id"] or cfg["box.id"], outbox_file=m["outbox_file"],
                   outbox_max_bytes=int(m["outbox_max_bytes"]), drain_rate_per_s=float(m["drain_rate_per_s"]),
                   summary_every_s=float(m["summary_every_s"]), username=m["username"], password=password,
                   ca_file=m["ca_file"], cert_file=m["cert_file"], key_file=m["key_file"],
                   commands_enabled=bool(m["commands_enabled"]), commands=tuple(m["commands"]))
