"""Check the extension in a real Blender binary (Debian 13's blender 4.3), headless and in a window.

The command line: the options, the root and the zip (built side by side), then the checks a to i.
"""
from __future__ import annotations

import argparse
import fcntl
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

# `python3 scripts/real_blender` puts this folder on sys.path, not the one holding the package.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from real_blender.chroot import (CHECKOUT, DEFAULT_ROOT, IN_CHECKOUT, IN_WORK, ROOT_ENV, build_root,  # noqa: E402
                                 chroot_mounts, log)
from real_blender.files import build_zip, write_sphere_stl  # noqa: E402
from real_blender.session import Session  # noqa: E402

CHECKS = ("a", "b", "h", "c", "d", "e", "f", "g", "i", "j", "k")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="real_blender", description=__doc__.split("\n\n")[0])
    parser.add_argument("--zip", type=Path, help="the linux-x64 zip (default: build one with .venv-bpy53)")
    parser.add_argument("--keep-root", action="store_true",
                        help="keep this run's scratch space (throwaway HOME with the installed extension, "
                             "inputs, outputs, logs) inside the cached root and print where it is")
    parser.add_argument("--only", default=",".join(CHECKS), help="checks to run, e.g. a,c (default: all)")
    parser.add_argument("--resolution", type=int, default=int(os.environ.get("STONE_WEATHERING_ESC_RESOLUTION", 420)),
                        help="voxels of the job that Esc cancels (default 420)")
    parser.add_argument("--bake-esc-size", type=int, default=512,
                        help="map size of the bake that Esc cancels (check f, 256 samples; default 512)")
    args = parser.parse_args(argv)
    only = {c.strip() for c in args.only.split(",") if c.strip()}
    if not only <= set(CHECKS):
        parser.error(f"--only takes some of {','.join(CHECKS)}")
    if os.geteuid() != 0:
        parser.error("needs root (debootstrap, chroot, mount)")
    t0 = time.monotonic()
    root = Path(os.environ.get(ROOT_ENV) or DEFAULT_ROOT).expanduser()
    if root.resolve().is_relative_to(CHECKOUT):
        parser.error(f"{ROOT_ENV} must be outside the checkout")

    # A kill must still reach the finally blocks that unmount the host's /dev and /proc from the root.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    # One run at a time per root: a second run's unmounting would pull /dev from under the first.
    root.parent.mkdir(parents=True, exist_ok=True)
    lock = open(root.parent / f".{root.name}.lock", "w")
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        log(f"another real_blender run holds {root}; waiting for it")
        fcntl.flock(lock, fcntl.LOCK_EX)
        log(f"waited {time.monotonic() - t0:.0f} s for the other run")
        t0 = time.monotonic()

    # The root build is the slow part; the zip builds meanwhile.
    zip_result: dict = {}
    # The zip's folder (about 370 MB with its wheels) goes with the run's files: thirty runs once filled
    # the disk this runs on.
    zip_dir = None if args.zip else Path(tempfile.mkdtemp(prefix="sw_zip_"))

    def make_zip() -> None:
        try:
            zip_result["zip"] = args.zip.resolve() if args.zip else build_zip(zip_dir)
        except Exception as e:  # noqa: BLE001
            zip_result["error"] = e

    zipper = threading.Thread(target=make_zip)
    zipper.start()
    build_root(root)
    zipper.join()
    t_root = time.monotonic() - t0

    shots = CHECKOUT / "out" / "real_blender"
    shutil.rmtree(shots, ignore_errors=True)
    shots.mkdir(parents=True)
    work_inside = root / "mnt" / "runs" / f"run-{os.getpid()}"
    work_inside.mkdir(parents=True, exist_ok=True)
    session = None
    try:
        with chroot_mounts(root, {IN_CHECKOUT: CHECKOUT, IN_WORK: work_inside}):
            session = Session(root, work_inside, shots)
            if "error" in zip_result:
                session.report("a", False, f"no zip: {zip_result['error']}")
                return 1
            installed = session.install(zip_result["zip"])
            if not installed and "a" not in only:
                print("FAIL a (the other checks need the extension installed)")
            if installed:
                stl = work_inside / "in.stl"
                write_sphere_stl(stl)
                if "b" in only or "h" in only:
                    script = session.inside(session.clean_checkout() / "scripts" / "weather_file.py")
                if "b" in only:
                    # The README's command on a fresh clone: its wheels are the installed extension's.
                    session.weather_file("b", ["--background", "--python", script, "--", session.inside(stl),
                                               session.inside(work_inside / "out.ply"), "--resolution", "48"],
                                         work_inside / "out.ply")
                if "h" in only:
                    session.check_checkout_without_extension(script, stl, work_inside / "out_h.ply")
                try:
                    if "c" in only:
                        session.check_cancel("c@1.5s", 1.5, args.resolution, 3)
                        session.check_cancel("c@4s", 4.0, args.resolution, 3)
                    if "d" in only:
                        session.check_finish(160, 2)
                    if "f" in only:
                        session.check_bake_cancel(args.bake_esc_size, 256)
                    if "g" in only:
                        session.check_bake_finish(512, 16)
                    if "i" in only:
                        session.check_install_from_disk()
                    if "j" in only:
                        session.check_live(64, 0.5)
                        session.check_live(128, 1.5)
                    if "k" in only:
                        session.check_render_window()
                finally:
                    session.stop_x()
                if "k" in only:
                    session.check_render_live()
                if "e" in only:
                    session.weather_file("e", ["-c", "stone_weathering", session.inside(stl),
                                               session.inside(work_inside / "out2.ply")], work_inside / "out2.ply")
    finally:
        if args.keep_root:
            print(f"kept the run's files in {work_inside} (inside the root: {IN_WORK} while mounted)")
        else:
            shutil.rmtree(work_inside, ignore_errors=True)
            if zip_dir is not None:
                shutil.rmtree(zip_dir, ignore_errors=True)
    results = session.results if session else []
    failed = [name for name, ok, _ in results if not ok]
    took = time.monotonic() - t0
    print(f"real_blender: {len(results) - len(failed)} passed, {len(failed)} failed in {took:.0f} s "
          f"(root and zip ready after {t_root:.0f} s); screenshots in {shots.relative_to(CHECKOUT)}/")
    return 1 if failed or not results else 0


if __name__ == "__main__":
    sys.exit(main())
