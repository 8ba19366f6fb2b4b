"""Run the vcan-marked tests in a throwaway Linux VM (for hosts whose kernel has no SocketCAN).

    python tools/vcan_vm.py [--install] [--timeout 300] [-- PYTEST_ARGS...]

The guest is Debian's stock kernel (``linux-image-amd64``, which ships ``vcan.ko`` and
``can-raw.ko``) booted by qemu's ``microvm`` machine under software emulation. It sees this
machine's root filesystem read-only over 9p under a RAM overlay (writes stay in the guest),
so it runs the host's Python, virtual environment and can-utils. A small initramfs (static
busybox and the kernel modules) loads 9p, overlayfs and CAN, mounts the host root and hands
over to ``tools/vcan_vm_guest.sh``, which creates ``vcan0`` and runs ``pytest -m vcan``. The
guest's exit code comes back through a writable 9p share; the VM has no network device.

Python runs many times slower under emulation, so numba kernels are compiled here first
(for a generic x86-64 CPU, so the guest can load them from the cache in ``.vm/``).

``--install`` installs the Debian packages it needs (qemu-system-x86, busybox-static,
can-utils) with apt-get. Exit code: the guest's pytest exit code, or 3 when the VM could
not be prepared or did not finish in time.
"""

import argparse
import hashlib
import lzma
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WORK = ROOT / ".vm"
PACKAGES = {"qemu-system-x86_64": "qemu-system-x86", "busybox": "busybox-static",
            "cansend": "can-utils", "ip": "iproute2"}
# Loaded in this order (each after the modules it depends on).
MODULES = [
    "drivers/virtio/virtio.ko", "drivers/virtio/virtio_ring.ko",
    "drivers/virtio/virtio_mmio.ko", "fs/netfs/netfs.ko", "fs/fscache/fscache.ko",
    "net/9p/9pnet.ko", "net/9p/9pnet_virtio.ko", "fs/9p/9p.ko", "net/can/can.ko",
    "net/can/can-raw.ko", "drivers/net/can/dev/can-dev.ko", "drivers/net/can/vcan.ko",
    "fs/overlayfs/overlay.ko",
]
GUEST_SCRIPT = ROOT / "tools" / "vcan_vm_guest.sh"
WARM_CONFIG = ROOT / "configs" / "plant1_slow_scan.toml"  # the vcan tests' plant
P9 = "trans=virtio,version=9p2000.L,msize=262144"

INIT = """#!/bin/busybox sh
/bin/busybox --install -s /bin
mount -t proc proc /proc
for m in {modules}; do insmod /modules/$m || echo "vcan-vm: insmod $m failed"; done
mount -t 9p -o ro,cache=loose,{p9} hostroot /lower || {{ echo "vcan-vm: no root"; poweroff -f; }}
mount -t tmpfs -o size=2g rw /rw
mkdir -p /rw/upper /rw/work
mount -t overlay -o lowerdir=/lower,upperdir=/rw/upper,workdir=/rw/work root /newroot
mkdir -p /newroot/vcan-out
mount -t 9p -o {p9} out /newroot/vcan-out
mount -t proc proc /newroot/proc
mount -t sysfs sys /newroot/sys
mount -t devtmpfs dev /newroot/dev
exec switch_root /newroot /bin/sh /vcan-out/job.sh
"""


class VmError(Exception):
    """The VM could not be prepared or run."""


def _run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, check=True, text=True, **kw)


def ensure_packages(install: bool) -> None:
    missing = sorted({pkg for exe, pkg in PACKAGES.items() if shutil.which(exe) is None})
    if not missing:
        return
    if not install:
        raise VmError(f"missing Debian packages {' '.join(missing)} (rerun with --install)")
    sudo = [] if os.geteuid() == 0 else ["sudo"]
    apt = [*sudo, "apt-get", "install", "-y", "-q", "--no-install-recommends", *missing]
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    try:
        _run(apt, stdout=subprocess.DEVNULL, env=env)
    except subprocess.CalledProcessError:  # stale package lists on a fresh machine
        _run([*sudo, "apt-get", "update", "-q"], stdout=subprocess.DEVNULL, env=env)
        _run(apt, stdout=subprocess.DEVNULL, env=env)


def kernel_package() -> str:
    """Name of the versioned Debian kernel package behind linux-image-amd64."""
    out = _run(["apt-cache", "depends", "linux-image-amd64"], capture_output=True).stdout
    for line in out.splitlines():
        name = line.split(":", 1)[-1].strip()
        if line.strip().startswith("Depends:") and name.startswith("linux-image-"):
            return name
    raise VmError("apt-cache knows no linux-image-amd64 (is Debian's archive configured?)")


def unpack_kernel(work: Path) -> tuple[Path, Path]:
    """(vmlinux, modules folder) of Debian's kernel, downloaded and unpacked once into work."""
    pkg = kernel_package()
    tree = work / pkg
    vmlinux = work / f"{pkg}.vmlinux"
    if not vmlinux.exists():
        work.mkdir(parents=True, exist_ok=True)
        for old in work.glob(f"{pkg}_*.deb"):
            old.unlink()
        _run(["apt-get", "download", "-q", pkg], cwd=work, stdout=subprocess.DEVNULL,
             stderr=subprocess.DEVNULL)
        deb = next(work.glob(f"{pkg}_*.deb"))
        shutil.rmtree(tree, ignore_errors=True)
        _run(["dpkg-deb", "-x", str(deb), str(tree)])
        deb.unlink()
        vmlinuz = next((tree / "boot").glob("vmlinuz-*"))
        vmlinux.write_bytes(decompress_bzimage(vmlinuz.read_bytes()))
    modules = next((tree / "lib" / "modules").iterdir()) / "kernel"
    return vmlinux, modules


def decompress_bzimage(image: bytes) -> bytes:
    """The ELF vmlinux inside an xz-compressed bzImage (microvm boots the ELF directly)."""
    start = image.find(b"\xfd7zXZ\x00")
    if start < 0:
        raise VmError("the kernel image is not xz-compressed")
    elf = lzma.LZMADecompressor().decompress(image[start:])
    if elf[:4] != b"\x7fELF":
        raise VmError("the kernel image does not hold an ELF vmlinux")
    return elf


def _cpio_entry(name: str, mode: int, data: bytes = b"") -> bytes:
    """One entry of a cpio archive in the kernel's 'newc' format."""
    fields = [0, mode, 0, 0, 1, 0, len(data), 0, 0, 0, 0, len(name) + 1, 0]
    head = b"070701" + b"".join(b"%08X" % f for f in fields) + name.encode() + b"\0"
    head += b"\0" * (-len(head) % 4)
    return head + data + b"\0" * (-len(data) % 4)


def build_initramfs(modules: Path, path: Path) -> None:
    """An initramfs with static busybox, the 9p and CAN modules and INIT as /init."""
    names = [Path(m).name for m in MODULES]
    init = INIT.format(modules=" ".join(names), p9=P9)
    parts = [_cpio_entry(d, 0o40755) for d in ("bin", "proc", "lower", "rw", "newroot",
                                                "modules")]
    parts.append(_cpio_entry("bin/busybox", 0o100755, Path("/bin/busybox").read_bytes()))
    parts.append(_cpio_entry("init", 0o100755, init.encode()))
    for rel, name in zip(MODULES, names, strict=True):
        parts.append(_cpio_entry(f"modules/{name}", 0o100644, (modules / rel).read_bytes()))
    parts.append(_cpio_entry("TRAILER!!!", 0))
    path.write_bytes(b"".join(parts))


def warm_numba_cache(cache: Path) -> None:
    """Compile the kernels the vcan tests use, for a generic CPU, into cache (once per
    version of the sources)."""
    if cache.exists():
        return
    partial = cache.with_suffix(".partial")
    shutil.rmtree(partial, ignore_errors=True)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(partial), NUMBA_CPU_NAME="generic")
    exe = Path(sys.executable).parent / "autotune"
    with tempfile.TemporaryDirectory() as tmp:
        _run([str(exe), "run", str(WARM_CONFIG), "--json", f"{tmp}/r.json"], env=env,
             stdout=subprocess.DEVNULL)
        _run([str(exe), "can", str(WARM_CONFIG), "--interface", "virtual", "--channel",
              "warm", "--emulate", "--json", f"{tmp}/c.json"], env=env,
             stdout=subprocess.DEVNULL)
    partial.rename(cache)


def source_hash() -> str:
    h = hashlib.sha256()
    for pkg in ("autotuner", "plant_sim", "scan_cycle"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


def host_khz() -> int:
    """The host's CPU clock in kHz (the guest's tsc_early_khz; without it boots can hang)."""
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("cpu MHz"):
            return int(float(line.split(":")[1]) * 1000)
    return 2_000_000


def qemu_command(vmlinux: Path, initrd: Path, out: Path) -> list[str]:
    append = f"console=ttyS0 quiet loglevel=3 panic=-1 tsc_early_khz={host_khz()}"
    return [
        "qemu-system-x86_64", "-M", "microvm,rtc=on", "-cpu", "max", "-smp", "1",
        "-m", "3G", "-nographic", "-no-reboot", "-nodefaults", "-serial", "stdio",
        "-kernel", str(vmlinux), "-initrd", str(initrd), "-append", append,
        "-fsdev", "local,id=root,path=/,security_model=none,readonly=on,multidevs=remap",
        "-device", "virtio-9p-device,fsdev=root,mount_tag=hostroot",
        "-fsdev", f"local,id=out,path={out},security_model=none",
        "-device", "virtio-9p-device,fsdev=out,mount_tag=out",
    ]


def write_job(out: Path, cache: Path, pytest_args: list[str]) -> None:
    """The guest's job: run the guest script with this checkout's Python and cache."""
    args = " ".join(f"'{a}'" for a in pytest_args)
    (out / "job.sh").write_text(
        f"exec /bin/sh '{GUEST_SCRIPT}' '{ROOT}' '{sys.executable}' '{cache}' {args}\n"
    )


def run_vm(timeout: float, pytest_args: list[str], install: bool) -> int:
    ensure_packages(install)
    vmlinux, modules = unpack_kernel(WORK)
    initrd = WORK / "initramfs.cpio"
    build_initramfs(modules, initrd)
    with tempfile.TemporaryDirectory(prefix="vcan-vm-") as tmp:
        out, cache = Path(tmp) / "out", WORK / f"numba-{source_hash()}"
        out.mkdir()
        print("vcan-vm: compiling kernels for the guest", flush=True)
        warm_numba_cache(cache)
        write_job(out, cache, pytest_args)
        print("vcan-vm: booting the guest", flush=True)
        try:
            subprocess.run(qemu_command(vmlinux, initrd, out), timeout=timeout,
                           stdin=subprocess.DEVNULL, check=False)
        except subprocess.TimeoutExpired:
            print(f"vcan-vm: the guest did not finish in {timeout:.0f} s", file=sys.stderr)
            return 3
        rc = out / "rc"
        if not rc.exists():
            print("vcan-vm: the guest stopped without a result", file=sys.stderr)
            return 3
        return int(rc.read_text().strip() or 3)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--install", action="store_true", help="apt-get the Debian packages needed")
    p.add_argument("--timeout", type=float, default=900.0,
                   help="seconds for the guest (emulated, no KVM: 100-300 s on 2 cores)")
    p.add_argument("pytest_args", nargs="*", help="extra pytest arguments (after --)")
    a = p.parse_args(argv)
    try:
        return run_vm(a.timeout, a.pytest_args, a.install)
    except (VmError, subprocess.CalledProcessError, OSError, StopIteration) as e:
        print(f"vcan-vm: {e}", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
