"""One run's checks: Blender inside the root, headless and in a window on an X server, each a PASS/FAIL line."""
from __future__ import annotations

import json
import os
import re
import shutil
import statistics
import subprocess
import time
from pathlib import Path

from .chroot import CHECKOUT, IN_CHECKOUT, IN_WORK, chroot_env, in_root
from .files import panel_category, ply_faces, png_header

# The script Blender runs in the window, copied into the run's scratch space.
DRIVER = Path(__file__).with_name("driver.py")
# Check k's script, run from the checkout (the root mounts it).
RENDER_LIVE = Path(__file__).with_name("render_live.py")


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

    # -- k ----------------------------------------------------------------------------------------
    def check_render_live(self) -> None:
        """Issue 23: `blender -b file.blend -f 1` of a saved file whose live result holds a preview mesh
        renders the full-resolution one (render_live.py: one Blender makes and saves the file, a second
        renders it and writes what the frame was made from)."""
        folder = self.work / "k"
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir(parents=True)
        blend, made_file, probe_file = folder / "live.blend", folder / "made.json", folder / "probe.json"
        script = self.inside(RENDER_LIVE)
        code, text, took_make = self.blender(["--background", "--python", script, "--", "make", self.inside(blend),
                                              self.inside(made_file)], "k_make")
        if code != 0 or "Traceback" in text or not made_file.is_file() or not blend.is_file():
            self.report("k", False, f"making the live file: exit {code}: " + last_lines(text))
            return
        made = json.loads(made_file.read_text())
        env = dict(self.env, RENDER_LIVE_PROBE=self.inside(probe_file))
        code, text, took = self.blender(["-b", self.inside(blend), "--python", script, "-o",
                                         self.inside(folder / "frame_#"), "-F", "PNG", "-f", "1"], "k_render", env=env)
        seen = json.loads(probe_file.read_text()) if probe_file.is_file() else {}
        frames = sorted(p.name for p in folder.glob("frame_*.png"))
        problems = []
        if code != 0 or "Traceback" in text:
            problems.append(f"the render exited {code}: " + last_lines(text))
        if made.get("swaps") != 1 or made.get("saved_resolution") == seen.get("resolution"):
            problems.append(f"the saved result was not a preview (swaps {made.get('swaps')}, resolution "
                            f"{made.get('saved_resolution')})")
        if seen.get("before") != made.get("saved"):
            problems.append("the reopened file does not hold the saved preview mesh")
        if "rendered" not in seen:
            problems.append("render_post never ran")
        elif seen["rendered"] != made.get("reference") or seen.get("evaluated_faces") != made["reference"]["faces"]:
            problems.append(f"the frame was made from a {seen['rendered']['faces']}-face mesh (evaluated "
                            f"{seen.get('evaluated_faces')}), not the one-shot full-resolution "
                            f"{made['reference']['faces']}-face one")
        if not frames:
            problems.append("no frame written")
        rendered = seen.get("rendered", {})
        text = (f"`blender -b live.blend -f 1`: the saved live result held a {made['saved']['faces']}-face preview "
                f"(resolution {made.get('saved_resolution')}); the frame ({', '.join(frames) or 'none'}) was rendered "
                f"from {rendered.get('faces')} faces at resolution {seen.get('rendered_resolution')}, the one-shot "
                f"operator's full mesh {made['reference']['faces']} faces, same vertices: "
                f"{rendered.get('hash') == made['reference']['hash']}; making the file {took_make:.1f} s, the render "
                f"{took:.1f} s")
        if problems:
            text += "; " + "; ".join(problems)
        self.report("k", not problems, text)

    def check_render_window(self, resolution: int = 40) -> None:
        """k@F12: the same in the window, F12's render.render('INVOKE_DEFAULT') (a render job)."""
        name = "k@F12"
        try:
            st = self.window_job("render_f12", "render", resolution, 1, None, [(2.0, "k_render_f12")])
        except Exception as e:  # noqa: BLE001 — one check's failure is one FAIL line
            self.report(name, False, f"F12 of a live result in the window: {e}")
            return
        rendered, reference, preview = st.get("rendered", {}), st.get("reference", {}), st.get("preview", {})
        problems = []
        if st.get("swaps") != 1 or preview.get("resolution") == resolution:
            problems.append(f"the live result did not hold a preview (swaps {st.get('swaps')})")
        if st.get("render_end") != "complete":
            problems.append(f"the render ended {st.get('render_end', 'never (120 s)')}")
        if st.get("full_written_on_main") != [True]:
            problems.append(f"the full mesh was not written once on the main thread ({st.get('full_written_on_main')})")
        if rendered.get("hash") != reference.get("hash"):
            problems.append(f"the frame was made from {rendered.get('faces')} faces, not the one-shot "
                            f"full-resolution {reference.get('faces')}")
        text = (f"F12 (render.render INVOKE_DEFAULT, Cycles 1 sample 16 px) of a live result holding a "
                f"{preview.get('faces')}-face preview: rendered from {rendered.get('faces')} faces at resolution "
                f"{rendered.get('resolution')}, the one-shot full mesh {reference.get('faces')}, same vertices: "
                f"{rendered.get('hash') == reference.get('hash')}; render_pre on the main thread: "
                f"{st.get('render_pre_main_thread')}, the full mesh written on the main thread: "
                f"{st.get('full_written_on_main')}; ended {st.get('render_end')} after {st.get('render_s', 0):.1f} s")
        if problems:
            text += "; " + "; ".join(problems)
        self.report(name, not problems, text)

    # -- c, d -------------------------------------------------------------------------------------
    def window_job(self, tag: str, mode: str, resolution: int, iterations: int, esc_after: float | None,
                   shots: list[tuple[float, str]], bake: dict | None = None, since: str = "t_start") -> dict:
        """Run one job in a real window; returns the driver's state with the harness's times added.

        Screenshots and Esc are timed from the driver's `since` time: the operator's start, or for a
        bake ("t_job") the moment Blender's bake job was first seen running. bake: the bake modes' size,
        samples and maps folder (a path under the work dir)."""
        cfg = {"resolution": resolution, "iterations": iterations}
        if bake is not None:
            cfg["bake"] = dict(bake, directory=self.inside(bake["directory"]))
        run = self.start_driver(tag, mode, cfg)
        read_state, wait_for, send = run.read_state, run.wait_for, run.send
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
        finally:
            run.close()
        st = read_state()
        st.update(extra)
        return st

    def start_driver(self, tag: str, mode: str, cfg: dict) -> "DriverRun":
        """Blender in a window on the X server, running driver.py in `mode` with `cfg` besides the state and
        command files, the mode and the extension's tab."""
        self.start_x()
        run_dir = self.work / "window" / tag
        shutil.rmtree(run_dir, ignore_errors=True)
        run_dir.mkdir(parents=True)
        driver = self.work / "window" / "driver.py"
        shutil.copy(DRIVER, driver)
        shutil.copy(RENDER_LIVE, driver.with_name(RENDER_LIVE.name))  # the F12 check's stone
        state_file, command_file = run_dir / "state.json", run_dir / "command.json"
        cfg = dict(cfg, state=self.inside(state_file), command=self.inside(command_file), mode=mode,
                   category=panel_category())
        (run_dir / "config.json").write_text(json.dumps(cfg), encoding="utf-8")
        log_path = self.logs / f"window_{tag}.log"
        log_file = open(log_path, "w")
        proc = subprocess.Popen(["chroot", str(self.root), "blender", "--python", self.inside(driver), "--",
                                 self.inside(run_dir / "config.json")], env=self.env, stdout=log_file,
                                stderr=subprocess.STDOUT, cwd="/")
        return DriverRun(proc, log_file, log_path, state_file, command_file)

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

    # -- i --------------------------------------------------------------------------------------
    def window_geometry(self, name: str) -> tuple[int, int, int, int] | None:
        """(x, y, width, height) on the screen of the last X window whose title contains `name`."""
        ids = self.x(["xdotool", "search", "--name", name]).stdout.split()
        if not ids:
            return None
        shell = self.x(["xdotool", "getwindowgeometry", "--shell", ids[-1]]).stdout
        values = dict(line.split("=", 1) for line in shell.split() if "=" in line)
        return tuple(int(values[k]) for k in ("X", "Y", "WIDTH", "HEIGHT"))

    def check_install_from_disk(self) -> None:
        """i: the README's install route in the window: Edit > Preferences > Get Extensions, a click on the
        section's drop-down (the icon at the right of its search row), Install from Disk picked with the
        keyboard (the fifth entry), Return; passes when a file browser opens for
        extensions.package_install_files. Screenshots i_preferences, i_menu_open, i_menu (the entry
        highlighted), i_file_browser, and i_install_from_disk (i_menu cut to the Preferences window)."""
        run = self.start_driver("install", "install", {})
        problems, where = [], None
        try:
            st = run.wait_for(lambda s: s.get("phase") == "ready", 90)
            x, y = st["view3d_centre"]
            self.x(["xdotool", "mousemove", str(x), str(y)])
            run.send("go")
            st = run.wait_for(lambda s: s.get("phase") == "prefs", 60)
            time.sleep(1.5)  # its first full draw
            where = self.window_geometry("Preferences")
            if where is None:
                raise RuntimeError("no X window named '…Preferences…'")
            self.screenshot("i_preferences")
            left, top, width, _ = st["prefs_region"]
            unit = st["unit"]
            # The drop-down is the last item of the section's first row, at the region's right edge
            # (Blender 4.3: its icon spans 1.2 widget units from 0.4 to 1.6 units in from that edge).
            button = (where[0] + left + width - round(unit), where[1] + top + round(0.9 * unit))
            # No window manager: X gives the keys to the window under the pointer; a click counts once the
            # pointer has moved over the button.
            for dx in (-6, 0):
                self.x(["xdotool", "mousemove", str(button[0] + dx), str(button[1])])
                time.sleep(0.4)
            self.x(["xdotool", "click", "1"])
            time.sleep(1.5)
            self.screenshot("i_menu_open")
            # The menu's entries, the greyed-out ones counted too: Visit Extensions Platform, Refresh Remote,
            # Refresh Local, Install Available Updates, Install from Disk...
            for _ in range(5):
                self.x(["xdotool", "key", "Down"])
                time.sleep(0.2)
            time.sleep(1.0)
            self.screenshot("i_menu")
            self.x(["xdotool", "key", "Return"])
            st = run.wait_for(lambda s: s.get("phase") == "shot", 30)
            time.sleep(1.5)
            self.screenshot("i_file_browser")
            run.send("quit")
        except Exception as e:  # noqa: BLE001 — one check's failure is one FAIL line
            problems.append(str(e))
            st = run.read_state()
        finally:
            run.close()
        if st.get("section") != "EXTENSIONS":
            problems.append(f"Preferences opened on {st.get('section')!r}, not Get Extensions")
        if st.get("file_browser") != "EXTENSIONS_OT_package_install_files":
            problems.append(f"the file browser is for {st.get('file_browser')!r}, not Install from Disk "
                            "(extensions.package_install_files)")
        shot = self.shots / "i_menu.png"
        if shot.is_file() and where is not None:
            x, y, w, h = where
            in_root(self.root, ["convert", self.inside(shot), "-crop", f"{w}x{h}+{x}+{y}", "+repage",
                                self.inside(self.shots / "i_install_from_disk.png")], env=self.env)
        text = (f"Edit > Preferences > Get Extensions ({st.get('section')}), window {where}; its drop-down "
                f"clicked, Install from Disk picked: a file browser for {st.get('file_browser')}; screenshots "
                "i_preferences, i_menu_open, i_menu, i_file_browser, i_install_from_disk")
        if problems:
            text += "; " + "; ".join(problems)
        self.report("i", not problems, text)

    # -- j ------------------------------------------------------------------------------------------
    def check_live(self, preview: int, target: float) -> None:
        """Issue 23 in the window: a live result's setting changed, to the swapped mesh and its next draw
        (median of 7), the longest stall of a 20 ms timer while previews run, and 20 changes in 2 s."""
        name = f"j@{preview}"
        try:
            st = self.window_job(f"live_{preview}", "live", preview, 1, None, [(6.0, f"j_live_{preview}")])
        except Exception as e:  # noqa: BLE001 — one check's failure is one FAIL line
            self.report(name, False, f"live result at preview {preview}: {e}")
            return
        swapped, drawn = st.get("swapped_s", []), st.get("drawn_s", [])
        problems = []
        if len(drawn) < 7:
            problems.append(f"only {len(drawn)} of 7 changes reached the screen")
        if st.get("burst_swaps") != 1:
            problems.append(f"20 changes in {st.get('burst_s', 0):.1f} s swapped in {st.get('burst_swaps')} meshes, not 1")
        if not st.get("burst_is_last"):
            problems.append("the mesh after the burst is not the last change's")

        def median(values):
            return statistics.median(values) if values else float("nan")

        stall = st.get("ticks_max_gap", 0.0)
        text = (f"live result of a {st.get('faces')}-face stone at preview {preview}: change → mesh swapped "
                f"median {median(swapped):.2f} s (max {max(swapped, default=float('nan')):.2f}; its job started "
                f"after a median {median(st.get('to_start_s', [])):.2f} s), → drawn median "
                f"{median(drawn):.2f} s (target ≤ {target:g} s: {'met' if median(drawn) <= target else 'NOT met'}); "
                f"longest UI stall {stall:.2f} s while previews ran (target ≤ 0.1 s: "
                f"{'met' if stall <= 0.1 else 'NOT met'}; idle {st.get('idle_max_gap', 0):.2f} s, one 3D-view redraw "
                f"{st.get('view3d_redraw_s', 0):.2f} s; with the stone {st.get('stone_redraw_s', 0):.2f} s, its view "
                f"redrawn every tick with nothing running stalls {st.get('baseline_max_gap', 0):.2f} s, its mesh rewritten "
                f"(no job; the write {median(st.get('rewrite_s', [])):.3f} s) {st.get('rewrite_max_gap', 0):.2f} s; "
                f"swap → drawn "
                f"median {median([d - w for d, w in zip(drawn, swapped)]):.2f} s), longest live timer step on the "
                f"main thread {st.get('step_max_s', 0):.3f} s (median of the working ones "
                f"{median(st.get('steps_s', [])):.3f} s, {len(st.get('steps_s', []))} of them); 20 changes in {st.get('burst_s', 0):.1f} s → "
                f"{st.get('burst_swaps')} mesh(es) swapped, the last change's: {st.get('burst_is_last')}; "
                f"first (full) run {st.get('first_run_s', 0):.1f} s; load {os.getloadavg()[0]:.1f}")
        if problems:
            text += "; " + "; ".join(problems)
        self.report(name, not problems, text)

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
        # On an idle machine a map or two may finish before the keypress (each map is its own Blender job);
        # what Esc must bring is one cancel, and nothing after it.
        after_key = [kind for t, kind in st.get("bake_events", []) if t >= st.get("t_key_before", 0.0)]
        if after_key != ["cancel"] or events.count("cancel") != 1:
            problems.append(f"Blender's bake handlers heard {events} ({after_key} after Esc), not one cancel "
                            f"(Esc went elsewhere?)")
        end = st.get("bake_end")
        # Whether the operator's modal also saw the key is the window's timing (both hear it when the job
        # stops within the same event loop); what matters is that Blender's job stopped and the run cancelled.
        if not (end and end[0] == "CANCELLED" and end[1].get("job_stopped")):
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
        wanted = [f"Cube_baked_{k}.png" for k in ("colour", "depth", "normal", "occlusion")]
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



class DriverRun:
    """One Blender running driver.py: its state file to read, its command file to write."""

    def __init__(self, proc, log_file, log_path: Path, state_file: Path, command_file: Path):
        self.proc, self.log_file, self.log_path = proc, log_file, log_path
        self.state_file, self.command_file = state_file, command_file
        self.quit_sent = False

    def read_state(self) -> dict:
        try:
            return json.loads(self.state_file.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return {}

    def wait_for(self, pred, timeout: float) -> dict:
        end = time.time() + timeout
        st: dict = {}
        while time.time() < end:
            st = self.read_state()
            if st.get("phase") == "error":
                raise RuntimeError("the driver script failed: " + last_lines(st.get("error", ""), 4))
            if pred(st):
                return st
            if self.proc.poll() is not None:
                raise RuntimeError(f"Blender exited ({self.proc.returncode}): " + last_lines(
                    self.log_path.read_text(encoding="utf-8", errors="replace")))
            time.sleep(0.01)
        raise RuntimeError(f"timed out after {timeout:.0f} s waiting for Blender (state {st.get('phase')})")

    def send(self, what: str) -> None:
        tmp = self.command_file.with_suffix(".tmp")
        tmp.write_text(json.dumps({"do": what}), encoding="utf-8")
        os.replace(tmp, self.command_file)
        self.quit_sent = self.quit_sent or what == "quit"

    def close(self) -> None:
        """Give Blender 30 s to quit after `send("quit")`; kill it if it has not (at once without one)."""
        if self.quit_sent:
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                pass
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.log_file.close()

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


def diff(a, b) -> str:
    if not isinstance(a, dict) or not isinstance(b, dict):
        return f"{a} -> {b}"
    return ", ".join(f"{k}: {a.get(k)} -> {b.get(k)}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k))


def last_lines(text: str, n: int = 3) -> str:
    lines = [l.strip() for l in text.strip().splitlines() if l.strip()]
    return " | ".join(lines[-n:])
