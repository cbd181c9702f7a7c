"""systemd service notification (``sd_notify``) without a dependency.

The unit is ``Type=notify`` with ``WatchdogSec=``: the daemon says READY=1
once its devices are open and recording, then WATCHDOG=1 from its
supervision loop at least every ``watchdog_interval_s()`` (half of
``WatchdogSec``), STATUS= for ``systemctl status``, and STOPPING=1 on SIGTERM.

The protocol is one datagram per message to the AF_UNIX socket named in
``$NOTIFY_SOCKET`` (a leading ``@`` means the abstract namespace). Outside
systemd (no ``$NOTIFY_SOCKET``) every call is a no-op returning False, so the
same code runs under ``midspan simulate`` and in tests.
"""
from __future__ import annotations

import os
import socket
from typing import Mapping


class Notifier:
    """Sends service state to systemd. Cheap to call; never raises on a lost socket."""

    def __init__(self, env: Mapping[str, str] | None = None) -> None:
        env = os.environ if env is None else env
        self._addr = _address(env.get("NOTIFY_SOCKET", ""))
        self._sock: socket.socket | None = None
        self.last_error: str = ""
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        # The watchdog is meant for this process only if WATCHDOG_PID is unset or ours.
        self._watchdog_usec = int(usec) if usec.isdigit() and (not pid or pid == str(os.getpid())) else 0

    @property
    def enabled(self) -> bool:
        return self._addr is not None

    def watchdog_interval_s(self) -> float | None:
        """How often to send WATCHDOG=1 (half of WatchdogSec), or None if no watchdog."""
        return self._watchdog_usec / 2e6 if self._watchdog_usec else None

    def notify(self, *assignments: str) -> bool:
        """Send ``KEY=VALUE`` lines in one datagram; False if not under systemd or it failed."""
        if self._addr is None:
            return False
        for a in assignments:
            if "=" not in a or "\n" in a.split("=", 1)[0]:
                raise ValueError(f"sd_notify: {a!r} is not a KEY=VALUE assignment")
        msg = "\n".join(assignments).encode()
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.sendto(msg, self._addr)
            return True
        except OSError as exc:  # systemd gone or socket full: the daemon carries on
            self.last_error = f"sd_notify to {self._addr!r}: {exc.strerror or exc}"
            return False

    def ready(self, status: str | None = None) -> bool:
        return self.notify("READY=1", *(() if status is None else (f"STATUS={_one_line(status)}",)))

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={_one_line(text)}")

    def stopping(self, status: str | None = None) -> bool:
        return self.notify("STOPPING=1", *(() if status is None else (f"STATUS={_one_line(status)}",)))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> "Notifier":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _address(name: str) -> str | bytes | None:
    if not name:
        return None
    if name.startswith("@"):
        return b"\0" + name[1:].encode()
    if name.startswith("/"):
        return name
    return None  # vsock and other forms: not on a Pi


def _one_line(text: str) -> str:
    return " ".join(str(text).split())
