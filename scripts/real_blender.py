"""Check the extension in a real Blender binary (Debian 13's blender 4.3), headless and in a window.

    python scripts/real_blender.py [--zip PATH] [--keep-root] [--only a,b,h,c,d,e,f,g]   (as root)

See docs/real_blender.md. Builds (once) a Debian 13 root with debootstrap outside the checkout, then
runs Blender inside it with chroot and prints one "PASS ..."/"FAIL ..." line per check.
"""
from __future__ import annotations

import argparse
import contextlib
import fcntl
import glob
import json
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from urllib.parse import urlparse

CHECKOUT = Path(__file__).resolve().parent.parent
ROOT_ENV = "STONE_WEATHERING_DEBIAN13_ROOT"
DEFAULT_ROOT = Path.home() / ".cache" / "stone_weathering" / "debian13-root"
SUITE = "trixie"
# Debian's blender depends on neither numpy (every Blender build from blender.org bundles it, and the
# extension relies on that) nor Mesa's GL drivers; without fonts the screenshots' text is unreadable.
PACKAGES = ["blender", "python3-numpy", "xvfb", "xdotool", "imagemagick", "libgl1-mesa-dri",
            "fonts-dejavu-core"]
STAMP = ".stone-weathering-root-complete"
CHECKS = ("a", "b", "h", "c", "d", "e", "f", "g")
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


# ----------------------------------------------------------------------------------------------
# Inputs

def write_sphere_stl(path: Path, segments: int = 48, rings: int = 24, radius: float = 1.0) -> int:
    """A UV sphere as binary STL, made here so the check needs nothing but Blender in the root."""
    import math

    def point(i: int, j: int) -> tuple[float, float, float]:
        theta, phi = math.pi * i / rings, 2 * math.pi * j / segments
        return (radius * math.sin(theta) * math.cos(phi), radius * math.sin(theta) * math.sin(phi),
                radius * math.cos(theta))

    triangles = []
    for i in range(rings):
        for j in range(segments):
            a, b, c, d = point(i, j), point(i + 1, j), point(i + 1, j + 1), point(i, j + 1)
            if i > 0:
                triangles.append((a, b, d))
            if i < rings - 1:
                triangles.append((b, c, d))
    with open(path, "wb") as f:
        f.write(b"stone weathering real_blender sphere".ljust(80, b" "))
        f.write(struct.pack("<I", len(triangles)))
        for tri in triangles:
            f.write(struct.pack("<3f", 0.0, 0.0, 0.0))
            for v in tri:
                f.write(struct.pack("<3f", *v))
            f.write(b"\0\0")
    return len(triangles)


def ply_faces(path: Path) -> int:
    """Face count from a PLY header (ascii or binary: the header is text either way)."""
    with open(path, "rb") as f:
        head = f.read(4096)
    m = re.search(rb"element face (\d+)", head.split(b"end_header")[0])
    return int(m.group(1)) if m else 0


def build_zip(dest: Path) -> Path:
    pythons = [CHECKOUT / ".venv-bpy53" / "bin" / "python", CHECKOUT / ".venv-bpy50" / "bin" / "python"]
    python = next((p for p in pythons if p.exists()), None)
    if python is None:
        raise RuntimeError("no .venv-bpy53 (or .venv-bpy50) to build the zip with; run "
                           "`python3.11 scripts/dev.py test` once, or pass --zip")
    log(f"building the extension zip with {python.relative_to(CHECKOUT)}")
    out = subprocess.run([str(python), str(CHECKOUT / "scripts" / "build_extension.py"), "--output-dir",
                          str(dest)], capture_output=True, text=True, cwd=CHECKOUT)
    zips = sorted(dest.glob("*linux_x64.zip")) + sorted(dest.glob("*linux-x64.zip"))
    if out.returncode != 0 or not zips:
        raise RuntimeError("build_extension.py failed:\n" + (out.stdout + out.stderr)[-3000:])
    return zips[0]


def panel_category() -> str:
    m = re.search(r'bl_category\s*=\s*["\']([^"\']+)', (CHECKOUT / "ui" / "panel.py").read_text(encoding="utf-8"))
    return m.group(1) if m else "Weathering"


# ----------------------------------------------------------------------------------------------
# The script Blender runs in the window. It talks to the harness through two JSON files: it writes
# its state (phase, times, scene snapshots, status texts) to cfg["state"], and waits for commands
# in cfg["command"].

DRIVER = r'''
import array, hashlib, json, os, sys, time
import bpy

cfg = json.load(open(sys.argv[sys.argv.index("--") + 1]))
state = {"phase": "loading", "status": [], "ticks_max_gap": 0.0}


def save():
    tmp = cfg["state"] + ".tmp"
    with open(tmp, "w") as f:
        json.dump(state, f)
    os.replace(tmp, cfg["state"])


def command():
    try:
        with open(cfg["command"]) as f:
            return json.load(f).get("do")
    except (OSError, ValueError):
        return None


# Spy on the status bar: the operator's progress text is what the artist sees.
_status_text_set = bpy.types.WorkSpace.status_text_set


def status_text_set(self, text):
    if not state["status"] or state["status"][-1][1] != text:
        state["status"].append([time.time(), text])
    return _status_text_set(self, text)


bpy.types.WorkSpace.status_text_set = status_text_set


def reported(fn):
    """A timer that fails records why, so the harness stops waiting at once and says what broke."""
    def timer():
        try:
            return fn()
        except Exception:
            import traceback
            state.update(phase="error", error=traceback.format_exc())
            save()
            bpy.app.timers.register(reported(wait_quit), first_interval=0.1)
            return None
    timer.__name__ = fn.__name__
    return timer


def snapshot():
    cube = bpy.data.objects.get("Cube")
    out = {"objects": sorted(o.name for o in bpy.data.objects),
           "meshes": sorted(m.name for m in bpy.data.meshes),
           "materials": sorted(m.name for m in bpy.data.materials)}
    if cube is not None and cube.type == "MESH":
        co = array.array("f", [0.0]) * (3 * len(cube.data.vertices))
        cube.data.vertices.foreach_get("co", co)
        out["cube_vertices"] = len(cube.data.vertices)
        out["cube_hash"] = hashlib.sha256(co.tobytes()).hexdigest()
    return out


def view3d():
    win = bpy.context.window_manager.windows[0]
    area = next(a for a in win.screen.areas if a.type == "VIEW_3D")
    region = next(r for r in area.regions if r.type == "WINDOW")
    return win, area, region


def running(win):
    return any(op.bl_idname in ("OBJECT_OT_weather_stone", "object.weather_stone", "OBJECT_OT_weather_stone_bake",
                                "object.weather_stone_bake")
               for op in win.modal_operators)


def bake_event(kind):
    """A handler noting when Blender says a bake job completed or was cancelled."""
    def handler(*_args):
        state.setdefault("bake_events", []).append([time.time(), kind])
    return handler


bpy.app.handlers.object_bake_complete.append(bake_event("complete"))
bpy.app.handlers.object_bake_cancel.append(bake_event("cancel"))


def spy_on_bake_steps():
    """How the operator's bake ended (operators.bake.ModalBake.step): 'FINISHED', 'CANCELLED' and whether
    Blender's job was stopped (Esc reached Blender's bake) or the operator saw Esc itself, or the error."""
    cls = bake_module().ModalBake
    step = cls.step

    def spy(self):
        try:
            outcome = step(self)
        except Exception as e:
            state["bake_end"] = ["error", str(e)]
            raise
        if outcome != "RUNNING":
            state["bake_end"] = [outcome, {"job_stopped": self.stopped, "operator_saw_esc": self.cancelling}]
        return outcome

    cls.step = spy


def bake_module():
    """The installed extension's operators.bake, for what the panel's bake bar shows."""
    return next((m for name, m in sys.modules.items() if name.endswith(".stone_weathering.operators.bake")), None)


def bake_snapshot():
    """What a bake that was cancelled must leave as it found it: the data-blocks, the selection, the
    render settings, each mesh object's materials and the maps folder."""
    scene = bpy.context.scene
    active = bpy.context.view_layer.objects.active
    folder = cfg["bake"]["directory"]
    out = snapshot()
    out.update(images=sorted(i.name for i in bpy.data.images), node_groups=sorted(g.name for g in bpy.data.node_groups),
               selected=sorted(o.name for o in bpy.context.selected_objects), active=active.name if active else None,
               engine=scene.render.engine, samples=scene.cycles.samples,
               hide_render=sorted(o.name for o in scene.objects if o.hide_render),
               slots={o.name: [s.material.name if s.material else None for s in o.material_slots]
                      for o in scene.objects if o.type == "MESH"},
               files=sorted(os.listdir(folder)) if os.path.isdir(folder) else None)
    return out


t_loaded = time.time()


def wait_ready():
    wm = bpy.context.window_manager
    if not wm.windows or time.time() - t_loaded < 2.0:
        return 0.1
    win, area, region = view3d()
    prefs = bpy.context.preferences
    prefs.view.use_save_prompt = False
    state.update(phase="ready", window_height=win.height,
                 view3d_centre=[area.x + area.width // 2, win.height - (area.y + area.height // 2)])
    save()
    bpy.app.timers.register(reported(wait_go), first_interval=0.02)
    return None


def wait_go():
    # Also the interface's stalls with nothing running, to tell the job's own from this machine's.
    now = time.time()
    if "t_idle_tick" in state:
        state["idle_max_gap"] = max(state.get("idle_max_gap", 0.0), now - state["t_idle_tick"])
    state["t_idle_tick"] = now
    if command() != "go":
        return 0.02
    if cfg["mode"].startswith("bake"):
        return start_bake()
    win, area, region = view3d()
    scene = bpy.context.scene
    cube = bpy.data.objects["Cube"]
    settings = scene.stone_weathering
    settings.resolution = cfg["resolution"]
    settings.iterations = cfg["iterations"]
    state["before"] = snapshot()
    with bpy.context.temp_override(window=win, area=area, region=region):
        # What one redraw of the 3D view costs here (software GL): the floor of any UI stall.
        t = time.perf_counter()
        bpy.ops.wm.redraw_timer(type="DRAW", iterations=5)
        state["view3d_redraw_s"] = (time.perf_counter() - t) / 5
        bpy.ops.object.select_all(action="DESELECT")
        cube.select_set(True)
        bpy.context.view_layer.objects.active = cube
        state["t_start"] = time.time()
        state["invoke"] = sorted(bpy.ops.object.weather_stone("INVOKE_DEFAULT"))
    state["running_after_invoke"] = running(win)
    state["phase"] = "running"
    state["t_last_tick"] = time.time()
    save()
    bpy.app.timers.register(reported(poll), first_interval=0.02)
    return None


def start_bake():
    # A small weathered result, made at once (execute), then the sidebar opened on the extension's tab,
    # so the screenshots show the panel's bake bar beside Blender's own in the status bar.
    win, area, region = view3d()
    spy_on_bake_steps()
    settings = bpy.context.scene.stone_weathering
    settings.resolution = cfg["resolution"]
    settings.iterations = cfg["iterations"]
    cube = bpy.data.objects["Cube"]
    with bpy.context.temp_override(window=win, area=area, region=region):
        bpy.ops.object.select_all(action="DESELECT")
        cube.select_set(True)
        bpy.context.view_layer.objects.active = cube
        state["weather"] = sorted(bpy.ops.object.weather_stone())
    state["result"] = bpy.context.view_layer.objects.active.name
    area.spaces.active.show_region_ui = True
    area.tag_redraw()
    bpy.app.timers.register(reported(bake_tab), first_interval=0.3)
    return None


def bake_tab():
    win, area, region = view3d()
    ui = next(r for r in area.regions if r.type == "UI")
    try:
        ui.active_panel_category = cfg["category"]
    except AttributeError:  # the sidebar has not been drawn yet
        state["tab_tries"] = state.get("tab_tries", 0) + 1
        if state["tab_tries"] < 50:
            area.tag_redraw()
            return 0.1
        raise
    area.tag_redraw()
    bpy.app.timers.register(reported(bake_invoke), first_interval=1.0)
    return None


def bake_invoke():
    win, area, region = view3d()
    state["before"] = bake_snapshot()
    bake = cfg["bake"]
    with bpy.context.temp_override(window=win, area=area, region=region):
        state["t_start"] = time.time()
        state["invoke"] = sorted(bpy.ops.object.weather_stone_bake(
            "INVOKE_DEFAULT", size=bake["size"], samples=bake["samples"], directory=bake["directory"]))
    state["running_after_invoke"] = running(win)
    state["phase"] = "running"
    state["t_last_tick"] = time.time()
    save()
    bpy.app.timers.register(reported(poll), first_interval=0.02)
    return None


def watch_bake(now):
    """Blender's bake job and the panel's bar (operators.bake.running_bake) as the artist would see them."""
    state["job_now"] = bpy.app.is_job_running("OBJECT_BAKE")
    if state["job_now"]:
        state.setdefault("t_job", now)
    module = bake_module()
    run = module.running_bake() if module is not None else None
    if run is not None:
        seen = [round(run.fraction, 3), run.message]
        bars = state.setdefault("bake_bars", [])
        if not bars or bars[-1][1:] != seen:
            bars.append([now] + seen)


def poll():
    win, area, region = view3d()
    now = time.time()
    if cfg["mode"].startswith("bake"):
        watch_bake(now)
    gap = now - state["t_last_tick"]
    state["ticks_max_gap"] = max(state["ticks_max_gap"], gap)
    if gap > 0.25:  # the interface froze: when, and for how long
        state.setdefault("stalls", []).append([round(state["t_last_tick"] - state["t_start"], 2), round(gap, 2)])
    state["t_last_tick"] = now
    if running(win):
        if now - state.get("t_saved", 0) > 0.1:
            state["t_saved"] = now
            save()
        return 0.02
    state["t_left"] = now
    state["at_leave"] = bake_snapshot() if cfg["mode"].startswith("bake") else snapshot()
    state["phase"] = "left"
    save()
    bpy.app.timers.register(reported(after), first_interval=1.0)
    return None


def after():
    state["after"] = bake_snapshot() if cfg["mode"].startswith("bake") else snapshot()
    if cfg["mode"] == "finish":
        show_result()
        bpy.app.timers.register(reported(open_tab), first_interval=0.3)
    else:
        state["phase"] = "done"
        save()
        bpy.app.timers.register(reported(wait_quit), first_interval=0.1)
    return None


def show_result():
    win, area, region = view3d()
    result = bpy.data.objects.get("Cube_weathered")
    if result is None:
        return
    bpy.data.objects["Cube"].hide_set(True)
    space = area.spaces.active
    space.shading.type = "SOLID"
    space.shading.color_type = "VERTEX"  # "Attribute" in the UI: the mineral colours
    space.shading.show_cavity = True
    space.show_region_ui = True
    with bpy.context.temp_override(window=win, area=area, region=region):
        bpy.ops.object.select_all(action="DESELECT")
        result.select_set(True)
        bpy.context.view_layer.objects.active = result
        bpy.ops.view3d.view_selected()
    space.region_3d.view_distance *= 1.5  # view_selected fills the view edge to edge
    state["result_faces"] = len(result.data.polygons)
    area.tag_redraw()


def open_tab():
    # The sidebar's tabs exist only once it has been drawn; until then the category cannot be set.
    win, area, region = view3d()
    ui = next(r for r in area.regions if r.type == "UI")
    try:
        ui.active_panel_category = cfg["category"]
    except AttributeError:
        state["tab_tries"] = state.get("tab_tries", 0) + 1
        if state["tab_tries"] < 50:
            area.tag_redraw()
            return 0.1
        raise
    state["t_tab"] = time.time()
    state["ui_region"] = [ui.x, win.height - ui.y - ui.height, ui.width, ui.height]
    for kind in ("UI", "WINDOW"):
        handles.append((bpy.types.SpaceView3D.draw_handler_add(drawn, (kind,), kind, "POST_PIXEL"), kind))
    area.tag_redraw()
    bpy.app.timers.register(reported(wait_drawn), first_interval=0.1)
    return None


handles = []


def drawn(kind):
    state["drawn_" + kind] = time.time()
    if kind == "UI":
        state["panel_category"] = bpy.context.region.active_panel_category


def wait_drawn():
    # A big result takes seconds to draw in software GL; the screenshot must wait for the new frame.
    if min(state.get("drawn_UI", 0), state.get("drawn_WINDOW", 0)) < state["t_tab"]:
        if time.time() - state["t_tab"] < 60:
            return 0.1
    for handle, kind in handles:
        bpy.types.SpaceView3D.draw_handler_remove(handle, kind)
    state["phase"] = "shot"
    save()
    bpy.app.timers.register(reported(wait_quit), first_interval=1.0)
    return None


def wait_quit():
    if command() != "quit":
        return 0.05
    win, area, region = view3d()
    with bpy.context.temp_override(window=win):
        bpy.ops.wm.quit_blender()
    return None


bpy.app.timers.register(reported(wait_ready), first_interval=0.5)
'''


# ----------------------------------------------------------------------------------------------
# The checks

class Session:
    """One run: the root's mounts, a scratch dir at IN_WORK, the X server, and the PASS/FAIL lines."""

    def __init__(self, root: Path, work: Path, shots: Path):
        self.root, self.work, self.shots = root, work, shots
        self.logs = shots / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.results: list[tuple[str, bool, str]] = []
        self.display: str | None = None
        self.xvfb: subprocess.Popen | None = None
        self.env = chroot_env(HOME=f"{IN_WORK}/home", BLENDER_USER_RESOURCES=f"{IN_WORK}/blender-user",
                              TMPDIR=f"{IN_WORK}/tmp")
        for sub in ("home", "blender-user", "tmp", "window"):
            (work / sub).mkdir(parents=True, exist_ok=True)

    def report(self, name: str, ok: bool, text: str) -> None:
        self.results.append((name, ok, text))
        print(f"{'PASS' if ok else 'FAIL'} {name} {text}", flush=True)

    def inside(self, path: Path) -> str:
        """The path, under the work dir or the checkout, as the chroot sees it."""
        path = path.resolve()
        if path.is_relative_to(self.work.resolve()):
            return IN_WORK + "/" + str(path.relative_to(self.work.resolve()))
        return IN_CHECKOUT + "/" + str(path.relative_to(CHECKOUT))

    def blender(self, args: list[str], log_name: str, timeout: float = 900,
                env: dict[str, str] | None = None) -> tuple[int, str, float]:
        t0 = time.monotonic()
        try:
            out = in_root(self.root, ["blender"] + args, env=env or self.env, capture_output=True, text=True,
                          timeout=timeout, cwd="/")
            code, text = out.returncode, out.stdout + out.stderr
        except subprocess.TimeoutExpired as e:
            code, text = -1, f"timed out after {timeout} s\n" + str(e.stdout or "") + str(e.stderr or "")
        (self.logs / f"{log_name}.log").write_text(text, encoding="utf-8")
        return code, text, time.monotonic() - t0

    # -- X --------------------------------------------------------------------------------------
    def start_x(self) -> None:
        if self.xvfb is not None:
            return
        read, write = os.pipe()
        # -displayfd: the server picks a free display itself; other jobs on this machine may hold :0.. .
        self.xvfb = subprocess.Popen(
            ["chroot", str(self.root), "Xvfb", "-displayfd", str(write), "-screen", "0", "1920x1080x24",
             "-nolisten", "tcp"], env=self.env, pass_fds=(write,), stdout=subprocess.DEVNULL,
            stderr=open(self.logs / "xvfb.log", "w"))
        os.close(write)
        with os.fdopen(read) as f:
            number = f.readline().strip()
        if not number:
            raise RuntimeError("Xvfb did not start: " + (self.logs / "xvfb.log").read_text())
        self.display = f":{number}"
        self.env["DISPLAY"] = self.display

    def stop_x(self) -> None:
        if self.xvfb is not None:
            self.xvfb.terminate()
            try:
                self.xvfb.wait(10)
            except subprocess.TimeoutExpired:
                self.xvfb.kill()
            self.xvfb = None

    def x(self, cmd: list[str], timeout: float = 20) -> subprocess.CompletedProcess:
        return in_root(self.root, cmd, env=self.env, capture_output=True, text=True, timeout=timeout)

    def screenshot(self, name: str, background: bool = False):
        target = self.shots / f"{name}.png"
        cmd = ["chroot", str(self.root), "import", "-window", "root", self.inside(target)]
        proc = subprocess.Popen(cmd, env=self.env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        if background:
            return proc
        proc.wait(60)
        return target

    # -- a ----------------------------------------------------------------------------------------
    def install(self, zip_path: Path) -> bool:
        staged = self.work / zip_path.name
        shutil.copy(zip_path, staged)
        code, text, took = self.blender(["--command", "extension", "install-file", "-r", "user_default",
                                         "-e", self.inside(staged)], "a_install")
        installed = self.work / "blender-user" / "extensions" / "user_default" / "stone_weathering"
        if code != 0 or re.search(r"^Error", text, re.M) or not (installed / "blender_manifest.toml").is_file():
            self.report("a", False, f"install-file {zip_path.name} exited {code}: " + last_lines(text))
            return False
        # Also: no splash (it would take the Esc meant for the job), no save prompt on quit.
        probe = ("import bpy, sys, scipy, numpy; p = bpy.context.preferences; "
                 "p.view.show_splash = False; p.view.use_save_prompt = False; bpy.ops.wm.save_userpref(); "
                 "print('PROBE', bpy.app.version_string, sys.version.split()[0], numpy.__version__, "
                 "scipy.__version__, 'bl_ext.user_default.stone_weathering' in p.addons, "
                 "hasattr(bpy.ops.object, 'weather_stone'))")
        code, text, _ = self.blender(["--background", "--python-expr", probe], "a_probe")
        m = re.search(r"^PROBE (\S+) (\S+) (\S+) (\S+) (\S+) (\S+)$", text, re.M)
        if code != 0 or m is None or m.group(5) != "True" or m.group(6) != "True":
            self.report("a", False, "installed, but not enabled or its modules do not import: " + last_lines(text))
            return False
        self.report("a", True, f"installed {zip_path.name} in {took:.1f} s; enabled in Blender {m.group(1)} "
                               f"(Python {m.group(2)}, numpy {m.group(3)}, scipy {m.group(4)} from the zip's wheels)")
        return True

    # -- b, h, e ----------------------------------------------------------------------------------
    def clean_checkout(self) -> Path:
        """The checkout as a fresh clone has it (tracked files and new ones, nothing gitignored: no wheels/,
        dist/ or venvs, which this run's zip build fills) in the work dir, so b and h run what the README
        runs. Without git: a copy leaving out what .gitignore names."""
        target = self.work / "checkout"
        shutil.rmtree(target, ignore_errors=True)
        listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                                cwd=CHECKOUT, capture_output=True)
        if listed.returncode == 0:
            for name in filter(None, listed.stdout.decode().split("\0")):
                src = CHECKOUT / name
                if src.is_file() and not src.is_symlink():
                    (target / name).parent.mkdir(parents=True, exist_ok=True)
                    shutil.copy2(src, target / name)
        else:
            shutil.copytree(CHECKOUT, target, symlinks=True, ignore=shutil.ignore_patterns(
                ".git", ".venv*", "wheels", "dist", "build", "out", "__pycache__", "*.pyc", ".pytest_cache"))
        return target

    def check_checkout_without_extension(self, script: str, stl: Path, output: Path) -> None:
        """h: the checkout's command in a Blender without the extension installed (so no wheels for it
        anywhere): refused in one line that says what to run, exit 2, no traceback, nothing written."""
        output.unlink(missing_ok=True)
        env = dict(self.env, BLENDER_USER_RESOURCES=f"{IN_WORK}/blender-user-none")
        args = ["--background", "--python", script, "--", self.inside(stl), self.inside(output), "--resolution", "48"]
        code, text, took = self.blender(args, "h_no_extension", env=env)
        errors = [line for line in text.splitlines() if "error:" in line]
        ok = (code == 2 and len(errors) == 1 and errors[0].startswith("weather_file.py: error: this Blender cannot "
              "import scipy") and "blender -c stone_weathering" in errors[0] and "Traceback" not in text
              and not output.exists())
        self.report("h", ok, f"`blender --background --python weather_file.py -- in.stl {output.name} --resolution 48`"
                             f" without the extension installed exited {code} in {took:.1f} s: "
                             + (errors[0] if len(errors) == 1 else last_lines(text)))

    def weather_file(self, name: str, args: list[str], output: Path) -> None:
        output.unlink(missing_ok=True)
        code, text, took = self.blender(args, name)
        faces = ply_faces(output) if output.is_file() else 0
        # Blender's --python exits 0 after a script's traceback: the file and the log tell.
        ok = code == 0 and faces >= 1000 and "Traceback" not in text
        what = " ".join(a if not a.startswith(IN_WORK) else Path(a).name for a in args)
        detail = f"{output.name}: {faces} faces" if output.is_file() else f"no {output.name}"
        self.report(name, ok, f"`blender {what}` exited {code} in {took:.1f} s, {detail}"
                    + ("" if ok else ": " + last_lines(text)))

    # -- c, d -------------------------------------------------------------------------------------
    def window_job(self, tag: str, mode: str, resolution: int, iterations: int, esc_after: float | None,
                   shots: list[tuple[float, str]], bake: dict | None = None, since: str = "t_start") -> dict:
        """Run one job in a real window; returns the driver's state with the harness's times added.

        Screenshots and Esc are timed from the driver's `since` time: the operator's start, or for a
        bake ("t_job") the moment Blender's bake job was first seen running. bake: the bake modes' size,
        samples and maps folder (a path under the work dir)."""
        self.start_x()
        run_dir = self.work / "window" / tag
        shutil.rmtree(run_dir, ignore_errors=True)
        run_dir.mkdir(parents=True)
        driver = self.work / "window" / "driver.py"
        driver.write_text(DRIVER, encoding="utf-8")
        state_file, command_file = run_dir / "state.json", run_dir / "command.json"
        cfg = {"state": self.inside(state_file), "command": self.inside(command_file), "mode": mode,
               "resolution": resolution, "iterations": iterations, "category": panel_category()}
        if bake is not None:
            cfg["bake"] = dict(bake, directory=self.inside(bake["directory"]))
        (run_dir / "config.json").write_text(json.dumps(cfg), encoding="utf-8")
        log_path = self.logs / f"window_{tag}.log"
        log_file = open(log_path, "w")
        proc = subprocess.Popen(["chroot", str(self.root), "blender", "--python", self.inside(driver), "--",
                                 self.inside(run_dir / "config.json")], env=self.env, stdout=log_file,
                                stderr=subprocess.STDOUT, cwd="/")

        def read_state() -> dict:
            try:
                return json.loads(state_file.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                return {}

        def wait_for(pred, timeout: float) -> dict:
            end = time.time() + timeout
            while time.time() < end:
                st = read_state()
                if st.get("phase") == "error":
                    raise RuntimeError("the driver script failed: " + last_lines(st.get("error", ""), 4))
                if pred(st):
                    return st
                if proc.poll() is not None:
                    raise RuntimeError(f"Blender exited ({proc.returncode}): " + last_lines(
                        log_path.read_text(encoding="utf-8", errors="replace")))
                time.sleep(0.01)
            raise RuntimeError(f"timed out after {timeout:.0f} s waiting for Blender (state {st.get('phase')})")

        def send(what: str) -> None:
            tmp = command_file.with_suffix(".tmp")
            tmp.write_text(json.dumps({"do": what}), encoding="utf-8")
            os.replace(tmp, command_file)

        extra: dict = {"shots": []}
        try:
            st = wait_for(lambda s: s.get("phase") == "ready", 90)
            # Keyboard focus: no window manager here, so X sends keys to the window under the pointer.
            x, y = st["view3d_centre"]
            self.x(["xdotool", "mousemove", str(x), str(y)])
            self.x(["xdotool", "search", "--name", "Blender", "windowfocus"])
            time.sleep(2.0)  # the driver measures the idle interface meanwhile
            send("go")
            # A bake first weathers its cube in the window, at once: that takes a while longer.
            st = wait_for(lambda s: "t_start" in s, 30 if bake is None else 180)
            st = wait_for(lambda s: since in s or s.get("phase") in ("left", "done", "shot"), 120)
            if since not in st:
                raise RuntimeError(f"the operator ended before its {since} (state {st.get('phase')}, invoke "
                                   f"{st.get('invoke')}, status {st.get('status', [])[-3:]})")
            t_start = st[since]
            pending = []
            for at, name in sorted(shots):
                if at < 0 or (esc_after is not None and at >= esc_after):
                    continue
                time.sleep(max(0.0, t_start + at - time.time()))
                pending.append(self.screenshot(name, background=True))
                extra["shots"].append(name)
            if esc_after is not None:
                time.sleep(max(0.0, t_start + esc_after - time.time()))
                extra["t_key_before"] = time.time()
                at_key = read_state()
                extra["still_running_at_key"] = at_key.get("phase") == "running"
                extra["job_at_key"] = at_key.get("job_now")
                self.x(["xdotool", "key", "Escape"])
                extra["t_key"] = time.time()
            st = wait_for(lambda s: s.get("phase") in ("done", "shot"), 600 if esc_after is None else 120)
            for p in pending:
                p.wait(60)
            if st.get("phase") == "shot":
                time.sleep(1.0)  # the redraw after the sidebar opened
                for at, name in shots:
                    if at < 0:
                        self.screenshot(name)
                        extra["shots"].append(name)
            send("quit")
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            log_file.close()
        st = read_state()
        st.update(extra)
        return st

    def check_cancel(self, name: str, esc_after: float, resolution: int, iterations: int) -> None:
        tag = f"esc_{esc_after:g}s"
        # A screenshot takes X server and CPU time that would add to the latency, so it comes 1 s before
        # the key; the 1.5 s run takes none (at 0.5 s the status bar has not been drawn yet).
        shots = [(esc_after - 1.0, f"c_progress_{tag}")] if esc_after >= 2.0 else []
        try:
            st = self.window_job(tag, "cancel", resolution, iterations, esc_after, shots)
        except Exception as e:  # noqa: BLE001 — one check's failure is one FAIL line
            self.report(name, False, f"Esc at {esc_after:g} s: {e}")
            return
        problems = []
        progress = [t for _, t in st.get("status", []) if t and re.match(r"Weathering \d+%", t)]
        if not progress:
            problems.append("the status bar never showed 'Weathering NN% …'")
        if "RUNNING_MODAL" not in st.get("invoke", []) or not st.get("running_after_invoke"):
            problems.append(f"the operator did not go modal (invoke returned {st.get('invoke')})")
        if not st.get("still_running_at_key"):
            problems.append("the job had already ended when Esc was pressed; make it bigger")
        latency = st.get("t_left", float("inf")) - st.get("t_key", 0.0)
        if latency > 2.0:
            problems.append(f"it took {latency:.2f} s from Esc to leaving modal_operators (limit 2 s)")
        before = st.get("before")
        for when in ("at_leave", "after"):
            if st.get(when) != before:
                problems.append(f"scene changed ({when}): {diff(before, st.get(when))}")
        seen = [t for _, t in st.get("status", []) if t]
        text = (f"Esc {esc_after:g} s after the start of a {resolution}-voxel {iterations}-iteration job: left "
                f"modal_operators {latency:.2f} s after the keypress (xdotool took "
                f"{st.get('t_key', 0) - st.get('t_key_before', 0):.2f} s); longest UI stall "
                f"{st.get('ticks_max_gap', 0):.2f} s (idle {st.get('idle_max_gap', 0):.2f} s, one 3D-view redraw "
                f"{st.get('view3d_redraw_s', 0):.2f} s); last progress {progress[-1] if progress else None!r}; "
                f"status texts {len(seen)}, last {seen[-1] if seen else None!r}")
        if problems:
            text += "; " + "; ".join(problems)
        else:
            text += "; scene unchanged"
        self.report(name, not problems, text)

    def check_finish(self, resolution: int, iterations: int) -> None:
        try:
            st = self.window_job("finish", "finish", resolution, iterations, None,
                                 [(3.0, "d_progress"), (-1, "d_result_and_panel")])
        except Exception as e:  # noqa: BLE001
            self.report("d", False, f"job to the end in the window: {e}")
            return
        problems = []
        after = st.get("after") or {}
        if "Cube_weathered" not in after.get("objects", []):
            problems.append(f"no Cube_weathered (objects {after.get('objects')})")
        if st.get("panel_category") != panel_category():
            problems.append(f"sidebar tab is {st.get('panel_category')!r}, not {panel_category()!r}")
        shot = self.shots / "d_result_and_panel.png"
        if shot.is_file() and st.get("ui_region"):
            x, y, w, h = st["ui_region"]
            in_root(self.root, ["convert", self.inside(shot), "-crop", f"{w}x{h}+{x}+{y}", "+repage",
                                self.inside(self.shots / "d_panel.png")], env=self.env)
        took = st.get("t_left", 0) - st.get("t_start", 0)
        text = (f"{resolution}-voxel {iterations}-iteration job in the window ran to the end in {took:.1f} s: "
                f"Cube_weathered with {st.get('result_faces')} faces; screenshots d_progress, "
                f"d_result_and_panel, d_panel; longest UI stall {st.get('ticks_max_gap', 0):.2f} s "
                f"(one 3D-view redraw {st.get('view3d_redraw_s', 0):.2f} s)")
        if problems:
            text += "; " + "; ".join(problems)
        self.report("d", not problems, text)

    # -- f, g -------------------------------------------------------------------------------------
    def bake_job(self, name: str, tag: str, size: int, samples: int, esc_after: float | None,
                 shots: list[tuple[float, str]]) -> tuple[dict, Path] | None:
        maps = self.work / "window" / tag / "maps"
        try:
            st = self.window_job(tag, f"bake_{'cancel' if esc_after is not None else 'finish'}", BAKE_RESOLUTION, 1,
                                 esc_after, shots, bake={"size": size, "samples": samples, "directory": maps},
                                 since="t_job")
        except Exception as e:  # noqa: BLE001 — one check's failure is one FAIL line
            self.report(name, False, f"Bake onto Original in the window: {e}")
            return None
        return st, maps

    def check_bake_cancel(self, size: int, samples: int, esc_after: float = 2.0) -> None:
        found = self.bake_job("f", "bake_esc", size, samples, esc_after, [(0.5, "f_bake_before_esc")])
        if found is None:
            return
        st, maps = found
        problems = bake_start_problems(st)
        if not st.get("still_running_at_key") or not st.get("job_at_key"):
            problems.append("Blender's bake job had already ended when Esc was pressed; make the maps bigger")
        latency = st.get("t_left", float("inf")) - st.get("t_key", 0.0)
        stopped = next((t for t, kind in st.get("bake_events", []) if kind == "cancel"), None)
        cleanup = st.get("t_left", float("inf")) - (stopped or float("inf"))
        if latency > BAKE_STOP_LIMIT:
            problems.append(f"it took {latency:.2f} s from Esc to leaving modal_operators (limit {BAKE_STOP_LIMIT:g} s)")
        if stopped is not None and cleanup > BAKE_CLEANUP_LIMIT:
            problems.append(f"the operator left modal_operators {cleanup:.2f} s after Blender's job stopped "
                            f"(limit {BAKE_CLEANUP_LIMIT:g} s)")
        before = st.get("before")
        for when in ("at_leave", "after"):
            if st.get(when) != before:
                problems.append(f"scene changed ({when}): {diff(before, st.get(when))}")
        left = sorted(os.listdir(maps)) if maps.is_dir() else None
        if left:
            problems.append(f"files left in the maps folder: {left}")
        events = [kind for _, kind in st.get("bake_events", [])]
        if events != ["cancel"]:
            problems.append(f"Blender's bake handlers heard {events}, not one cancel (Esc went elsewhere?)")
        end = st.get("bake_end")
        if end != ["CANCELLED", {"job_stopped": True, "operator_saw_esc": False}]:
            problems.append(f"the bake ended {end}, not cancelled by Blender's stopped job")
        seen = [t for _, t in st.get("status", []) if t]
        text = (f"Esc {esc_after:g} s into Blender's bake job ({size} px, {samples} samples, the first of 4 maps "
                f"of {st.get('result')}): Blender's bake handlers heard {events}; its job stopped "
                f"{(stopped or 0) - st.get('t_key', 0):.2f} s after the keypress, and the operator left "
                f"modal_operators {cleanup:.2f} s after that ({latency:.2f} s in all; longest UI stall "
                f"{st.get('ticks_max_gap', 0):.2f} s); status texts {seen[:1] + seen[-1:]}; panel bar "
                f"{[b[1:] for b in st.get('bake_bars', [])][:2]}; ended {end}")
        text += "; " + "; ".join(problems) if problems else "; scene, selection, materials and folder as before"
        self.report("f", not problems, text)

    def check_bake_finish(self, size: int, samples: int) -> None:
        # Two pictures: Blender draws its job's bar in the status bar only once the bake reports progress,
        # which on this busy machine may come after the first.
        found = self.bake_job("g", "bake_finish", size, samples, None,
                              [(1.5, "g_bake_progress"), (5.0, "g_bake_progress_5s")])
        if found is None:
            return
        st, maps = found
        problems = bake_start_problems(st)
        wanted = [f"Cube_{k}.png" for k in ("colour", "depth", "normal", "occlusion")]
        files = sorted(os.listdir(maps)) if maps.is_dir() else []
        if files != wanted:
            problems.append(f"the maps folder holds {files}, not {wanted}")
        headers = {f: png_header(maps / f) for f in files}
        bad = {f: h for f, h in headers.items() if h[:2] != (size, size) or h[2] != (8 if "colour" in f else 16)}
        if bad:
            problems.append(f"maps not {size}² PNGs at 8 (colour) or 16 bits: {bad}")
        after = st.get("after") or {}
        if "Cube_baked" not in after.get("objects", []) or after.get("active") != "Cube_baked":
            problems.append(f"no active Cube_baked (objects {after.get('objects')}, active {after.get('active')})")
        counted = sorted({int(m.group(1)) for _, t in st.get("status", []) if t
                          for m in [re.search(r"Baking \w+ map \((\d) of 4\)", t)] if m})
        if counted != [1, 2, 3, 4]:
            problems.append(f"the status bar counted maps {counted}, not 1-4")
        bars = st.get("bake_bars", [])
        if [b[1] for b in bars][:4] != [0.0, 0.25, 0.5, 0.75]:
            problems.append(f"the panel's bar went {[b[1] for b in bars]}, not 0, 0.25, 0.5, 0.75")
        events = [kind for _, kind in st.get("bake_events", [])]
        if events != ["complete"] * 4:
            problems.append(f"Blender's bake handlers heard {events}, not 4 completed jobs")
        if (st.get("bake_end") or [None])[0] != "FINISHED":
            problems.append(f"the bake ended {st.get('bake_end')}, not FINISHED")
        took = st.get("t_left", 0) - st.get("t_start", 0)
        text = (f"{size} px, {samples} samples: 4 maps in {took:.1f} s ({', '.join(files)}); status bar counted "
                f"maps {counted}; panel bar {[b[1] for b in bars]}; screenshots g_bake_progress, g_bake_progress_5s")
        if problems:
            text += "; " + "; ".join(problems)
        self.report("g", not problems, text)


# The bake checks' stone (quick to weather in the window). Esc stops Blender's bake job at Cycles' next look
# at its cancel flag, which on two busy cores in software GL took from 1.5 s to 10 s (the interface itself
# stalled for 3 s at a time): that limit only catches a bake Esc did not stop. The operator's own part,
# from the job's end to leaving modal_operators (its 0.1 s timer, the clean-up), has a tight one.
BAKE_RESOLUTION = 48
BAKE_STOP_LIMIT = 30.0
BAKE_CLEANUP_LIMIT = 2.0


def bake_start_problems(st: dict) -> list[str]:
    problems = []
    if st.get("weather") != ["FINISHED"]:
        problems.append(f"weathering the cube in the window gave {st.get('weather')}")
    if "RUNNING_MODAL" not in st.get("invoke", []) or not st.get("running_after_invoke"):
        problems.append(f"the bake did not go modal (invoke returned {st.get('invoke')})")
    if "t_job" not in st:
        problems.append("Blender's bake job (bpy.app.is_job_running('OBJECT_BAKE')) was never seen running")
    if not any(t and re.match(r"Baking \w+ map \(\d of 4\)", t) for _, t in st.get("status", [])):
        problems.append("the status bar never showed 'Baking <map> map (n of 4) …'")
    return problems


def png_header(path: Path) -> tuple[int, int, int]:
    """(width, height, bit depth) from a PNG's IHDR."""
    head = path.read_bytes()[:26]
    width, height = struct.unpack(">II", head[16:24])
    return width, height, head[24]


def diff(a, b) -> str:
    if not isinstance(a, dict) or not isinstance(b, dict):
        return f"{a} -> {b}"
    return ", ".join(f"{k}: {a.get(k)} -> {b.get(k)}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k))


def last_lines(text: str, n: int = 3) -> str:
    lines = [l.strip() for l in text.strip().splitlines() if l.strip()]
    return " | ".join(lines[-n:])


# ----------------------------------------------------------------------------------------------

def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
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

    def make_zip() -> None:
        try:
            zip_result["zip"] = args.zip.resolve() if args.zip else build_zip(Path(tempfile.mkdtemp(prefix="sw_zip_")))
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
                finally:
                    session.stop_x()
                if "e" in only:
                    session.weather_file("e", ["-c", "stone_weathering", session.inside(stl),
                                               session.inside(work_inside / "out2.ply")], work_inside / "out2.ply")
    finally:
        if args.keep_root:
            print(f"kept the run's files in {work_inside} (inside the root: {IN_WORK} while mounted)")
        else:
            shutil.rmtree(work_inside, ignore_errors=True)
    results = session.results if session else []
    failed = [name for name, ok, _ in results if not ok]
    took = time.monotonic() - t0
    print(f"real_blender: {len(results) - len(failed)} passed, {len(failed)} failed in {took:.0f} s "
          f"(root and zip ready after {t_root:.0f} s); screenshots in {shots.relative_to(CHECKOUT)}/")
    return 1 if failed or not results else 0


if __name__ == "__main__":
    sys.exit(main())
