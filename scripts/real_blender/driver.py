"""The script Blender runs in the window (`blender --python driver.py -- config.json`).

It talks to the harness through two JSON files: it writes its state (phase, times, scene snapshots,
status texts) to cfg["state"], and waits for commands in cfg["command"]. Copied into the run's scratch
space and run by the Blender inside the root, never imported by the harness.
"""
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
    """How the operator's bake ended (operators.bake_modal.ModalBake.step): 'FINISHED', 'CANCELLED' and
    whether Blender's job was stopped (Esc reached Blender's bake) or the operator saw Esc itself, or the error."""
    cls = extension_module("operators.bake_modal").ModalBake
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


def extension_module(name):
    """A module of the installed extension (e.g. operators.bake), or None before it is loaded."""
    return next((m for key, m in sys.modules.items() if key.endswith(".stone_weathering." + name)), None)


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
    if cfg["mode"] == "install":
        return open_preferences()
    if cfg["mode"] == "live":
        return start_live()
    if cfg["mode"] == "render":
        return start_render()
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
    return watch_invoked(win)



def watch_invoked(win):
    """After an operator's INVOKE: the state says it runs, and a 20 ms timer polls it (None: wait_go's timer
    is done)."""
    state["running_after_invoke"] = running(win)
    state["phase"] = "running"
    state["t_last_tick"] = time.time()
    save()
    bpy.app.timers.register(reported(poll), first_interval=0.02)
    return None

def start_live():
    """Issue 23's measurement: a live result of a 20,480-face stone at preview resolution cfg["resolution"];
    its seed changed from a timer (what a slider release does: the property's update), and each change's
    time to the swapped mesh and to the 3D view's next draw after it; then 20 changes in 2 s."""
    import math

    win, area, region = view3d()
    live = extension_module("operators.live")
    scene = bpy.context.scene
    with bpy.context.temp_override(window=win, area=area, region=region):
        t = time.perf_counter()
        bpy.ops.wm.redraw_timer(type="DRAW", iterations=5)
        state["view3d_redraw_s"] = (time.perf_counter() - t) / 5
        bpy.data.objects.remove(bpy.data.objects["Cube"])  # it would hide the stone
        bpy.ops.object.select_all(action="DESELECT")
        bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=6, radius=1.0)  # 20,480 faces
        stone = bpy.context.view_layer.objects.active
        stone.name = "Stone"
        # Roughened, so it is a stone rather than a sphere (the same bumps every run).
        co = array.array("f", [0.0]) * (3 * len(stone.data.vertices))
        stone.data.vertices.foreach_get("co", co)
        for i in range(0, len(co), 3):
            x, y, z = co[i:i + 3]
            f = 1.0 + 0.08 * math.sin(5 * x + 1) * math.sin(4 * y + 2) * math.sin(6 * z + 3)
            co[i:i + 3] = array.array("f", [x * f, y * f * 0.8, z * f * 0.6])
        stone.data.vertices.foreach_set("co", co)
        stone.data.update()
        settings = scene.stone_weathering
        settings.materials = "MINERALS"
        settings.resolution = cfg["resolution"]
        state["faces"] = len(stone.data.polygons)
        t = time.time()
        state["weather"] = sorted(bpy.ops.object.weather_stone(live=True, preview_resolution=cfg["resolution"]))
        state["first_run_s"] = time.time() - t
        result = bpy.data.objects["Stone_weathered"]
        stone.hide_set(True)
        bpy.ops.view3d.view_selected()
        t = time.perf_counter()
        bpy.ops.wm.redraw_timer(type="DRAW", iterations=3)
        state["stone_redraw_s"] = (time.perf_counter() - t) / 3  # the frame every swap is drawn in
    state["result"] = result.name
    applied = state.setdefault("applied", [])
    apply, step = live.apply, live.step

    def spy_apply(obj, run):
        out = apply(obj, run)
        applied.append(time.time())
        return out

    state["step_max_s"] = 0.0
    steps = state.setdefault("steps_s", [])

    def spy_step(now, force=False):
        t = time.perf_counter()
        out = step(now, force)
        took = time.perf_counter() - t
        state["step_max_s"] = max(state["step_max_s"], took)
        if took > 0.002:  # a step that did something (read, started or swapped), not a look at a running job
            steps.append(round(took, 4))
        return out

    live.apply, live.step = spy_apply, spy_step
    job_class = extension_module("core.job.process").WeatherJob
    start = job_class.start
    started = state.setdefault("started", [])

    def spy_start(job):
        started.append(time.time())
        return start(job)

    job_class.start = spy_start
    handles.append((bpy.types.SpaceView3D.draw_handler_add(drawn_live, (), "WINDOW", "POST_PIXEL"), "WINDOW"))
    state["t_start"] = time.time()
    state["phase"] = "running"
    state["t_last_tick"] = time.time()
    save()
    runner = live_sequence(live, result)
    bpy.app.timers.register(reported(lambda: live_tick(runner)), first_interval=0.02)
    return None


draws = []


def drawn_live():
    draws.append(time.time())
    del draws[:-4]


def live_tick(runner):
    now = time.time()
    gap = now - state["t_last_tick"]
    key = {True: "baseline_max_gap", "rewrite": "rewrite_max_gap"}.get(state.get("baseline"), "ticks_max_gap")
    state[key] = max(state.get(key, 0.0), gap)
    if gap > 0.25:
        state.setdefault("stalls", []).append([round(state["t_last_tick"] - state["t_start"], 2), round(gap, 2)])
    state["t_last_tick"] = now
    try:
        next(runner)
    except StopIteration:
        return end_drawing("done", 0.1)
    if now - state.get("t_saved", 0) > 0.2:
        state["t_saved"] = now
        save()
    return 0.02


def live_sequence(live, result):
    """A generator the 20 ms timer steps: one change at a time, then the burst."""
    record = result.stone_weathering
    swapped, drawn = state.setdefault("swapped_s", []), state.setdefault("drawn_s", [])
    # The machine's own share: 2 s of the 3D view redrawn on every tick with no change and no job, whose
    # longest timer gap is what drawing this stone alone stalls the interface by.
    # (After 1.5 s: the spare child process the live loop keeps warm imports numpy and scipy first.)
    _win, area, _region = view3d()
    t0 = time.time()
    while time.time() - t0 < 1.5:
        yield
    state["baseline"] = True
    t0 = time.time()
    while time.time() - t0 < 2.0:
        area.tag_redraw()
        yield
    # And a new mesh's frame without a job: the result's own mesh written again, 5 times 0.6 s apart, as a
    # swap writes it (mesh_io.fill_mesh, the foreach_set work); Blender then evaluates it and builds its
    # draw batches afresh before drawing. Its longest timer gap is the swap's stall with no child running.
    mesh = result.data
    co = array.array("f", [0.0]) * (3 * len(mesh.vertices))
    mesh.vertices.foreach_get("co", co)
    corners = array.array("i", [0]) * len(mesh.loops)
    mesh.attributes[".corner_vert"].data.foreach_get("value", corners)
    import numpy as np

    vertices, faces = np.asarray(co, np.float64).reshape(-1, 3), np.asarray(corners, np.int64).reshape(-1, 3)
    fill_mesh = extension_module("operators.mesh_io").fill_mesh
    state["baseline"] = "rewrite"
    state["t_last_tick"] = time.time()
    writes = state.setdefault("rewrite_s", [])
    for _ in range(5):
        t = time.perf_counter()
        fill_mesh(mesh, vertices, faces)
        writes.append(round(time.perf_counter() - t, 4))
        area.tag_redraw()
        t0 = time.time()
        while time.time() - t0 < 0.6:
            yield
    state["baseline"] = False
    state["t_last_tick"] = time.time()
    for k in range(1, 8):
        t0 = time.time()
        seen = len(state["applied"])
        record.seed = k
        while len(state["applied"]) == seen:
            if time.time() - t0 > 60:
                raise RuntimeError(f"no mesh 60 s after change {k}")
            yield
        t_swap = state["applied"][-1]
        while not draws or draws[-1] <= t_swap:
            yield
        state.setdefault("to_start_s", []).append(next((t for t in state["started"] if t > t0), t_swap) - t0)
        swapped.append(t_swap - t0)
        drawn.append(next(t for t in draws if t > t_swap) - t0)
        t1 = time.time()
        while time.time() - t1 < 0.6:
            yield
    # Twenty changes in two seconds: exactly one mesh must land, the last change's.
    seen = len(state["applied"])
    t0 = time.time()
    for k in range(20):
        record.seed = 100 + k
        while time.time() < t0 + 0.1 * (k + 1):
            yield
    state["burst_s"] = time.time() - t0
    t1 = time.time()
    while live.pending() or time.time() - t1 < 1.5:
        yield
    state["burst_swaps"] = len(state["applied"]) - seen
    state["burst_last_s"] = state["applied"][-1] - (t0 + 1.9) if state["burst_swaps"] else None
    mine = mesh_hash(result)
    weather_stone = extension_module("operators.weather_stone")
    properties = extension_module("operators.properties")
    scene = bpy.context.scene
    properties.copy_settings(record, scene.stone_weathering)
    stone = record.live_source
    (made,) = weather_stone.weather_objects(bpy.context, [stone], resolution=cfg["resolution"], live=False)
    state["burst_is_last"] = mine == mesh_hash(made) and record.seed == 119
    bpy.data.objects.remove(made)


def start_render():
    """Issue 23's F12 in the window (check k@F12): a live result holding a preview mesh, then
    render.render('INVOKE_DEFAULT') as F12 calls it (a render job beside the interface); records the mesh
    the frame was made from (render_post), on which thread render_pre ran, and how the render ended."""
    import threading

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import render_live  # copied beside this file: check k's stone

    win, area, region = view3d()
    live = extension_module("operators.live")
    scene = bpy.context.scene
    with bpy.context.temp_override(window=win, area=area, region=region):
        result, state["swaps"] = render_live.live_stone(cfg["resolution"], 16)
    state["weather"] = ["FINISHED"]  # live_stone asserts it
    settings, stone = scene.stone_weathering, bpy.data.objects["Stone"]
    record = result.stone_weathering
    state["preview"] = {"faces": len(result.data.polygons), "resolution": record.live_resolution}
    extension_module("operators.properties").copy_settings(record, settings)
    (full,) = extension_module("operators.weather_stone").weather_objects(bpy.context, [stone],
                                                                          resolution=cfg["resolution"], live=False)
    state["reference"] = {"faces": len(full.data.polygons), "hash": mesh_hash(full)}
    mesh = full.data
    bpy.data.objects.remove(full)
    bpy.data.meshes.remove(mesh)
    stone.hide_render = True
    scene.render.engine = "CYCLES"
    scene.cycles.samples = 1
    scene.cycles.device = "CPU"
    scene.cycles.use_denoising = False  # Debian's build has no OpenImageDenoise
    scene.render.resolution_x = scene.render.resolution_y = 16

    def pre(*_args):
        state["render_pre_main_thread"] = threading.current_thread() is threading.main_thread()

    apply = live.apply
    written = state.setdefault("full_written_on_main", [])

    def spy_apply(obj, run):  # where the full mesh is written: Blender's data may change only on the main thread
        written.append(threading.current_thread() is threading.main_thread())
        return apply(obj, run)

    live.apply = spy_apply

    def post(scene_, *_args):
        obj = scene_.objects["Stone_weathered"]
        state["rendered"] = {"faces": len(obj.data.polygons), "hash": mesh_hash(obj),
                             "resolution": obj.stone_weathering.live_resolution}

    def ended(kind):
        return lambda *_args: state.setdefault("render_end", kind)

    handlers = bpy.app.handlers
    handlers.render_pre.insert(0, pre)  # before operators.live's, which makes the full mesh
    handlers.render_post.append(post)
    handlers.render_complete.append(ended("complete"))
    handlers.render_cancel.append(ended("cancel"))
    state["t_start"] = time.time()
    with bpy.context.temp_override(window=win, area=area, region=region):
        state["invoke"] = sorted(bpy.ops.render.render("INVOKE_DEFAULT"))
    state["phase"] = "running"
    save()
    bpy.app.timers.register(reported(watch_render), first_interval=0.1)
    return None


def watch_render():
    if "render_end" not in state and time.time() - state["t_start"] < 120:
        return 0.1
    state["render_s"] = time.time() - state["t_start"]
    state["after"] = {"faces": len(bpy.data.objects["Stone_weathered"].data.polygons)}
    state["phase"] = "done"
    save()
    bpy.app.timers.register(reported(wait_quit), first_interval=0.1)
    return None


def mesh_hash(obj):
    co = array.array("f", [0.0]) * (3 * len(obj.data.vertices))
    obj.data.vertices.foreach_get("co", co)
    return hashlib.sha256(co.tobytes()).hexdigest()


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
    return watch_invoked(win)


def open_preferences():
    # Edit > Preferences > Get Extensions, as the README's install section says; the harness then clicks
    # the section's drop-down and picks Install from Disk with the keyboard, as a user would.
    win, area, region = view3d()
    with bpy.context.temp_override(window=win, area=area, region=region):
        state["invoke"] = sorted(bpy.ops.screen.userpref_show(section="EXTENSIONS"))
    state["t_start"] = time.time()
    save()
    bpy.app.timers.register(reported(preferences_drawn), first_interval=1.0)
    return None


def preferences_window():
    for win in bpy.context.window_manager.windows:
        area = next((a for a in win.screen.areas if a.type == "PREFERENCES"), None)
        if area is not None:
            return win, area, next(r for r in area.regions if r.type == "WINDOW")
    return None


def preferences_drawn():
    found = preferences_window()
    if found is None:
        if time.time() - state["t_start"] < 30:
            return 0.1
        raise RuntimeError("Edit > Preferences opened no window")
    win, area, region = found
    prefs = bpy.context.preferences
    state.update(phase="prefs", section=prefs.active_section, prefs_window=[win.width, win.height],
                 # the main region in window pixels from the top left, and Blender's widget unit
                 prefs_region=[region.x, win.height - region.y - region.height, region.width, region.height],
                 unit=round(20 * prefs.system.ui_scale, 2))
    save()
    bpy.app.timers.register(reported(wait_file_browser), first_interval=0.1)
    return None


def wait_file_browser():
    """Until the harness's Install from Disk opens a file browser: which operator it is for."""
    for win in bpy.context.window_manager.windows:
        for area in win.screen.areas:
            if area.type == "FILE_BROWSER":
                operator = area.spaces.active.active_operator
                state.update(phase="shot", file_browser=operator.bl_idname if operator else None,
                             file_browser_window=[win.width, win.height], t_browser=time.time())
                save()
                bpy.app.timers.register(reported(wait_quit), first_interval=0.1)
                return None
    if command() == "quit":
        return wait_quit()
    return 0.1


def watch_bake(now):
    """Blender's bake job and the panel's bar (operators.bake.running_bake) as the artist would see them."""
    state["job_now"] = bpy.app.is_job_running("OBJECT_BAKE")
    if state["job_now"]:
        state.setdefault("t_job", now)
    module = extension_module("operators.bake")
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
    return end_drawing("shot", 1.0)


def end_drawing(phase: str, quit_after: float):
    """The draw handlers removed, `phase` saved for the harness, wait_quit after `quit_after` s: a
    measuring timer's last step (None: the timer stops)."""
    for handle, kind in handles:
        bpy.types.SpaceView3D.draw_handler_remove(handle, kind)
    state["phase"] = phase
    save()
    bpy.app.timers.register(reported(wait_quit), first_interval=quit_after)
    return None


def wait_quit():
    if command() != "quit":
        return 0.05
    win, area, region = view3d()
    with bpy.context.temp_override(window=win):
        bpy.ops.wm.quit_blender()
    return None


bpy.app.timers.register(reported(wait_ready), first_interval=0.5)
