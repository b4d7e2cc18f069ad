"""The Debian 13 root the checks run Blender in: built once with debootstrap, mounted and entered with chroot."""
from __future__ import annotations

import contextlib
import glob
import json
import os
import re
import shutil
import subprocess
import time
from pathlib import Path
from urllib.parse import urlparse

CHECKOUT = Path(__file__).resolve().parents[2]
ROOT_ENV = "STONE_WEATHERING_DEBIAN13_ROOT"
DEFAULT_ROOT = Path.home() / ".cache" / "stone_weathering" / "debian13-root"
SUITE = "trixie"
# Debian's blender depends on neither numpy (every Blender build from blender.org bundles it, and the
# extension relies on that) nor Mesa's GL drivers; without fonts the screenshots' text is unreadable.
PACKAGES = ["blender", "python3-numpy", "xvfb", "xdotool", "imagemagick", "libgl1-mesa-dri",
            "fonts-dejavu-core"]
STAMP = ".stone-weathering-root-complete"
# Where the checkout and the run's scratch space appear inside the root.
IN_CHECKOUT = "/mnt/checkout"
IN_WORK = "/mnt/work"


def log(msg: str) -> None:
    print(f"[real_blender {time.strftime('%H:%M:%S')}] {msg}", flush=True)


# ----------------------------------------------------------------------------------------------
# The Debian root

def debian_mirror() -> str:
    """The Debian archive this machine's apt already uses (never hard-coded: it differs per site)."""
    candidates: list[str] = []
    files = sorted(glob.glob("/etc/apt/sources.list.d/*.sources"))
    for path in files:
        for stanza in re.split(r"\n\s*\n", Path(path).read_text(encoding="utf-8", errors="replace")):
            fields = {}
            for line in stanza.splitlines():
                if line.startswith("#") or ":" not in line:
                    continue
                key, _, value = line.partition(":")
                fields[key.strip().lower()] = value.strip()
            if "deb" not in fields.get("types", "").split():
                continue
            candidates.extend(fields.get("uris", "").split())
    one_line = sorted(glob.glob("/etc/apt/sources.list.d/*.list")) + ["/etc/apt/sources.list"]
    for path in one_line:
        if not os.path.isfile(path):
            continue
        for line in Path(path).read_text(encoding="utf-8", errors="replace").splitlines():
            m = re.match(r"\s*deb\s+(?:\[[^]]*\]\s+)?(\S+)", line)
            if m:
                candidates.append(m.group(1))
    # The main archive is the URI whose path ends in /debian (not debian-security, not vendor repos).
    for uri in candidates:
        if urlparse(uri).path.rstrip("/").endswith("/debian"):
            return uri
    raise SystemExit("real_blender: no Debian archive (a URI ending in /debian) in /etc/apt sources")


def run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, check=True, **kw)


def ensure_host_tool(tool: str, package: str) -> None:
    if shutil.which(tool):
        return
    log(f"installing {package} on the host")
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    run(["apt-get", "update", "-q"], env=env, stdout=subprocess.DEVNULL)
    run(["apt-get", "install", "-y", "-q", package], env=env, stdout=subprocess.DEVNULL)


def mounts_under(root: Path) -> list[str]:
    prefix = str(root.resolve())
    found = []
    with open("/proc/self/mounts", encoding="utf-8") as f:
        for line in f:
            target = line.split()[1].encode().decode("unicode_escape")
            if target == prefix or target.startswith(prefix + "/"):
                found.append(target)
    return found


def unmount_all(root: Path) -> None:
    # Deepest first; lazy as a last resort so a busy mount never keeps the host's /dev inside a
    # directory we are about to delete.
    for target in sorted(mounts_under(root), key=len, reverse=True):
        if subprocess.run(["umount", target], stderr=subprocess.DEVNULL).returncode != 0:
            subprocess.run(["umount", "-l", target], stderr=subprocess.DEVNULL)
    left = mounts_under(root)
    if left:
        raise SystemExit(f"real_blender: could not unmount {left}")


@contextlib.contextmanager
def chroot_mounts(root: Path, binds: dict[str, Path] | None = None):
    """/proc, /sys, /dev (+pts, shm) and extra bind mounts for the chroot; all undone on exit."""
    try:
        for sub, cmd in (
            ("proc", ["mount", "-t", "proc", "proc"]),
            ("sys", ["mount", "-t", "sysfs", "sysfs"]),
            ("dev", ["mount", "--bind", "/dev"]),
            ("dev/pts", ["mount", "--bind", "/dev/pts"]),
            ("dev/shm", ["mount", "-t", "tmpfs", "-o", "mode=1777", "shm"]),
        ):
            target = root / sub
            target.mkdir(parents=True, exist_ok=True)
            run(cmd + [str(target)])
        for inside, outside in (binds or {}).items():
            target = root / inside.lstrip("/")
            target.mkdir(parents=True, exist_ok=True)
            run(["mount", "--bind", str(outside), str(target)])
        yield
    finally:
        unmount_all(root)


def chroot_env(**extra: str) -> dict[str, str]:
    env = {
        "PATH": "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin",
        "LANG": "C.UTF-8", "LC_ALL": "C.UTF-8", "DEBIAN_FRONTEND": "noninteractive",
        "PYTHONDONTWRITEBYTECODE": "1", "HOME": "/root",
    }
    env.update(extra)
    return env


def in_root(root: Path, cmd: list[str], env: dict[str, str] | None = None, **kw):
    return subprocess.run(["chroot", str(root)] + cmd, env=env or chroot_env(), **kw)


def install_packages(root: Path) -> str:
    """apt-get install PACKAGES in the root; returns blender's Debian version."""
    shutil.copy("/etc/resolv.conf", root / "etc" / "resolv.conf")
    with chroot_mounts(root):
        in_root(root, ["apt-get", "update", "-q"], check=True, stdout=subprocess.DEVNULL)
        in_root(root, ["apt-get", "install", "-y", "-q", "--no-install-recommends"] + PACKAGES,
                check=True, stdout=subprocess.DEVNULL)
        in_root(root, ["apt-get", "clean"], check=True)
        return in_root(root, ["dpkg-query", "-W", "-f", "${Version}", "blender"],
                       check=True, capture_output=True, text=True).stdout


def write_stamp(root: Path, version: str) -> None:
    (root / STAMP).write_text(json.dumps({"blender": version, "packages": PACKAGES,
                                          "built": time.ctime()}) + "\n", encoding="utf-8")


def build_root(root: Path) -> None:
    """Debootstrap Debian 13 into <root>.partial, install the packages, then move it into place.

    Only a root with the stamp file counts as finished, so a build interrupted anywhere starts again
    from scratch; a finished root whose package list is older than PACKAGES only gets the new ones.
    """
    stamp = root / STAMP
    if stamp.is_file():
        try:
            listed = json.loads(stamp.read_text(encoding="utf-8")).get("packages", [])
        except ValueError:
            listed = []
        if set(PACKAGES) <= set(listed):
            return
        log("the cached root lacks packages added since it was built; installing them")
        stamp.unlink()
        write_stamp(root, install_packages(root))
        return
    t0 = time.monotonic()
    ensure_host_tool("debootstrap", "debootstrap")
    mirror = debian_mirror()
    partial = root.with_name(root.name + ".partial")
    for stale in (partial, root):
        if stale.exists():
            log(f"removing unfinished root {stale}")
            unmount_all(stale)
            shutil.rmtree(stale)
    partial.parent.mkdir(parents=True, exist_ok=True)
    # Debian 12's debootstrap knows trixie; fall back on sid's script (all Debian suites share it).
    script = [] if (Path("/usr/share/debootstrap/scripts") / SUITE).exists() else \
        ["/usr/share/debootstrap/scripts/sid"]
    log(f"debootstrap {SUITE} from {mirror} into {partial}")
    try:
        run(["debootstrap", "--variant=minbase", "--arch=amd64",
             "--keyring=/usr/share/keyrings/debian-archive-keyring.gpg",
             SUITE, str(partial), mirror] + script, stdout=subprocess.DEVNULL)
    finally:
        unmount_all(partial)  # debootstrap's own /proc and /sys, if it was stopped halfway
    # Blender warns "could not get a list of mounted file-systems" without it.
    mtab = partial / "etc" / "mtab"
    if not mtab.exists() and not mtab.is_symlink():
        mtab.symlink_to("/proc/self/mounts")
    log(f"debootstrap done in {time.monotonic() - t0:.0f} s; apt-get install {' '.join(PACKAGES)}")
    version = install_packages(partial)
    write_stamp(partial, version)
    partial.rename(root)
    log(f"Debian 13 root ready in {time.monotonic() - t0:.0f} s (blender {version})")
