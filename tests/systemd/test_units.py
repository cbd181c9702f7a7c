"""The systemd unit and the installer: ``systemd-analyze verify`` and
``systemd-analyze security --offline`` on the unit, and install.sh run into a
staging root (users, groups, udev rule, config.txt, enable) twice, plus its
dry run changing nothing."""
from __future__ import annotations

import configparser
import filecmp
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
UNIT = REPO / "systemd" / "midspan.service"
INSTALL = REPO / "systemd" / "install.sh"
RULES = REPO / "systemd" / "99-midspan-gpio.rules"
# Overall exposure from `systemd-analyze security`, in tenths (1.7 today; 10 = "UNSAFE" is
# far away). A change that raises it past this must say why in the unit.
EXPOSURE_THRESHOLD = 20


def _analyze() -> str:
    exe = shutil.which("systemd-analyze")
    if exe is None:
        pytest.skip("systemd-analyze missing: .ci/system-deps installs the Debian package systemd")
    return exe


def _unit() -> dict[str, list[str]]:
    """Key -> values of the [Service] section (keys may repeat)."""
    out: dict[str, list[str]] = {}
    section = None
    for line in UNIT.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("["):
            section = line
            continue
        k, v = line.split("=", 1)
        out.setdefault(f"{section}{k}", []).append(v)
    return out


def _verify_root(tmp_path: Path, unit_text: str, name: str = "midspan.service") -> subprocess.CompletedProcess:
    """Run verify in a root holding the distribution's units, the unit and its ExecStart binary."""
    root = tmp_path / "root"
    if not (root / "usr/lib/systemd/system").exists():
        shutil.copytree("/lib/systemd/system", root / "usr/lib/systemd/system", symlinks=True)
        exe = root / "opt/midspan/bin/midspan"
        exe.parent.mkdir(parents=True)
        exe.write_text("#!/bin/sh\n")
        exe.chmod(0o755)
    (root / "etc/systemd/system").mkdir(parents=True, exist_ok=True)
    (root / "etc/systemd/system" / name).write_text(unit_text)
    return subprocess.run([_analyze(), "verify", "--man=no", f"--root={root}",
                           f"/etc/systemd/system/{name}"], capture_output=True, text=True, timeout=60)


def test_unit_verifies_without_a_single_warning(tmp_path):
    if not Path("/lib/systemd/system/multi-user.target").exists():
        pytest.skip("the systemd package's units are not installed here")
    r = _verify_root(tmp_path, UNIT.read_text())
    assert r.returncode == 0 and r.stderr.strip() == "" and r.stdout.strip() == "", r.stderr
    # the check can fail: verify reports a typo and a bad value (with exit 0), which we catch
    bad = UNIT.read_text().replace("WatchdogSec=10s", "WatchdogSec=ten").replace(
        "Restart=on-failure", "Restrat=on-failure")
    r = _verify_root(tmp_path, bad, "bad.service")
    assert "Failed to parse sec value" in r.stderr and "Unknown key 'Restrat'" in r.stderr


def test_security_exposure_is_below_the_threshold():
    exe = _analyze()
    r = subprocess.run([exe, "security", "--offline=true", f"--threshold={EXPOSURE_THRESHOLD}",
                        str(UNIT)], capture_output=True, text=True, timeout=60)
    m = re.search(r"Overall exposure level for midspan.service: (\d+\.\d+)", r.stdout)
    assert m, r.stdout + r.stderr
    assert r.returncode == 0, f"exposure {m.group(1)} above {EXPOSURE_THRESHOLD / 10}"
    assert float(m.group(1)) * 10 <= EXPOSURE_THRESHOLD
    # the threshold works: a looser unit fails it
    loose = "\n".join(line for line in UNIT.read_text().splitlines()
                      if not line.startswith(("Protect", "Private", "Restrict", "SystemCall",
                                              "CapabilityBoundingSet", "NoNewPrivileges")))
    lp = Path(os.environ.get("TMPDIR", "/tmp")) / f"midspan-loose-{os.getpid()}.service"
    lp.write_text(loose)
    try:
        r2 = subprocess.run([exe, "security", "--offline=true", f"--threshold={EXPOSURE_THRESHOLD}",
                             str(lp)], capture_output=True, text=True, timeout=60)
    finally:
        lp.unlink()
    assert r2.returncode != 0


def test_unit_says_what_the_appliance_needs():
    u = _unit()
    s = "[Service]"
    assert u[f"{s}Type"] == ["notify"] and u[f"{s}NotifyAccess"] == ["main"]
    assert u[f"{s}WatchdogSec"] == ["10s"] and u[f"{s}Restart"] == ["on-failure"]
    assert u[f"{s}User"] == ["midspan"]
    assert u[f"{s}SupplementaryGroups"] == ["i2c dialout gpio"]
    assert u[f"{s}CapabilityBoundingSet"] == ["CAP_NET_BIND_SERVICE"]
    assert u[f"{s}AmbientCapabilities"] == ["CAP_NET_BIND_SERVICE"]
    assert u[f"{s}ProtectSystem"] == ["strict"] and u[f"{s}PrivateTmp"] == ["yes"]
    assert u[f"{s}NoNewPrivileges"] == ["yes"]
    assert "midspan/recordings" in u[f"{s}StateDirectory"][0]
    # SIGTERM must be able to finish within the 5 s the daemon promises
    assert int(u[f"{s}TimeoutStopSec"][0].rstrip("s")) >= 5
    # the recordings folder of the unit is the configuration's default
    from firmware_host import config
    assert config.default()["recorder.out_dir"] == "/var/lib/midspan/recordings"
    assert "/etc/midspan/midspan.toml" in u[f"{s}ExecStart"][0]
    assert u[f"{s}ExecStartPre"][0].endswith("config check /etc/midspan/midspan.toml")


def test_udev_rules_give_the_devices_to_the_groups():
    lines = [x for x in RULES.read_text().splitlines() if x and not x.startswith("#")]
    by_subsystem = {re.search(r'SUBSYSTEM=="([^"]+)"', x).group(1): x for x in lines}
    assert 'GROUP="gpio"' in by_subsystem["gpio"] and 'KERNEL=="gpiochip[0-9]*"' in by_subsystem["gpio"]
    assert 'GROUP="i2c"' in by_subsystem["i2c-dev"]
    assert 'GROUP="dialout"' in by_subsystem["tty"]
    for x in lines:  # each rule: match keys with ==, assignments with =, comma separated
        for part in x.split(", "):
            assert re.fullmatch(r'[A-Z]+(==|=)"[^"]*"', part), part


# ------------------------------------------------------------------ install.sh

@pytest.fixture
def staging(tmp_path):
    if shutil.which("useradd") is None or os.geteuid() != 0:
        pytest.skip("needs root and the shadow tools (useradd --prefix) to install into a staging root")
    root = tmp_path / "stg"
    (root / "etc").mkdir(parents=True)
    for f in ("passwd", "group", "shadow", "gshadow"):
        if Path("/etc", f).exists():
            shutil.copy(Path("/etc", f), root / "etc" / f)
    # a Pi boot partition with I2C explicitly off and a serial console on the UART
    boot = root / "boot" / "firmware"
    boot.mkdir(parents=True)
    (boot / "config.txt").write_text("dtparam=audio=on\ndtparam=i2c_arm=off\n[pi4]\narm_boost=1\n")
    (boot / "cmdline.txt").write_text("console=serial0,115200 console=tty1 root=PARTUUID=1234-02 rootwait\n")
    return root


def _install(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(INSTALL), *args], capture_output=True, text=True, timeout=120)


def _snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() and not p.is_symlink()
                                       else os.readlink(p).encode())
            for p in root.rglob("*") if p.is_file() or p.is_symlink()}


def test_install_dry_run_changes_nothing(staging):
    before = _snapshot(staging)
    r = _install("--root", str(staging), "--skip-python", "--dry-run")
    assert r.returncode == 0, r.stderr
    assert "dry run: nothing is changed" in r.stdout
    assert "would run: useradd --system" in r.stdout and "would run: usermod" in r.stdout
    assert "would append enable_uart=1" in r.stdout
    assert _snapshot(staging) == before


def test_install_into_a_staging_root_and_again(staging):
    r = _install("--root", str(staging), "--skip-python")
    assert r.returncode == 0, r.stdout + r.stderr
    passwd = (staging / "etc/passwd").read_text()
    line = next(x for x in passwd.splitlines() if x.startswith("midspan:"))
    assert line.endswith(":/var/lib/midspan:/usr/sbin/nologin")
    groups = {}
    for g in (staging / "etc/group").read_text().splitlines():
        name, _x, _gid, members = g.split(":")
        groups[name] = set(filter(None, members.split(",")))
    assert {g for g, m in groups.items() if "midspan" in m} == {"i2c", "dialout", "gpio"}
    assert filecmp.cmp(staging / "etc/systemd/system/midspan.service", UNIT, shallow=False)
    assert filecmp.cmp(staging / "etc/udev/rules.d/99-midspan-gpio.rules", RULES, shallow=False)
    assert (staging / "etc/modules-load.d/midspan.conf").read_text().splitlines()[-1] == "i2c-dev"
    cfg = staging / "etc/midspan/midspan.toml"
    assert filecmp.cmp(cfg, REPO / "examples/midspan.toml", shallow=False)
    assert oct(cfg.stat().st_mode & 0o777) == "0o640"
    wants = staging / "etc/systemd/system/multi-user.target.wants/midspan.service"
    assert wants.is_symlink()
    boot = (staging / "boot/firmware/config.txt").read_text()
    assert "dtparam=i2c_arm=on" in boot and "i2c_arm=off" not in boot and "enable_uart=1" in boot
    assert "dtparam=audio=on" in boot  # the rest of the file is kept
    assert "dtparam=i2c_arm_baudrate=400000" in boot  # the bus clock accel.i2c_clock_hz assumes
    assert (staging / "boot/firmware/cmdline.txt").read_text() == \
        "console=tty1 root=PARTUUID=1234-02 rootwait\n"
    # an edited configuration survives a re-install, and a second run changes nothing
    cfg.write_text(cfg.read_text().replace('part = "adxl355"', 'part = "adxl345"'))
    before = _snapshot(staging)
    r2 = _install("--root", str(staging), "--skip-python")
    assert r2.returncode == 0, r2.stderr
    assert "nothing to do, everything already in place" in r2.stdout
    assert _snapshot(staging) == before


def test_install_refuses_bad_options():
    r = _install("--frobnicate")
    assert r.returncode == 2 and "unknown option --frobnicate" in r.stderr
    r = _install("--root", "/nonexistent/dir", "--dry-run")
    assert r.returncode == 2 and "is not a directory" in r.stderr
    h = _install("--help")
    assert h.returncode == 0 and "--dry-run" in h.stdout


def test_install_script_passes_shellcheck():
    sc = shutil.which("shellcheck")
    if sc is None:
        pytest.skip("shellcheck not installed (Debian package shellcheck)")
    r = subprocess.run([sc, "-S", "warning", str(INSTALL)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout


def test_config_txt_parses_as_ini_after_install(staging):
    # a sanity check that the edits left one key per line (config.txt is INI-like with [filters])
    _install("--root", str(staging), "--skip-python")
    cp = configparser.ConfigParser(strict=False, allow_no_value=True, delimiters=("=",))
    # the file starts in an implicit [all]
    cp.read_string("[all]\n" + (staging / "boot/firmware/config.txt").read_text())
    assert cp.get("all", "enable_uart") == "1"  # not under [pi4]: applies to every model
    assert not cp.has_option("pi4", "enable_uart")


def test_install_keeps_an_i2c_clock_set_by_hand(staging):
    cfg = staging / "boot/firmware/config.txt"
    cfg.write_text(cfg.read_text() + "dtparam=i2c_arm_baudrate=1000000\n")  # for 4 kHz
    r = _install("--root", str(staging), "--skip-python")
    assert r.returncode == 0, r.stdout + r.stderr
    boot = cfg.read_text()
    assert "dtparam=i2c_arm_baudrate=1000000" in boot and "i2c_arm_baudrate=400000" not in boot
