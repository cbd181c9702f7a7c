"""The VM harness's own parts, on the host: the initramfs archive, module
dependency order, the kernel-config gate, the private apt configuration and
the skip reason when the mirror cannot be reached."""
from __future__ import annotations

import json
import lzma
import os
import shutil
import subprocess

import pytest

from tests.hil import vm


def _fake_module(moddir, rel, name, depends=""):
    p = moddir / "kernel" / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    body = b"\x7fELF...." + b"\x00license=GPL\x00depends=" + depends.encode() + b"\x00name=" + name.encode() + b"\x00"
    p.write_bytes(lzma.compress(body))


@pytest.fixture
def fake_kernel(tmp_path):
    moddir = tmp_path / "7.9.9-test"
    _fake_module(moddir, "fs/configfs/configfs.ko.xz", "configfs")
    _fake_module(moddir, "fs/netfs/netfs.ko.xz", "netfs")
    _fake_module(moddir, "net/9p/9pnet.ko.xz", "9pnet")
    _fake_module(moddir, "net/9p/9pnet_virtio.ko.xz", "9pnet_virtio", "9pnet")
    _fake_module(moddir, "fs/9p/9p.ko.xz", "9p", "netfs,9pnet")
    _fake_module(moddir, "drivers/gpio/gpio-sim.ko.xz", "gpio_sim", "configfs")
    _fake_module(moddir, "drivers/i2c/i2c-dev.ko.xz", "i2c_dev")
    _fake_module(moddir, "drivers/i2c/i2c-stub.ko.xz", "i2c_stub")
    config = {sym: "m" for _, sym, _ in vm.MODULES}
    return moddir, config


def test_modules_come_after_their_dependencies(fake_kernel, tmp_path):
    moddir, config = fake_kernel
    order = vm.collect_modules(moddir, config, tmp_path / "out")
    names = [m for m, _ in order]
    assert names.index("9pnet.ko") < names.index("9pnet_virtio.ko") < names.index("9p.ko")
    assert names.index("netfs.ko") < names.index("9p.ko")
    assert names.index("configfs.ko") < names.index("gpio_sim.ko")
    assert len(names) == len(set(names)) == 8
    assert dict(order)["i2c_stub.ko"] == "chip_addr=0x1d,0x53"
    assert (tmp_path / "out" / "9p.ko").read_bytes().startswith(b"\x7fELF")  # decompressed


def test_builtin_subsystems_are_not_loaded(fake_kernel, tmp_path):
    moddir, config = fake_kernel
    config["CONFIG_CONFIGFS_FS"] = "y"
    shutil.rmtree(moddir / "kernel" / "fs" / "configfs")
    # gpio-sim still names configfs in depends= only when it is a module; drop it here
    _fake_module(moddir, "drivers/gpio/gpio-sim.ko.xz", "gpio_sim")
    names = [m for m, _ in vm.collect_modules(moddir, config, tmp_path / "out")]
    assert "configfs.ko" not in names and "gpio_sim.ko" in names


@pytest.mark.parametrize("value", [None, "y", "n"])
def test_kernel_without_gpio_sim_module_is_refused_with_the_reason(fake_kernel, tmp_path, value):
    moddir, config = fake_kernel
    if value is None:
        del config["CONFIG_GPIO_SIM"]
    else:
        config["CONFIG_GPIO_SIM"] = value
    with pytest.raises(vm.HilUnavailable, match=f"CONFIG_GPIO_SIM={value or 'unset'}, the tests need =m"):
        vm.collect_modules(moddir, config, tmp_path / "out")


def test_missing_module_names_who_needs_it(fake_kernel, tmp_path):
    moddir, config = fake_kernel
    (moddir / "kernel" / "fs" / "netfs" / "netfs.ko.xz").unlink()
    with pytest.raises(vm.HilUnavailable, match=r"module netfs \(needed by 9p\) is not in 7.9.9-test"):
        vm.collect_modules(moddir, config, tmp_path / "out")


def test_read_config_keeps_values_and_skips_comments(tmp_path):
    p = tmp_path / "config"
    p.write_text("# CONFIG_FOO is not set\nCONFIG_GPIO_SIM=m\nCONFIG_HZ=250\nCONFIG_S=\"a=b\"\n")
    assert vm.read_config(p) == {"CONFIG_GPIO_SIM": "m", "CONFIG_HZ": "250", "CONFIG_S": '"a=b"'}


@pytest.mark.skipif(not shutil.which("busybox") and not shutil.which("cpio"), reason="no cpio to read the archive")
def test_initramfs_is_a_newc_archive_the_standard_tools_read(tmp_path):
    mods = tmp_path / "mods"
    mods.mkdir()
    (mods / "a.ko").write_bytes(b"\x7fELF-a" * 3)
    bb = tmp_path / "busybox"
    bb.write_bytes(b"\x7fELF-busybox-static")
    archive = vm.build_initramfs(mods, [("a.ko", "x=1")], bb)
    out = tmp_path / "x"
    out.mkdir()
    cpio = ["cpio"] if shutil.which("cpio") else ["busybox", "cpio"]
    subprocess.run([*cpio, "-i", "-d"], input=archive, cwd=out, check=True, capture_output=True)
    assert (out / "init").read_text() == vm.INIT_SCRIPT
    assert (out / "init").stat().st_mode & 0o111
    assert (out / "modules.order").read_text() == "a.ko x=1\n"
    assert (out / "lib/modules/a.ko").read_bytes() == b"\x7fELF-a" * 3
    assert (out / "bin/busybox").read_bytes() == bb.read_bytes()
    for applet in vm.APPLETS:
        assert os.readlink(out / "bin" / applet) == "busybox"
    listing = subprocess.run([*cpio, "-t"], input=archive, check=True, capture_output=True).stdout.decode()
    assert "dev/console" in listing.split()


@pytest.mark.skipif(not shutil.which("apt-config"), reason="apt is not installed")
def test_private_apt_configuration_reads_nothing_of_the_systems(tmp_path):
    env = vm._apt_env(tmp_path / "apt")
    dump = subprocess.run(["apt-config", "dump"], env=env, capture_output=True, text=True, check=True).stdout
    # apt-config prints some keys in lower case (Dir::Etc::sourcelist)
    conf = {k.lower(): v for k, v in (line.rstrip(";").split(" ", 1) for line in dump.splitlines()
                                       if " " in line)}
    root = str(tmp_path / "apt")
    for key in ("Dir::Etc::SourceList", "Dir::Etc::SourceParts", "Dir::Etc::Parts",
                "Dir::Etc::PreferencesParts", "Dir::State", "Dir::State::status", "Dir::Cache"):
        assert conf[key.lower()].strip('"').startswith(root), (key, conf[key.lower()])
    assert conf["dir::etc::main"] == '"/dev/null"'
    assert f"{vm.SUITE} main" in (tmp_path / "apt" / "sources.list").read_text()


@pytest.mark.skipif(not shutil.which("apt-get"), reason="apt is not installed")
def test_unreachable_mirror_is_a_skip_reason_not_an_error(tmp_path, monkeypatch):
    # port 9 (discard) on loopback: connection refused at once, no traffic leaves the machine
    monkeypatch.setattr(vm, "MIRROR", "http://127.0.0.1:9/debian")
    with pytest.raises(vm.HilUnavailable, match="apt-get update of http://127.0.0.1:9/debian "
                                                "trixie-backports failed"):
        vm.prepare(tmp_path / "cache")
    assert not (tmp_path / "cache" / "work").exists()  # nothing half-made left behind
    assert not (tmp_path / "cache" / "kernel.json").exists()


def test_cached_kernel_needs_no_network(tmp_path, monkeypatch):
    """A prepared kernel in the cache is used as it is; the initramfs is rebuilt
    from the cached modules when the recipe changes."""
    if not vm.Path(vm.BUSYBOX).exists():
        pytest.skip(f"{vm.BUSYBOX} missing")
    kdir = tmp_path / "kernel-7.9.9-test"
    (kdir / "modules").mkdir(parents=True)
    (kdir / "vmlinuz").write_bytes(b"kernel")
    (kdir / "modules" / "a.ko").write_bytes(b"\x7fELF")
    (kdir / "order.json").write_text(json.dumps([["a.ko", ""]]))
    (tmp_path / "kernel.json").write_text(json.dumps({"dir": kdir.name, "version": "7.9.9-test"}))
    monkeypatch.setattr(vm, "MIRROR", "http://127.0.0.1:9/debian")  # would fail if used
    img = vm.prepare(tmp_path)
    assert img.from_cache and img.kernel_version == "7.9.9-test"
    assert img.initramfs.exists() and img.initramfs.parent == kdir
