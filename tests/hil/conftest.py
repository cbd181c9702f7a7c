"""One VM boot per test session: the in-VM checks' results for the HIL tests.

Skips (with the reason) when no kernel with gpio-sim, no QEMU or no busybox
can be had here, or when ``MIDSPAN_HIL=0``. A VM that boots but does not
deliver results is a failure, with the console and the guest's log.
"""
from __future__ import annotations

import json
import os
import shlex
import sys
import sysconfig
from pathlib import Path

import pytest

from . import vm

REPO = Path(__file__).resolve().parents[2]
VM_TIMEOUT_S = float(os.environ.get("MIDSPAN_HIL_TIMEOUT_S", "150"))


def guest_script(results: str = "/tmp/hil/results.json") -> str:
    """The guest's /bin/sh script: the project's own Python and venv, over the 9p root."""
    py = shlex.quote(sys.executable)
    # -S: no site.py, so no .pth files and no editable-install finder (1-3 s
    # under TCG); the venv's site-packages and the repo go on the path instead.
    paths = [str(REPO), sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]
    repo = shlex.quote(str(REPO))
    return "\n".join([
        "set -u",
        # a checkout under /tmp is hidden by the guest's tmpfs: mount its own share there
        f"[ -d {repo}/tests ] || {{ mkdir -p {repo} && mount -t 9p -o "
        f"trans=virtio,version=9p2000.L,ro,cache=loose,msize=524288 project {repo}; }}",
        f"cd {repo}",
        # The host's root is read-only in the VM: no bytecode, HOME in the tmpfs.
        "export PYTHONDONTWRITEBYTECODE=1 HOME=/tmp LC_ALL=C.UTF-8",
        f"export PYTHONPATH={shlex.quote(':'.join(dict.fromkeys(paths)))}",
        f"exec {py} -S -m tests.hil.guest {results}",
        "",
    ])


@pytest.fixture(scope="session")
def hil_image():
    if os.environ.get("MIDSPAN_HIL") == "0":
        pytest.skip("MIDSPAN_HIL=0: hardware-in-the-loop VM tests switched off")
    try:
        vm.qemu_binary()
        return vm.prepare()
    except vm.HilUnavailable as e:
        pytest.skip(f"HIL VM unavailable: {e}")


@pytest.fixture(scope="session")
def hil_run(hil_image, tmp_path_factory):
    share = tmp_path_factory.mktemp("hil-share")
    run = vm.run_vm(hil_image, guest_script(), share, timeout_s=VM_TIMEOUT_S, project=REPO)
    return run


@pytest.fixture(scope="session")
def hil_results(hil_run):
    out = hil_run.share / "results.json"
    if not out.exists():
        log = hil_run.share / "guest.log"
        why = (f"no boot of {hil_run.boots} reached /init" if not hil_run.reached_init else
               "killed by timeout" if hil_run.returncode == 124 else f"guest rc {hil_run.guest_rc}")
        pytest.fail(f"the HIL VM gave no results ({why}; qemu rc {hil_run.returncode}, "
                    f"{hil_run.wall_s:.1f} s)\n--- console ---\n"
                    f"{hil_run.console[-3000:]}\n--- guest.log ---\n"
                    f"{log.read_text()[-3000:] if log.exists() else '(none)'}")
    return json.loads(out.read_text())


@pytest.fixture
def check(hil_results, request):
    """The data of the in-VM check named by the test's ``check_name`` marker argument."""
    name = request.node.get_closest_marker("check").args[0]
    res = hil_results["checks"][name]
    if not res["ok"]:
        pytest.fail(f"in-VM check {name} raised:\n{res['error']}")
    return res["data"]


def pytest_configure(config):
    config.addinivalue_line("markers", "check(name): the in-VM check whose results a HIL test asserts on")
