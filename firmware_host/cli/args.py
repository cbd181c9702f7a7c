"""The kinds of ``midspan`` arguments, as argparse ``type=`` validators.

Each validator turns the text of one argument into its value or raises
``argparse.ArgumentTypeError`` with the value and what is allowed; argparse
adds the argument's name, and :class:`Parser` prints the whole as one line
and exits 2. Every validator carries a ``kind`` (``positive_float``,
``mcap_input``, ...) so that a test can walk the parser and try the bad
values of each option's kind: an option without a kind has no checked type.

Output folders are created here, when the command line is read, because
that is what the user asked for; a folder that cannot be created or
written is refused before anything runs.
"""
from __future__ import annotations

import argparse
import ipaddress
import math
import os
import tempfile
from pathlib import Path
from typing import Callable

# The first 8 bytes of every MCAP file (MCAP specification, "Magic").
MCAP_MAGIC = b"\x89MCAP0\r\n"


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line: no usage block, the help named instead."""

    def error(self, message: str) -> None:  # type: ignore[override]
        # a value with a line break or another control character (pasted, or a fuzzer's)
        # must not split the one line: written as its escape
        one = "".join(c if c.isprintable() else repr(c)[1:-1] for c in message)
        from . import command  # the help hint runs as printed, like every hint (issue 20)

        words = self.prog.split(" ", 1)
        hint = " ".join([command(), *words[1:], "--help"]) if words[0] == "midspan" else f"{self.prog} --help"
        self.exit(2, f"{self.prog}: error: {one} (see {hint})\n")


def _kind(name: str) -> Callable[[Callable], Callable]:
    def mark(fn: Callable) -> Callable:
        fn.kind = name  # type: ignore[attr-defined]
        return fn
    return mark


def _bad(value: str, allowed: str) -> argparse.ArgumentTypeError:
    return argparse.ArgumentTypeError(f"{value!r} is not allowed: {allowed}")


def _number(value: str, conv: type, allowed: str, ok=lambda x: True):
    """``value`` as ``conv`` (a finite float or an int) for which ``ok`` holds, or the refusal."""
    try:
        x = conv(value)
    except (TypeError, ValueError):
        raise _bad(value, allowed) from None
    if (conv is float and not math.isfinite(x)) or not ok(x):
        raise _bad(value, allowed)
    return x


@_kind("positive_float")
def positive_float(value: str) -> float:
    return _number(value, float, "a number > 0", lambda x: x > 0)


@_kind("non_negative_float")
def non_negative_float(value: str) -> float:
    return _number(value, float, "a number >= 0", lambda x: x >= 0)


@_kind("int")
def any_int(value: str) -> int:
    return _number(value, int, "a whole number")


@_kind("non_negative_int")
def non_negative_int(value: str) -> int:
    return _number(value, int, "a whole number >= 0", lambda x: x >= 0)


@_kind("positive_int")
def positive_int(value: str) -> int:
    return _number(value, int, "a whole number >= 1", lambda x: x >= 1)


def float_in(lo: float, hi: float, unit: str = "") -> Callable[[str], float]:
    """A number in ``lo..hi`` (``unit`` for the message), for an option with no configuration key."""
    allowed = f"a number in {lo:.12g}..{hi:.12g}{' ' + unit if unit else ''}"

    def check(value: str) -> float:
        return _number(value, float, allowed, lambda x: lo <= x <= hi)

    check.kind = "float_in"  # type: ignore[attr-defined]
    check.lo, check.hi = lo, hi  # type: ignore[attr-defined]
    return check


@_kind("port")
def tcp_port(value: str) -> int:
    return _number(value, int, "a TCP port 0-65535 (0: any free port)", lambda x: 0 <= x <= 65535)


@_kind("ip_address")
def ip_address(value: str) -> str:
    try:
        return str(ipaddress.ip_address(value))
    except ValueError:
        raise _bad(value, "an IPv4 or IPv6 address, e.g. 127.0.0.1") from None


@_kind("ip_network")
def ip_network(value: str) -> str:
    """An address or CIDR network, as ``modbus.allowed_clients`` takes them."""
    try:
        ipaddress.ip_network(value, strict=False)
    except ValueError:
        raise _bad(value, "an IP address or CIDR network, e.g. 10.0.0.5 or 10.0.0.0/24") from None
    return value


@_kind("mqtt_url")
def mqtt_url(value: str) -> str:
    """A broker URL, ``mqtts://HOST[:PORT]`` or ``mqtt://HOST[:PORT]`` (whether plain TCP is allowed is the
    configuration's ``mqtt.allow_plain``, checked with it)."""
    from ..errors import ConfigError
    from ..mqtt.link import parse_url

    try:
        parse_url(value, allow_plain=True, where="--mqtt")
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return value


@_kind("host_port")
def host_port(value: str) -> tuple[str, int]:
    """``HOST:PORT``, HOST an IP address (IPv6 in brackets: ``[::1]:8080``), PORT 0-65535."""
    allowed = "HOST:PORT with an IP address and a TCP port 0-65535, e.g. 127.0.0.1:8080"
    host, sep, port = value.rpartition(":")
    if not sep:
        raise _bad(value, allowed)
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    try:
        host = str(ipaddress.ip_address(host))
        port_n = int(port)
    except ValueError:
        raise _bad(value, allowed) from None
    if not 0 <= port_n <= 65535:
        raise _bad(value, allowed)
    return host, port_n


def _readable_file(value: str, what: str) -> Path:
    p = Path(value)
    if not value:
        raise _bad(value, f"the path of {what}")
    if p.is_dir():
        raise argparse.ArgumentTypeError(f"{value!r} is a folder; expected {what}")
    if not p.exists():
        raise argparse.ArgumentTypeError(f"cannot read {value!r}: no such file (expected {what})")
    try:
        with open(p, "rb"):
            pass
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"cannot read {value!r}: {exc.strerror or exc}") from None
    return p


@_kind("csv_file")
def csv_file(value: str) -> str:
    """An existing, readable file; its content is the CSV reader's to judge (it names the line)."""
    _readable_file(value, "a CSV file")
    return value


@_kind("device")
def device_path(value: str) -> str:
    """An existing device node or file (a serial port such as /dev/ttyUSB0)."""
    p = Path(value)
    if not value or not p.exists():
        raise argparse.ArgumentTypeError(f"no such device {value!r} (expected e.g. /dev/ttyUSB0)")
    if p.is_dir():
        raise argparse.ArgumentTypeError(f"{value!r} is a folder; expected a device such as /dev/ttyUSB0")
    return value


@_kind("toml_file")
def toml_file(value: str) -> str:
    """An existing, non-empty TOML file (its keys are ``config.load``'s to check)."""
    from ..config import TomlError, parse_toml, read_config_bytes

    p = _readable_file(value, "a TOML configuration file")
    if not p.is_file():
        # read here, a pipe would be empty when the command reads it (and 'OK'); a device endless
        raise argparse.ArgumentTypeError(f"{value!r} is not a regular file (a pipe or a device); "
                                         "expected a TOML configuration file")
    try:
        raw = read_config_bytes(str(p))
        if not raw.strip():
            raise argparse.ArgumentTypeError(
                f"{value!r} is empty; expected a TOML configuration (see midspan config example)")
        parse_toml(raw)  # (its keys are config.load's to check)
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"cannot read {value!r}: {exc.strerror or exc}") from None
    except TomlError as exc:
        raise argparse.ArgumentTypeError(f"{value!r}: {exc}") from None
    return value


def _check_mcap(p: Path, value: str) -> None:
    try:
        with open(p, "rb") as fh:
            head = fh.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"cannot read {str(p)!r}: {exc.strerror or exc}") from None
    if not head:
        raise argparse.ArgumentTypeError(f"{str(p)!r} is empty; expected an MCAP recording")
    if head != MCAP_MAGIC:
        raise argparse.ArgumentTypeError(f"{str(p)!r} is not an MCAP recording (it does not start "
                                         f"with the MCAP magic bytes)")


@_kind("mcap_input")
def mcap_input(value: str) -> str:
    """An MCAP recording, or a folder holding at least one (``*.mcap``, each checked)."""
    p = Path(value)
    if not value or not p.exists():
        raise argparse.ArgumentTypeError(f"no such recording {value!r} (expected an MCAP file or a folder of them)")
    if p.is_dir():
        files = sorted(p.glob("*.mcap"))
        if not files:
            raise argparse.ArgumentTypeError(f"folder {value!r} holds no *.mcap recording")
        for f in files:
            _check_mcap(f, value)
        return value
    _check_mcap(p, value)
    return value


def _writable_folder(folder: Path, value: str) -> None:
    """Create ``folder`` (and its parents) and prove a file can be made in it."""
    head = f"{value!r}: " if str(folder) != value else ""
    if folder.exists() and not folder.is_dir():
        raise argparse.ArgumentTypeError(f"{head}{str(folder)!r} is a file; expected a folder to write into")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise argparse.ArgumentTypeError(
            f"{head}cannot create folder {str(folder)!r}: {exc.strerror or exc}") from None
    try:
        # os.access says yes to root on a read-only mount: try a real file
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        raise argparse.ArgumentTypeError(
            f"{head}cannot write into folder {str(folder)!r}: {exc.strerror or exc}") from None


@_kind("output_dir")
def output_dir(value: str) -> str:
    """A folder to write into: created if missing, refused if it cannot be created or written."""
    if not value:
        raise _bad(value, "the path of a folder to write into")
    _writable_folder(Path(value), value)
    return value


@_kind("output_file")
def output_file(value: str) -> str:
    """A file to write: not a folder; its folder created if missing and writable."""
    p = Path(value)
    if not value:
        raise _bad(value, "the path of a file to write")
    if p.is_dir() or value.endswith(os.sep):
        raise argparse.ArgumentTypeError(f"{value!r} is a folder; expected the path of a file to write")
    _writable_folder(p.parent if str(p.parent) else Path("."), value)
    return value


def fault_spec(value: str) -> str:
    """A ``--fault`` switch, checked now (name known, times in order); ``simulate`` parses it again."""
    from ..errors import ConfigError
    from ..sim_rig import parse_faults

    try:
        parse_faults([value])
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return value


fault_spec.kind = "fault"  # type: ignore[attr-defined]


def config_key(name: str) -> Callable[[str], int | float]:
    """A number an option shares with configuration key ``name``: its range and choices are the key's
    (one home for what a unit id or a baud rate may be)."""
    from ..config import KEY_BY_NAME

    key = KEY_BY_NAME[name]
    conv = {"int": int, "float": float}[key.type]

    def check(value: str):
        x = _number(value, conv, key.allowed())
        if ((key.choices is not None and x not in key.choices)
                or (key.min is not None and x < key.min) or (key.max is not None and x > key.max)):
            raise _bad(value, key.allowed())
        return x

    check.kind = "config_key"  # type: ignore[attr-defined]
    check.key = key  # type: ignore[attr-defined]
    check.__name__ = name
    return check


@_kind("input_file")
def input_file(value: str) -> str:
    """An existing, readable, non-empty file (a receiver capture)."""
    p = _readable_file(value, "a file to read")
    if p.stat().st_size == 0:
        raise argparse.ArgumentTypeError(f"{value!r} is empty")
    return value


@_kind("archive_input")
def archive_input(value: str) -> str:
    """Recordings to re-process: an MCAP file, a folder holding some (searched recursively), or an
    fsspec URL (``s3://bucket/prefix``) of a protocol fsspec knows; a URL is listed when the
    command runs (the network is not asked while the command line is read)."""
    if "://" in value and not value.startswith("file://"):
        from fsspec.registry import known_implementations

        protocol = value.split("://", 1)[0]
        if protocol not in known_implementations:
            raise argparse.ArgumentTypeError(f"{value!r}: unknown storage protocol {protocol!r} "
                                             "(expected a folder, a file, or e.g. s3://bucket/prefix)")
        return value
    path = value[len("file://"):] if value.startswith("file://") else value
    p = Path(path)
    if not path or not p.exists():
        raise argparse.ArgumentTypeError(f"no such recording or folder {value!r} "
                                         "(expected an MCAP file, a folder of them, or s3://bucket/prefix)")
    if p.is_dir():
        if next(p.rglob("*.mcap"), None) is None:
            raise argparse.ArgumentTypeError(f"folder {value!r} holds no *.mcap recording (searched recursively)")
        return value
    _check_mcap(p, value)
    return value


_SCHEDULER_PROTOCOLS = ("tcp", "tls", "ws", "wss", "ucx")  # Dask distributed's comm protocols


@_kind("scheduler")
def scheduler_address(value: str) -> str:
    """A Dask scheduler's address: ``tcp://HOST:PORT`` (or ``tls://``, ...), or ``HOST:PORT`` (tcp)."""
    allowed = "a Dask scheduler address such as tcp://10.0.0.5:8786"
    protocol, _, rest = value.rpartition("://")
    if protocol and protocol not in _SCHEDULER_PROTOCOLS:
        raise argparse.ArgumentTypeError(f"{value!r}: unknown protocol {protocol!r} (expected {allowed})")
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise _bad(value, allowed)
    return value if protocol else f"tcp://{value}"


@_kind("options_file")
def options_file(value: str) -> str:
    """A JSON or TOML (``.toml``) file holding one table of storage options (fsspec's names)."""
    from ..fleet.sources import SourceError, storage_options

    _readable_file(value, "a JSON or TOML file of storage options")
    try:
        storage_options(value)
    except SourceError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return value


@_kind("input_dir")
def input_dir(value: str) -> str:
    """An existing folder to read (the tables ``fleet reprocess`` wrote)."""
    p = Path(value)
    if not value or not p.exists():
        raise argparse.ArgumentTypeError(f"no such folder {value!r}")
    if not p.is_dir():
        raise argparse.ArgumentTypeError(f"{value!r} is a file; expected a folder")
    return value


def _same_file(a: str, b: str) -> bool:
    """Whether two paths name one file: the same path once links and ``..`` are resolved, or
    (both existing) the same inode, as a hard link is."""
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def overwrite_clash(outputs: list[tuple[str, str | None]], inputs: list[tuple[str, str | None]]) -> str | None:
    """The refusal when an output (``(option, path)``, path None when not given) names an input's
    file or another output's: the rename that ends each write would put the result over what was
    read (a recording, a campaign's file) or over the other result. None when all are distinct."""
    given_out = [(o, p) for o, p in outputs if p]
    given_in = [(o, p) for o, p in inputs if p]
    for i, (opt, path) in enumerate(given_out):
        for other, other_path in given_in + given_out[:i]:
            if _same_file(path, other_path):
                return (f"{opt} {path!r} would overwrite {other} {other_path!r}: "
                        "write the result to another file")
    return None
