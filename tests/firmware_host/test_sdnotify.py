"""sd_notify over a real unix datagram socket, checked against systemd's own
``systemd-notify`` where it is installed."""
from __future__ import annotations

import os
import shutil
import socket
import subprocess
import uuid

import pytest

from firmware_host.sdnotify import Notifier


@pytest.fixture
def listener(tmp_path):
    path = str(tmp_path / "notify.sock")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.settimeout(5)
    yield path, s
    s.close()


def test_ready_watchdog_status_stopping(listener):
    path, s = listener
    n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "10000000"})
    assert n.enabled and n.watchdog_interval_s() == 5.0
    assert n.ready("recording to /var/lib/midspan/recordings")
    assert s.recv(4096) == b"READY=1\nSTATUS=recording to /var/lib/midspan/recordings"
    assert n.watchdog()
    assert s.recv(4096) == b"WATCHDOG=1"
    assert n.status("accel ok\ngnss degraded: no fix")  # one line: systemctl shows one STATUS
    assert s.recv(4096) == b"STATUS=accel ok gnss degraded: no fix"
    assert n.stopping()
    assert s.recv(4096) == b"STOPPING=1"
    with pytest.raises(ValueError, match="not a KEY=VALUE"):
        n.notify("READY")
    n.close()
    n.close()


def test_abstract_namespace_socket():
    name = f"midspan-test-{uuid.uuid4().hex}"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(b"\0" + name.encode())
    s.settimeout(5)
    try:
        with Notifier({"NOTIFY_SOCKET": "@" + name}) as n:
            assert n.ready()
        assert s.recv(4096) == b"READY=1"
    finally:
        s.close()


def test_outside_systemd_everything_is_a_no_op():
    n = Notifier({})
    assert not n.enabled and n.watchdog_interval_s() is None
    assert n.ready() is False and n.watchdog() is False


def test_watchdog_meant_for_another_process_is_ignored(listener):
    path, _ = listener
    n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "4000000", "WATCHDOG_PID": str(os.getpid() + 1)})
    assert n.watchdog_interval_s() is None
    assert Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "4000000",
                     "WATCHDOG_PID": str(os.getpid())}).watchdog_interval_s() == 2.0


def test_a_vanished_socket_does_not_raise(tmp_path):
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "gone.sock")})
    assert n.watchdog() is False
    assert "gone.sock" in n.last_error and "No such file" in n.last_error


def test_same_datagram_as_systemd_notify(listener):
    exe = shutil.which("systemd-notify")
    if exe is None:
        pytest.skip("systemd-notify not installed (Debian package systemd)")
    path, s = listener
    env = {**os.environ, "NOTIFY_SOCKET": path}
    r = subprocess.run([exe, "--no-block", "--ready", "--status=recording"], env=env, capture_output=True, timeout=10)
    assert r.returncode == 0, r.stderr
    theirs = set(s.recv(4096).split(b"\n"))
    Notifier({"NOTIFY_SOCKET": path}).ready("recording")
    ours = set(s.recv(4096).split(b"\n"))
    # systemd-notify adds MAINPID= (it is not the main process); the rest is the same
    assert ours == {x for x in theirs if not x.startswith(b"MAINPID=")}
