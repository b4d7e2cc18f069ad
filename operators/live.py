"""Live results: a result made with Live on follows its source and its own settings, like a modifier.

Blender says what changed in ``depsgraph_update_post`` (the source's mesh or transform, a mask's weights)
and in a setting's update callback (``operators.properties.set_change_listener``); both only mark the
result dirty, since data must not change there. A timer (``bpy.app.timers``, every ``TICK`` s) does the
work on the main thread: at once for the first change after a quiet spell, else after ``DEBOUNCE`` s
without a newer change, it reads the inputs at the Preview
Resolution (``operators.inputs.prepare_job``), compares their fingerprint (``core.job.live.inputs_key``)
with the one the result's mesh was made from, and when they differ starts the job in a child process
(``core.job.process.WeatherJob``), killing the result's older job first: the last change wins. The UI never
waits: the timer polls ``job.done``. A finished job's mesh is swapped into the result's own mesh in place
(``operators.results.fill_result``: same object, name, modifiers, materials, parenting, selection) only
while its fingerprint is still the inputs' and it would not replace a full-resolution mesh of the same
inputs by a preview: a stale job (from before an undo, or overtaken by a change) is dropped. At most
``MAX_RUNNING`` jobs run at once, one per result.

Timers do not run in ``--background``: :func:`wait` does the timer's work until nothing is pending
(docs/headless.md). :func:`make_full` is the render's (``render_pre``) and Weather Full's full-resolution run.
"""
from __future__ import annotations

import queue
import threading
import time
import traceback
from dataclasses import dataclass, field
from typing import Optional

import bpy
from bpy.app.handlers import persistent

from ..core.errors import WeatheringError
from ..core.job.live import inputs_key
from ..core.job.process import WeatherJob, keep_warm, warm_count
from ..core.job.worn_away import worn_advice
from . import mesh_io
from .inputs import prepare_job
from .properties import set_change_listener, settings_holder
from .results import fill_result
from .transfer import carry_request, read_sources, write_carried

# Seconds between the timer's looks; of quiet after a change before its job starts (a slider dragged or
# a sculpt stroke gives many changes, of which only the last is weathered).
TICK = 0.02
DEBOUNCE = 0.1
# Jobs running at once over every live result (each is a process; the machine's cores are shared with Blender).
MAX_RUNNING = 2


@dataclass
class Run:
    """A job for one live result: ready to start or running."""

    job: WeatherJob
    key: str  # the fingerprint of its inputs
    resolution: int
    surfaces: dict  # operators.transfer's source surfaces, read with the inputs
    generation: int  # the result's change count when its inputs were read


@dataclass
class LiveState:
    """What this session knows of one live result (its data is in the file: the record on the object)."""

    uid: int  # the object's session_uid: kept by undo and renames, new after a file load
    name: str
    generation: int = 0  # changes heard
    changed_at: float = 0.0
    leading: bool = False  # the first change after a quiet spell: it starts at once, the ones after it wait
    dirty: bool = True
    queued: Optional[Run] = None
    running: Optional[Run] = None
    error: str = ""
    in_edit_mode: bool = False  # its source is in Edit Mode: its edits count when it leaves
    held: bool = False  # Weather Full runs for it
    swaps: int = 0  # meshes swapped in
    watched: tuple = field(default_factory=tuple)  # session_uids of its source and weather/bedding objects


_states: dict = {}
_rescan = True


def is_live(obj) -> bool:
    """Whether `obj` is a result with Live on."""
    return (obj is not None and obj.type == 'MESH' and obj.stone_weathering.live
            and bool(obj.stone_weathering.source))


def state(obj) -> Optional[LiveState]:
    """This session's state of a live result (None when it is not followed)."""
    return _states.get(obj.session_uid) if obj is not None else None


def status(obj) -> str:
    """One line for the panel: what the live result is doing."""
    st = state(obj)
    record = obj.stone_weathering
    if record.live_source is None:
        return "Source deleted: not following" if record.live_resolution else "Not tied to a source yet"
    if st is not None and st.error:
        return st.error
    if st is not None and st.held:
        return "Weather Full running…"
    if st is not None and (st.running is not None or st.queued is not None):
        return "Updating the preview…"
    if st is not None and st.in_edit_mode:
        return "Updates when its source leaves Edit Mode"
    if record.live_resolution and record.live_resolution == record.resolution:
        return f"Full resolution ({record.live_resolution})"
    return f"Preview ({record.live_resolution})" if record.live_resolution else "Waiting"


def running_count() -> int:
    return sum(1 for st in _states.values() if st.running is not None)


# -- hearing changes (never changes data) -------------------------------------------------------------

def _mark(obj) -> None:
    uid = obj.session_uid
    st = _states.get(uid)
    if st is None:
        st = _states[uid] = LiveState(uid, obj.name)
    _heard(st, time.monotonic())
    _ensure_timer()


def _heard(st: LiveState, now: float) -> None:
    # A slider's first step or a lone click starts its job at the next tick; a drag's later steps wait
    # for DEBOUNCE of quiet, and each restart kills the job before it (the last change wins).
    st.leading = (not st.dirty and st.running is None and st.queued is None
                  and now - st.changed_at >= DEBOUNCE)
    st.generation += 1
    st.changed_at = now
    st.dirty = True


def _setting_changed(holder) -> None:
    owner = getattr(holder, "id_data", None)
    if isinstance(owner, bpy.types.Object) and owner.stone_weathering.source:
        if owner.stone_weathering.live or owner.session_uid in _states:
            _mark(owner)


@persistent
def _on_depsgraph(_scene, depsgraph) -> None:
    global _rescan
    if not _states and not _rescan:
        # Nothing followed: only a new live result (a duplicate) would matter, which the rescan finds.
        for update in depsgraph.updates:
            if isinstance(update.id, bpy.types.Object) and is_live(update.id.original):
                _rescan = True
                _ensure_timer()
                return
        return
    watchers = {}
    for st in _states.values():
        for uid in st.watched:
            watchers.setdefault(uid, []).append(st)
    for update in depsgraph.updates:
        thing = update.id
        if not isinstance(thing, bpy.types.Object):
            if isinstance(thing, (bpy.types.Scene, bpy.types.Collection)):
                _rescan = True  # objects added or deleted
            continue
        original = thing.original
        uid = original.session_uid
        if uid not in _states and is_live(original):
            _rescan = True
        if uid in watchers and (update.is_updated_geometry or update.is_updated_transform):
            now = time.monotonic()
            for st in watchers[uid]:
                _heard(st, now)
    if _rescan or any(st.dirty for st in _states.values()):
        _ensure_timer()


@persistent
def _on_undo(*_args) -> None:
    # Every Python reference into the file is stale now, and so is every job: the restored record says
    # which mesh the restored one is, and the timer compares it with the restored inputs.
    global _rescan
    for st in _states.values():
        _cancel(st)
        st.generation += 1  # a job still finishing re-reads the inputs before it may land
        st.dirty = True
        st.changed_at = 0.0
        st.held = False
    _rescan = True
    _ensure_timer()


@persistent
def _on_load_pre(*_args) -> None:
    for st in _states.values():
        _cancel(st)
    _states.clear()


@persistent
def _on_load_post(*_args) -> None:
    # A reopened file's live results are found by the rescan and followed again; their recorded
    # fingerprints say the saved meshes are current, so nothing runs until something changes.
    global _rescan
    _states.clear()
    _rescan = True
    _ensure_timer()


# Seconds a render started in a job thread (F12) waits for the main thread to make its full meshes.
RENDER_WAIT = 600.0
_for_main: "queue.SimpleQueue" = queue.SimpleQueue()  # (scene name, threading.Event) from a render's thread


def _make_scene_full(scene) -> None:
    for obj in list(scene.objects):
        if is_live(obj) and obj.stone_weathering.live_source is not None:
            try:
                make_full(bpy.context, obj)
            except WeatheringError as e:
                print(f"Stone Weathering: live result '{obj.name}' kept its last mesh for the render: {e}")


@persistent
def on_render_pre(scene, *_args) -> None:
    if threading.current_thread() is threading.main_thread() or scene.render.use_lock_interface:
        # `blender -b -f` and render.render() without INVOKE render here; Lock Interface keeps the window
        # off the scene's data while a render job runs.
        _make_scene_full(scene)
        return
    if not any(is_live(obj) for obj in scene.objects):
        return
    # F12 renders in a job thread while the window draws the scene: its meshes may only change on the main
    # thread. The live timer (running while live results are followed) makes them; the render reads the
    # scene only after render_pre returns, so it waits.
    done = threading.Event()
    _for_main.put((scene.name, done))
    if not done.wait(RENDER_WAIT):
        print(f"Stone Weathering: the live results of '{scene.name}' were not made at full resolution within "
              f"{RENDER_WAIT:g} s; the render uses their last meshes")


def _renders_waiting() -> None:
    while True:
        try:
            name, done = _for_main.get_nowait()
        except queue.Empty:
            return
        try:
            scene = bpy.data.scenes.get(name)
            if scene is not None:
                _make_scene_full(scene)
        finally:
            done.set()


# -- the timer's work (main thread) ---------------------------------------------------------------------

def _ensure_timer() -> None:
    if not bpy.app.timers.is_registered(tick):
        bpy.app.timers.register(tick, first_interval=TICK, persistent=True)


def tick():
    try:
        _renders_waiting()
        step(time.monotonic())
    except Exception:  # noqa: BLE001 — a timer that raises is dropped by Blender, and live updates with it
        traceback.print_exc()
    return TICK if (_states or _rescan) else None


def _find(st: LiveState):
    obj = bpy.data.objects.get(st.name)
    if obj is not None and obj.session_uid == st.uid:
        return obj
    obj = next((o for o in bpy.data.objects if o.session_uid == st.uid), None)
    if obj is not None:
        st.name = obj.name  # renamed
    return obj


def _scan() -> None:
    for obj in bpy.data.objects:
        if is_live(obj) and obj.session_uid not in _states:
            _mark(obj)


def _cancel(st: LiveState) -> None:
    for run in (st.running, st.queued):
        if run is not None:
            run.job.cancel()
    st.running = st.queued = None


def _watched(obj) -> tuple:
    record = obj.stone_weathering
    others = [bpy.data.objects.get(name) for name in (record.exposure_object, record.bedding_object) if name]
    return tuple(o.session_uid for o in (record.live_source, *others) if o is not None)


def _source_gone(source) -> bool:
    # Deleting an object from the scene leaves it in the file while the result's pointer holds it.
    return source is None or not source.users_scene


def _read(context, obj, resolution: int):
    """(job, key) for the live result's inputs as they are now, at `resolution`."""
    record = obj.stone_weathering
    holder = settings_holder(record, resolution=resolution, keep_original=True, sequence=False)
    job = prepare_job(context, holder, objects=[record.live_source])
    return job, inputs_key(job.inputs, job.settings)


def _evaluate(st: LiveState, obj) -> None:
    record = obj.stone_weathering
    source = record.live_source
    st.watched = _watched(obj)
    if _source_gone(source):
        _cancel(st)  # deleting the source stops its job; the last mesh stays
        st.dirty = False
        st.error = ""
        return
    st.in_edit_mode = source.mode == 'EDIT'
    if st.in_edit_mode:
        return  # stays dirty: Edit Mode's changes reach the mesh when it leaves
    st.dirty = False
    resolution = int(record.preview_resolution)
    try:
        job, key = _read(bpy.context, obj, resolution)
    except WeatheringError as e:
        _cancel(st)
        st.error = str(e)
        return
    st.error = ""
    if record.live_key == key and record.live_resolution in (resolution, record.resolution):
        _cancel(st)  # the mesh shown is these inputs' (after an undo, a reload, our own swap)
        return
    if st.running is not None and st.running.key == key and st.running.resolution == resolution:
        if st.queued is not None:
            st.queued.job.cancel()
        st.queued = None
        return
    _cancel(st)  # last change wins
    st.queued = Run(job, key, resolution, _sources(bpy.context, job, record, resolution), st.generation)


def _sources(context, job, record, resolution: int) -> dict:
    """The job's source surfaces (for the swap's material slots and UV map names), each input given its
    ``carry``: the child process maps them onto the result, so the swap on the main thread only writes
    arrays. A preview takes only the source's materials: its UV maps and attributes are not even read."""
    full = resolution == record.resolution
    surfaces = read_sources(context, job.inputs, with_uv_maps=full, with_attributes=full)
    for item in job.inputs:
        surface = surfaces.get(item.name)
        if surface is not None:
            item.carry = carry_request(surface, record.materials, item.estimate.voxel_size, item.matrix)
    return surfaces


def _current(st: LiveState, run: Run, obj) -> bool:
    """Whether a finished run is still what the result should show."""
    record = obj.stone_weathering
    if record.live_key == run.key and record.live_resolution == record.resolution != run.resolution:
        return False  # never a preview over the full mesh of the same inputs
    if st.generation == run.generation:
        return True
    if _source_gone(record.live_source) or record.live_source.mode == 'EDIT':
        return False
    try:
        return _read(bpy.context, obj, run.resolution)[1] == run.key
    except WeatheringError:
        return False


def _finish(st: LiveState, obj) -> None:
    run = st.running
    if run is None or not run.job.done:
        return
    st.running = None
    job = run.job
    if job.cancelled:
        return
    if job.error is not None:
        st.error = str(job.error) if isinstance(job.error, (WeatheringError, MemoryError)) \
            else str(job.error).strip().splitlines()[-1]
        if not isinstance(job.error, (WeatheringError, MemoryError)):
            print(f"Stone Weathering: live update of '{obj.name}' failed:\n{job.error}")
        return
    if not _current(st, run, obj):
        return
    try:
        apply(obj, run)
    except WeatheringError as e:
        st.error = str(e)


def apply(obj, run: Run) -> None:
    """Swap a finished run's mesh into the live result `obj` in place and record what made it."""
    item, result = run.job.inputs[0], run.job.results[0]
    if result is None:
        return
    record = obj.stone_weathering
    if len(result.faces) == 0:
        raise WeatheringError(f"Weathering removed all of '{item.name}'; {worn_advice(record.mode)}; the last "
                              "mesh is kept")
    fill_result(obj.data, item, result)
    surface, carried = run.surfaces.get(item.name), run.job.carried[0]
    if surface is not None and carried is not None:
        write_carried(obj, surface, carried, record.materials)
    record.live_key = run.key
    record.live_resolution = run.resolution
    if record.live_source is not None:
        record.source_mesh = mesh_io.mesh_identity(record.live_source.data)
    st = state(obj)
    if st is not None:
        st.swaps += 1
        st.error = ""
    _redraw()


def _redraw() -> None:
    for window in getattr(bpy.context.window_manager, "windows", ()):
        for area in window.screen.areas:
            if area.type in {'VIEW_3D', 'PROPERTIES'}:
                area.tag_redraw()


def step(now: float, force: bool = False) -> None:
    """The timer's work once: hear finished jobs, read what changed (after the debounce, or at once with
    `force`), start what is queued within the bound."""
    global _rescan
    if _rescan:
        _rescan = False
        _scan()
    # While live results are followed a child process waits with its imports done, so a preview starts
    # weathering at once instead of a second later.
    if warm_count() != (1 if _states else 0):
        keep_warm(1 if _states else 0)
    for uid, st in list(_states.items()):
        obj = _find(st)
        if obj is None or not is_live(obj):
            _cancel(st)  # the result deleted, or Live turned off: its last mesh stays
            del _states[uid]
            continue
        record = obj.stone_weathering
        if record.live_source is None and not record.live_resolution:
            # Live turned on for a result made without it: tie it to the source its record names.
            source = bpy.data.objects.get(record.source)
            if source is not None and source != obj:
                record.live_source = source
        if record.live_resolution and _source_gone(record.live_source):
            _cancel(st)  # deleting the source stops its job; the last mesh stays
        _finish(st, obj)
        if st.dirty and not st.held and (force or st.leading or now - st.changed_at >= DEBOUNCE):
            st.leading = False
            _evaluate(st, obj)
    waiting = sorted((st for st in _states.values() if st.queued is not None and st.running is None),
                     key=lambda s: s.changed_at)
    running = running_count()
    for st in waiting:
        if running >= MAX_RUNNING:
            break
        st.running, st.queued = st.queued, None
        st.running.job.start()
        running += 1


def pending() -> bool:
    """Whether a live update is due or running (a source in Edit Mode waits for it to leave, so is not)."""
    return _rescan or any(st.running is not None or st.queued is not None or (st.dirty and not st.in_edit_mode)
                          for st in _states.values())


def wait(timeout: float = 600.0) -> int:
    """Do every pending live update now and wait for it: what the timer does over time, at once (timers
    do not run in ``--background``). Returns how many meshes were swapped in; raises WeatheringError naming
    each live result whose update failed (its last mesh is kept), or when `timeout` seconds pass first.
    """
    view_layer = getattr(bpy.context, "view_layer", None)
    if view_layer is not None:
        view_layer.update()  # tagged changes reach depsgraph_update_post now
    swaps = {uid: st.swaps for uid, st in _states.items()}
    deadline = time.monotonic() + timeout
    while True:
        step(time.monotonic(), force=True)
        if not pending():
            break
        if time.monotonic() > deadline:
            raise WeatheringError(f"live updates were still running after {timeout:g} s")
        time.sleep(0.005)
    errors = [f"'{st.name}': {st.error}" for st in _states.values() if st.error]
    if errors:
        raise WeatheringError("; ".join(errors))
    return sum(st.swaps - swaps.get(uid, 0) for uid, st in _states.items())


def full_run(context, obj) -> Optional[Run]:
    """A run at the full Resolution for the live result `obj` (not started), or None when its mesh already
    is the full one of its inputs as they are now."""
    record = obj.stone_weathering
    if _source_gone(record.live_source):
        raise WeatheringError(f"'{obj.name}': its source is deleted; a live result needs its source")
    job, key = _read(context, obj, int(record.resolution))
    if record.live_key == key and record.live_resolution == record.resolution:
        return None
    st = state(obj)
    resolution = int(record.resolution)
    return Run(job, key, resolution, _sources(context, job, record, resolution), st.generation if st else 0)


def hold(obj, held: bool) -> None:
    """Stop (and keep stopped while `held`) the live result's previews: Weather Full runs for it."""
    if obj.session_uid not in _states:
        _mark(obj)
    st = _states[obj.session_uid]
    _cancel(st)
    st.held = held


def make_full(context, obj) -> bool:
    """Make the live result's mesh at the full Resolution now, in this process (a render's); False when it
    already was the full one of its inputs as they are now."""
    run = full_run(context, obj)
    if run is None:
        return False
    hold(obj, True)
    try:
        run.job.run()
        apply(obj, run)
    finally:
        hold(obj, False)
        state(obj).dirty = False
    return True


def _handlers():
    """(Blender's handler list, our function) for every event a live result follows."""
    h = bpy.app.handlers
    return ((h.depsgraph_update_post, _on_depsgraph), (h.undo_post, _on_undo), (h.redo_post, _on_undo),
            (h.load_pre, _on_load_pre), (h.load_post, _on_load_post), (h.render_pre, on_render_pre))


def register():
    set_change_listener(_setting_changed)
    for handlers, function in _handlers():
        if function not in handlers:
            handlers.append(function)
    global _rescan
    _rescan = True
    _ensure_timer()


def unregister():
    set_change_listener(None)
    for handlers, function in _handlers():
        if function in handlers:
            handlers.remove(function)
    if bpy.app.timers.is_registered(tick):
        bpy.app.timers.unregister(tick)
    for st in _states.values():
        _cancel(st)
    _states.clear()
    keep_warm(0)
