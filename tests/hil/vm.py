"""A small QEMU VM with a real Debian kernel, for the hardware-in-the-loop tests.

This machine's own kernel has no GPIO or I2C subsystem, so the real device
paths (gpiod v2 edge events with kernel timestamps, the smbus2 ioctls on
``/dev/i2c-N``) are exercised in a VM whose kernel has ``gpio-sim`` and
``i2c-stub``. Preparation, once and cached under :data:`CACHE_DIR`:

1. a *private* apt configuration (its own sources list, lists, caches and an
   empty dpkg status under the cache dir; ``APT_CONFIG`` names it, so the
   system's /etc/apt is never read or written) fetches Debian's
   ``linux-image-amd64`` from trixie-backports and the ``linux-*`` packages
   it depends on with ``apt-get download`` - nothing is installed;
2. ``dpkg-deb -x`` unpacks them; the unpacked kernel config must have
   ``CONFIG_GPIO_SIM=m`` (backports moves on: a kernel without it is refused
   with the reason, and the tests skip);
3. the modules the tests need, with their ``depends=`` closure read from each
   module's ``.modinfo``, are decompressed into the cache; the debs and the
   unpacked tree are deleted (they are ~250 MB);
4. an initramfs (newc cpio written here) holds a static busybox, the modules
   and an ``/init`` that loads them (i2c-stub with ``chip_addr=0x1d,0x53``),
   mounts the host's root read-only over 9p and runs the guest command
   chrooted into it, so the project's own Python and venv run in the VM.

:func:`run_vm` boots it under TCG (``-accel tcg,thread=multi -cpu max``;
KVM does not work on these machines), always wrapped in ``timeout``. A second,
writable 9p share (a host directory) carries the guest's command in and its
results out.
"""
from __future__ import annotations

import fcntl
import hashlib
import json
import lzma
import os
import re
import shutil
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path

CACHE_DIR = Path(os.environ.get("MIDSPAN_HIL_CACHE",
                                Path.home() / ".cache" / "midspan" / "hil"))
MIRROR = os.environ.get("MIDSPAN_HIL_MIRROR", "http://deb.debian.org/debian")
SUITE = "trixie-backports"
KEYRING = "/usr/share/keyrings/debian-archive-keyring.gpg"
META_PACKAGE = "linux-image-amd64"
BUSYBOX = "/bin/busybox"  # Debian's busybox-static

# Modules the tests load, in this order, with their parameters, and the config
# symbol that builds each (=m: load the module; =y: built in, nothing to load).
# Dependencies (netfs, 9pnet, ...) are found from the modules themselves.
MODULES: tuple[tuple[str, str, str], ...] = (
    ("configfs", "CONFIG_CONFIGFS_FS", ""),
    ("9pnet_virtio", "CONFIG_NET_9P_VIRTIO", ""),
    ("9p", "CONFIG_9P_FS", ""),
    ("gpio-sim", "CONFIG_GPIO_SIM", ""),
    ("i2c-dev", "CONFIG_I2C_CHARDEV", ""),
    # 0x1d: the ADXL355 (ASEL low); 0x53: the ADXL345 (ALT ADDRESS low).
    ("i2c-stub", "CONFIG_I2C_STUB", "chip_addr=0x1d,0x53"),
)
# The one the issue names: gpio-sim must be a module of this kernel.
MUST_BE_MODULE = "CONFIG_GPIO_SIM"

# loglevel=5: warnings and notices reach the console, so a boot that stalls shows
# where. Under TCG the emulated timers are slow and uneven: no_timer_check skips
# the IO-APIC timer probe, tsc=reliable the clocksource watchdog (QEMU derives
# the TSC from the host clock), mitigations=off the speculation workarounds
# that make every syscall (9p, gpio, i2c ioctls) dearer in emulation.
KERNEL_CMDLINE = ("console=ttyS0 loglevel=5 panic=-1 rdinit=/init edd=off no_timer_check "
                  "tsc=reliable mitigations=off nowatchdog")

# Bump when the initramfs recipe (init script, module list) changes.
RECIPE_VERSION = "1"


class HilUnavailable(RuntimeError):
    """No suitable kernel (or QEMU, or busybox) here: the HIL tests skip with this reason."""


@dataclass(frozen=True)
class VmImage:
    kernel_version: str
    vmlinuz: Path
    initramfs: Path
    prepare_s: float  # wall time spent preparing in this process (0 when cached)
    from_cache: bool


@dataclass(frozen=True)
class VmRun:
    returncode: int  # QEMU's (124: killed by timeout)
    guest_rc: int | None  # the guest command's exit status, None if it never finished
    wall_s: float  # QEMU start to exit
    console: str  # the serial console
    share: Path  # the writable share: the guest's results are here
    # Guest uptime (s since the kernel started) at the init's milestones:
    # "init" (/init runs), "guest command" (modules and mounts done), "done".
    milestones: dict[str, float]
    boots: int = 1  # boots it took (a boot stalled before /init is retried)
    reached_init: bool = True  # the last boot got to /init


# ---------------------------------------------------------------- private apt
def _apt_env(root: Path) -> dict[str, str]:
    """Write the private apt configuration under ``root`` and return an environment naming it."""
    for d in ("etc/apt.conf.d", "etc/sources.list.d", "etc/preferences.d",
              "state/lists/partial", "cache/archives/partial"):
        (root / d).mkdir(parents=True, exist_ok=True)
    status = root / "state" / "status"
    if not status.exists():
        status.write_text("")  # an empty dpkg status: resolve as if nothing were installed
    (root / "sources.list").write_text(
        f"deb [signed-by={KEYRING}] {MIRROR} {SUITE} main\n")
    conf = root / "apt.conf"
    conf.write_text("\n".join([
        # Dir::Etc::main and ::Parts point away from /etc/apt: nothing of the
        # system's configuration is read, and nothing of it is written.
        'Dir::Etc::main "/dev/null";',
        f'Dir::Etc::Parts "{root}/etc/apt.conf.d";',
        f'Dir::Etc::SourceList "{root}/sources.list";',
        f'Dir::Etc::SourceParts "{root}/etc/sources.list.d";',
        'Dir::Etc::Preferences "/dev/null";',
        f'Dir::Etc::PreferencesParts "{root}/etc/preferences.d";',
        f'Dir::State "{root}/state";',
        f'Dir::State::status "{status}";',
        f'Dir::Cache "{root}/cache";',
        'APT::Architecture "amd64";',
        'APT::Architectures { "amd64"; };',
        'Acquire::Languages "none";',
        # Mirrors that serve a dated snapshot have expired Valid-Until fields.
        'Acquire::Check-Valid-Until "false";',
        'Acquire::Retries "2";',
        'Acquire::http::Timeout "20";',
        # Downloads land in our cache dir, which the _apt user cannot write.
        'APT::Sandbox::User "root";',
        'Debug::NoLocking "true";',
        "",
    ]))
    env = dict(os.environ, APT_CONFIG=str(conf), LC_ALL="C", DEBIAN_FRONTEND="noninteractive")
    return env


def _run(cmd: list[str], env=None, cwd=None, timeout=300) -> subprocess.CompletedProcess:
    try:
        return subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise HilUnavailable(f"{' '.join(cmd[:3])} did not finish in {timeout} s (a slow or "
                             f"unreachable Debian mirror?)") from None


def _depends_closure(env: dict[str, str], root_pkg: str) -> list[str]:
    """``root_pkg`` and every ``linux-*`` package it depends on (first alternative
    of each that the private index has); other dependencies (kmod, dracut) are
    not needed to unpack a kernel."""
    seen: list[str] = []
    todo = [root_pkg]
    while todo:
        pkg = todo.pop()
        if pkg in seen:
            continue
        r = _run(["apt-cache", "show", "--no-all-versions", pkg], env=env, timeout=60)
        if r.returncode != 0 or not r.stdout.strip():
            raise HilUnavailable(f"{SUITE} has no package {pkg}: {r.stderr.strip()[:200]}")
        seen.append(pkg)
        m = re.search(r"^Depends: (.*)$", r.stdout, re.M)
        if not m:
            continue
        for clause in m.group(1).split(","):
            # The first alternative is the one apt would pick ("dracut |
            # initramfs-tools | linux-initramfs-tool" is not a kernel part).
            name = clause.split("|")[0].strip().split(" ")[0].split(":")[0]
            if name.startswith("linux-"):
                todo.append(name)
    return seen


def _meta_version(apt_root: Path) -> str | None:
    """The version of the kernel metapackage the private index offers."""
    out = _run(["apt-cache", "show", "--no-all-versions", META_PACKAGE],
               env=_apt_env(apt_root), timeout=60).stdout
    m = re.search(r"^Version: (\S+)", out, re.M)
    return m.group(1) if m else None


def _fetch_kernel(work: Path, refused: Path | None = None) -> tuple[str, Path]:
    """Download and unpack the kernel packages into ``work/root``; return (version, modules dir).

    ``refused`` records a package version already found unsuitable (no
    gpio-sim module): the same version is refused again without downloading."""
    for tool in ("apt-get", "apt-cache", "dpkg-deb"):
        if shutil.which(tool) is None:
            raise HilUnavailable(f"{tool} is not installed: a Debian kernel cannot be fetched here")
    if not Path(KEYRING).exists():
        raise HilUnavailable(f"{KEYRING} is missing (package debian-archive-keyring)")
    env = _apt_env(work / "apt")
    r = _run(["apt-get", "update", "-q"], env=env, timeout=60)
    if r.returncode != 0 or re.search(r"^(W|E): Failed to fetch", r.stdout + r.stderr, re.M):
        raise HilUnavailable(f"apt-get update of {MIRROR} {SUITE} failed (no network to the Debian "
                             f"mirror?): {(r.stderr or r.stdout).strip()[-300:]}")
    pkgs = _depends_closure(env, META_PACKAGE)
    offered = _meta_version(work / "apt")
    if refused is not None and offered and refused.exists():
        seen = json.loads(refused.read_text())
        if seen.get("version") == offered:
            raise HilUnavailable(seen["reason"] + " (checked before; MIDSPAN_HIL_REFRESH=1 checks again)")
    debs = work / "debs"
    debs.mkdir(exist_ok=True)
    r = _run(["apt-get", "download", "-q", *pkgs], env=env, cwd=debs, timeout=180)
    if r.returncode != 0:
        raise HilUnavailable(f"apt-get download {' '.join(pkgs)} failed: {r.stderr.strip()[-300:]}")
    unpacked = work / "root"
    for deb in sorted(debs.glob("*.deb")):
        r = _run(["dpkg-deb", "-x", str(deb), str(unpacked)], timeout=120)
        if r.returncode != 0:
            raise HilUnavailable(f"dpkg-deb -x {deb.name} failed: {r.stderr.strip()[-300:]}")
    dirs = [p for base in ("usr/lib/modules", "lib/modules") for p in (unpacked / base).glob("*")
            if (p / "config").exists() or (p / "kernel").is_dir()]
    if len(dirs) != 1:
        raise HilUnavailable(f"expected one kernel in {', '.join(pkgs)}, found {[d.name for d in dirs]}")
    return dirs[0].name, dirs[0]


# -------------------------------------------------------------- kernel modules
def read_config(path: Path) -> dict[str, str]:
    out = {}
    for line in path.read_text().splitlines():
        if line.startswith("CONFIG_") and "=" in line:
            k, _, v = line.partition("=")
            out[k] = v
    return out


def _modinfo(data: bytes) -> dict[str, str]:
    """The ``key=value`` strings of a module's .modinfo (NUL-separated in the ELF)."""
    info = {}
    for key in (b"depends", b"name"):
        m = re.search(rb"(?:^|\x00)" + key + rb"=([^\x00]*)\x00", data)
        if m:
            info[key.decode()] = m.group(1).decode()
    return info


def _module_index(moddir: Path) -> dict[str, Path]:
    """Module name (with '_' for '-', as the kernel does) -> its file."""
    index = {}
    for p in (moddir / "kernel").rglob("*.ko*"):
        name = p.name.split(".ko")[0].replace("-", "_")
        index[name] = p
    return index


def _load(p: Path) -> bytes:
    raw = p.read_bytes()
    if p.name.endswith(".xz"):
        return lzma.decompress(raw)
    if p.name.endswith(".zst"):
        import zstandard
        return zstandard.ZstdDecompressor().decompressobj().decompress(raw)
    if p.name.endswith(".gz"):
        import gzip
        return gzip.decompress(raw)
    return raw


def collect_modules(moddir: Path, config: dict[str, str], out: Path) -> list[tuple[str, str]]:
    """Decompress the needed modules and their dependencies into ``out``.

    Returns the load order as (file name, parameters): every module after the
    ones it depends on."""
    have = config.get(MUST_BE_MODULE)
    if have != "m":
        raise HilUnavailable(f"the kernel in {moddir.name} has {MUST_BE_MODULE}="
                             f"{have or 'unset'}, the tests need =m (gpio-sim as a module)")
    index = _module_index(moddir)
    out.mkdir(parents=True, exist_ok=True)
    order: list[tuple[str, str]] = []
    done: set[str] = set()

    def add(name: str, params: str, chain: tuple[str, ...]) -> None:
        key = name.replace("-", "_")
        if key in done:
            return
        if key not in index:
            raise HilUnavailable(f"module {name} (needed by {' <- '.join(chain) or 'the tests'}) "
                                 f"is not in {moddir.name}")
        data = _load(index[key])
        for dep in filter(None, _modinfo(data).get("depends", "").split(",")):
            add(dep, "", (name, *chain))
        (out / f"{key}.ko").write_bytes(data)
        done.add(key)
        order.append((f"{key}.ko", params))

    for name, symbol, params in MODULES:
        state = config.get(symbol)
        if state == "y":
            continue  # built in
        if state != "m":
            raise HilUnavailable(f"the kernel in {moddir.name} has {symbol}={state or 'unset'}; "
                                 f"the tests need it (=m or =y)")
        add(name, params, ())
    return order


# ------------------------------------------------------------------ initramfs
INIT_SCRIPT = r"""#!/bin/busybox sh
# midspan HIL guest init: modules, the host's root over 9p, the guest command.
export PATH=/bin
mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev
echo "midspan-hil: init at $(cut -d' ' -f1 /proc/uptime) s"
while read -r mod params; do
  insmod "/lib/modules/$mod" $params || echo "midspan-hil: insmod $mod failed"
done < /modules.order
H=/host
mount -t 9p -o trans=virtio,version=9p2000.L,ro,cache=loose,msize=524288 hostroot $H || echo "midspan-hil: no host root"
mount -t proc proc $H/proc
mount -t sysfs sys $H/sys
mount -t devtmpfs dev $H/dev
mount -t tmpfs tmp $H/tmp
mount -t configfs configfs $H/sys/kernel/config
mkdir -p $H/tmp/hil
mount -t 9p -o trans=virtio,version=9p2000.L share $H/tmp/hil || echo "midspan-hil: no share"
echo "midspan-hil: guest command at $(cut -d' ' -f1 /proc/uptime) s"
chroot $H /bin/sh /tmp/hil/guest.sh > $H/tmp/hil/guest.log 2>&1
echo $? > $H/tmp/hil/guest.rc
echo "midspan-hil: done at $(cut -d' ' -f1 /proc/uptime) s rc $(cat $H/tmp/hil/guest.rc)"
umount $H/tmp/hil
sync
poweroff -f
"""


def _cpio_newc(entries: list[tuple[str, int, bytes, int]]) -> bytes:
    """A newc cpio archive of (path, mode, data, rdev) entries: what the kernel unpacks."""
    out = bytearray()

    def rec(ino: int, name: str, mode: int, data: bytes, rdev: int = 0) -> None:
        nb = name.encode() + b"\x00"
        fields = (ino, mode, 0, 0, 1, 0, len(data), 0, 0, rdev >> 8, rdev & 0xFF, len(nb), 0)
        out.extend(b"070701" + b"".join(b"%08X" % f for f in fields) + nb)
        out.extend(b"\x00" * (-len(out) % 4))
        out.extend(data)
        out.extend(b"\x00" * (-len(out) % 4))

    for ino, (name, mode, data, rdev) in enumerate(entries, start=1):
        rec(ino, name, mode, data, rdev)
    rec(0, "TRAILER!!!", 0, b"")
    return bytes(out)


# The busybox applets /init uses, as symlinks in the archive: `busybox --install`
# at boot makes ~400 of them and costs about a second under TCG.
APPLETS = ("sh", "mount", "umount", "insmod", "mkdir", "cat", "cut", "chroot", "sync", "poweroff")


def build_initramfs(modules: Path, order: list[tuple[str, str]], busybox: Path) -> bytes:
    D, F, X, C, L = 0o040755, 0o100644, 0o100755, 0o020600, 0o120777
    entries = [(d, D, b"", 0) for d in ("bin", "dev", "proc", "sys", "host", "lib", "lib/modules")]
    entries.append(("dev/console", C, b"", (5 << 8) | 1))  # the kernel opens it before /init
    entries.append(("bin/busybox", X, busybox.read_bytes(), 0))
    entries += [(f"bin/{a}", L, b"busybox", 0) for a in APPLETS]
    entries.append(("init", X, INIT_SCRIPT.encode(), 0))
    entries.append(("modules.order", F, "".join(f"{m} {p}\n" for m, p in order).encode(), 0))
    for m, _ in order:
        entries.append((f"lib/modules/{m}", F, (modules / m).read_bytes(), 0))
    return _cpio_newc(entries)


# ------------------------------------------------------------------- prepare
def _recipe_hash() -> str:
    h = hashlib.sha256(RECIPE_VERSION.encode() + INIT_SCRIPT.encode() + repr(MODULES).encode()
                       + repr(APPLETS).encode())
    return h.hexdigest()[:12]


def prepare(cache_dir: Path = CACHE_DIR, refresh: bool | None = None) -> VmImage:
    """The kernel and initramfs, from the cache or freshly fetched and built.

    Raises :class:`HilUnavailable` with the reason when they cannot be had.
    ``refresh`` (default: ``MIDSPAN_HIL_REFRESH=1``) re-fetches the kernel even
    when one is cached (backports moves on)."""
    if refresh is None:
        refresh = os.environ.get("MIDSPAN_HIL_REFRESH") == "1"
    t0 = time.monotonic()
    busybox = Path(BUSYBOX)
    if not busybox.exists():
        raise HilUnavailable(f"{BUSYBOX} is missing (apt-get install busybox-static)")
    with open(busybox, "rb") as f:
        if b"ld-linux" in f.read(4096):  # a PT_INTERP: dynamically linked
            raise HilUnavailable(f"{BUSYBOX} is dynamically linked; the initramfs needs busybox-static")
    cache_dir.mkdir(parents=True, exist_ok=True)
    # Two test runs at once (two engineers, or CI beside a developer) share the cache.
    with open(cache_dir / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        return _prepare_locked(cache_dir, refresh, busybox, t0)


def _prepare_locked(cache_dir: Path, refresh: bool, busybox: Path, t0: float) -> VmImage:
    current = cache_dir / "kernel.json"  # which prepared kernel is current
    kdir = None
    if current.exists() and not refresh:
        meta = json.loads(current.read_text())
        kdir = cache_dir / meta["dir"]
        if not (kdir / "vmlinuz").exists() or not (kdir / "order.json").exists():
            kdir = None
    from_cache = kdir is not None
    if kdir is None:
        work = cache_dir / "work"
        shutil.rmtree(work, ignore_errors=True)
        work.mkdir()
        try:
            refused = cache_dir / "refused.json"
            version, moddir = _fetch_kernel(work, None if refresh else refused)
            config = read_config(moddir / "config")
            kdir = cache_dir / f"kernel-{version}"
            tmp = cache_dir / f".kernel-{version}.tmp"
            shutil.rmtree(tmp, ignore_errors=True)
            tmp.mkdir()
            try:
                order = collect_modules(moddir, config, tmp / "modules")
            except HilUnavailable as e:
                shutil.rmtree(tmp, ignore_errors=True)
                # the package version offered now, so that the next run need not download it again
                offered = _meta_version(work / "apt")
                refused.write_text(json.dumps({"version": offered, "reason": str(e)}))
                raise
            vmlinuz = next((p for p in (moddir / "vmlinuz", work / "root" / "boot" / f"vmlinuz-{version}")
                            if p.exists()), None)
            if vmlinuz is None:
                raise HilUnavailable(f"no vmlinuz for {version} in the unpacked packages")
            shutil.copy(vmlinuz, tmp / "vmlinuz")
            shutil.copy(moddir / "config", tmp / "config")
            (tmp / "order.json").write_text(json.dumps(order))
            shutil.rmtree(kdir, ignore_errors=True)
            tmp.rename(kdir)
            current.write_text(json.dumps({"dir": kdir.name, "version": version}))
        finally:
            shutil.rmtree(work, ignore_errors=True)  # the debs and unpacked tree: ~250 MB
    version = kdir.name.removeprefix("kernel-")
    initramfs = kdir / f"initramfs-{_recipe_hash()}.cpio"
    if not initramfs.exists():
        order = [tuple(x) for x in json.loads((kdir / "order.json").read_text())]
        data = build_initramfs(kdir / "modules", order, busybox)
        part = initramfs.with_suffix(".part")
        part.write_bytes(data)
        part.rename(initramfs)
        for old in kdir.glob("initramfs-*.cpio"):  # earlier recipes
            if old != initramfs:
                old.unlink()
    return VmImage(version, kdir / "vmlinuz", initramfs, time.monotonic() - t0, from_cache)


# ----------------------------------------------------------------------- run
def qemu_binary() -> str:
    q = shutil.which("qemu-system-x86_64")
    if q is None:
        raise HilUnavailable("qemu-system-x86_64 is not installed (apt-get install qemu-system-x86)")
    return q


def run_vm(image: VmImage, guest_script: str, share: Path, *, timeout_s: float = 90.0,
           boot_timeout_s: float = 45.0, boot_attempts: int = 2,
           memory_mb: int = 1024, cpus: int = 2, project: Path | None = None) -> VmRun:
    """Boot the VM; inside, ``guest_script`` runs with ``/bin/sh`` chrooted into the
    host's root (read-only), with ``share`` writable at ``/tmp/hil``.

    A boot that has not reached /init after ``boot_timeout_s`` (seen once, on
    a heavily loaded host: the kernel stalled before printing anything) is
    stopped and started again, up to ``boot_attempts`` boots in all; the
    whole of one boot is bounded by ``timeout_s`` (``timeout`` kills QEMU)."""
    share.mkdir(parents=True, exist_ok=True)
    (share / "guest.sh").write_text(guest_script)
    cmd = ["timeout", "--kill-after=5", str(int(timeout_s)), qemu_binary(),
           "-accel", "tcg,thread=multi", "-cpu", "max", "-smp", str(cpus), "-m", str(memory_mb),
           "-nodefaults", "-no-user-config", "-nographic", "-no-reboot", "-serial", "stdio",
           "-kernel", str(image.vmlinuz), "-initrd", str(image.initramfs),
           "-append", KERNEL_CMDLINE,
           "-virtfs", "local,path=/,mount_tag=hostroot,security_model=none,readonly=on,multidevs=remap",
           "-virtfs", f"local,path={share},mount_tag=share,security_model=none"]
    if project is not None:
        # the checkout may sit under /tmp, which the guest covers with a tmpfs:
        # it is shared on its own too, and the guest script mounts it where it is
        cmd += ["-virtfs", f"local,path={project},mount_tag=project,security_model=none,readonly=on,"
                           "multidevs=remap"]
    consoles = []
    for attempt in range(1, boot_attempts + 1):
        for stale in ("guest.rc", "guest.log", "results.json"):
            (share / stale).unlink(missing_ok=True)
        rc, wall, console, booted = _boot(cmd, timeout_s, boot_timeout_s)
        consoles.append(console if len(consoles) == 0 else
                        f"\n--- boot {attempt} (the one before did not reach /init in "
                        f"{boot_timeout_s:.0f} s) ---\n{console}")
        if booted:
            break
    rc_file = share / "guest.rc"
    guest_rc = int(rc_file.read_text().strip()) if rc_file.exists() and rc_file.read_text().strip() else None
    milestones = {m.group(1): float(m.group(2))
                  for m in re.finditer(r"midspan-hil: (init|guest command|done) at ([\d.]+) s", console)}
    return VmRun(rc, guest_rc, wall, "".join(consoles), share, milestones, attempt, booted)


def _boot(cmd: list[str], timeout_s: float, boot_timeout_s: float) -> tuple[int, float, str, bool]:
    """One QEMU run: (return code, wall s, console, reached /init)."""
    t0 = time.monotonic()
    p = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    chunks: list[bytes] = []
    booted = threading.Event()

    def pump():
        for line in iter(p.stdout.readline, b""):
            chunks.append(line)
            if b"midspan-hil: init at" in line:
                booted.set()

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    if not booted.wait(boot_timeout_s) and p.poll() is None:
        p.terminate()  # our own `timeout`, which passes the signal on to QEMU
    try:
        p.wait(timeout=timeout_s + 15)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
    reader.join(timeout=5)
    return p.returncode, time.monotonic() - t0, b"".join(chunks).decode(errors="replace"), booted.is_set()
