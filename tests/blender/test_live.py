"""Live results (issue 23) on the real bpy module: the tie to the source and the settings, last change wins,
undo and redo, save and reopen, deleting source or result, the render's full resolution, Live off.

Timers do not run in the bpy module (it is --background), so every test drives the live loop as a script
does: ``operators.live.wait()`` (or one ``step``) after a change. Each live mesh is compared with an
independent reference: the one-shot operator's result (``weather_objects``) for the same source and settings.
"""
from __future__ import annotations

import time

import bpy
import numpy as np
import pytest

PREVIEW = 12
FULL = 20


def local_vertices(obj):
    co = np.empty(len(obj.data.vertices) * 3, dtype=np.float32)
    obj.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def reference(ext, source, record, resolution):
    """The vertices (in the source's local space, as a result holds them) the one-shot operator makes of
    `source` with `record`'s settings at `resolution`."""
    scene = bpy.context.scene
    ext.operators.properties.copy_settings(record, scene.stone_weathering)
    (made,) = ext.operators.weather_stone.weather_objects(bpy.context, [source], resolution=resolution, live=False)
    vertices = local_vertices(made)
    mesh = made.data
    bpy.data.objects.remove(made)
    bpy.data.meshes.remove(mesh)
    return vertices


def same_mesh(obj, vertices):
    mine = local_vertices(obj)
    return mine.shape == vertices.shape and np.allclose(mine, vertices, atol=1e-5)


@pytest.fixture
def live(ext):
    return ext.operators.live


@pytest.fixture
def stone(settings, select):
    """A live result of an icosphere (a preview resolution of 12, a full one of 20), tied and current."""
    settings.resolution = FULL
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2, radius=1.0)
    source = bpy.context.active_object
    source.name = "Stone"
    select(source)
    assert bpy.ops.object.weather_stone(live=True, preview_resolution=PREVIEW) == {'FINISHED'}
    result = bpy.data.objects["Stone_weathered"]
    return source, result


def test_a_live_result_records_its_tie(ext, live, stone):
    source, result = stone
    record = result.stone_weathering
    assert record.live and record.live_source == source
    assert record.live_resolution == FULL  # the operator's own run is a full one
    assert live.wait() == 0  # nothing changed: nothing runs


def test_a_setting_change_reweathers_in_place_at_the_preview_resolution(ext, live, stone):
    source, result = stone
    record = result.stone_weathering
    # What the artist gave the result stays: its own modifier, material, parent, selection, name.
    result.modifiers.new("Bevel", 'BEVEL')
    material = bpy.data.materials.new("Mine")
    result.data.materials[0] = material
    empty = bpy.data.objects.new("Holder", None)
    bpy.context.scene.collection.objects.link(empty)
    result.parent = empty
    mesh_name, before = result.data.name, local_vertices(result)

    record.radius = 2.5
    assert live.wait() == 1
    assert record.live_resolution == PREVIEW
    assert bpy.data.objects["Stone_weathered"] == result and result.data.name == mesh_name
    assert [m.name for m in result.modifiers] == ["Bevel"] and result.data.materials[0] == material
    assert result.parent == empty and result.select_get()
    assert not same_mesh(result, before)
    assert same_mesh(result, reference(ext, source, record, PREVIEW))


def test_a_mineral_row_change_reweathers(ext, live, stone):
    source, result = stone
    record = result.stone_weathering
    before = local_vertices(result)
    record.minerals[0].radius_scale = 3.0
    assert live.wait() == 1
    assert not same_mesh(result, before)
    assert same_mesh(result, reference(ext, source, record, PREVIEW))


def test_a_source_mesh_edit_counts_when_it_leaves_edit_mode(ext, live, stone, select):
    import bmesh

    source, result = stone
    record = result.stone_weathering
    live.wait()
    before = local_vertices(result)
    select(source)
    bpy.ops.object.mode_set(mode='EDIT')
    edit = bmesh.from_edit_mesh(source.data)
    for vertex in edit.verts:
        if vertex.co.z > 0.5:
            vertex.co.z += 0.4
    bmesh.update_edit_mesh(source.data)
    assert live.wait() == 0 and same_mesh(result, before)  # still editing
    bpy.ops.object.mode_set(mode='OBJECT')
    assert live.wait() == 1
    assert not same_mesh(result, before)
    assert same_mesh(result, reference(ext, source, record, PREVIEW))


def test_a_modifier_on_the_source_reweathers(ext, live, stone):
    source, result = stone
    record = result.stone_weathering
    source.modifiers.new("Cut", 'SIMPLE_DEFORM').deform_method = 'TAPER'
    source.modifiers["Cut"].factor = 0.8
    assert live.wait() == 1
    assert same_mesh(result, reference(ext, source, record, PREVIEW))


def test_a_mask_weight_change_reweathers(ext, live, stone):
    source, result = stone
    record = result.stone_weathering
    group = source.vertex_groups.new(name="Worn")
    group.add([v.index for v in source.data.vertices if v.co.x > 0], 1.0, 'REPLACE')
    record.mask = "Worn"
    assert live.wait() == 1
    masked = local_vertices(result)
    assert same_mesh(result, reference(ext, source, record, PREVIEW))
    # New weights, as painting gives them (weight paint tags the mesh; a script says so itself).
    group.add([v.index for v in source.data.vertices], 1.0, 'REPLACE')
    source.data.update()
    assert live.wait() == 1
    assert not same_mesh(result, masked)
    assert same_mesh(result, reference(ext, source, record, PREVIEW))


def test_a_transform_of_the_source_reweathers(ext, live, stone):
    source, result = stone
    record = result.stone_weathering
    live.wait()
    before = local_vertices(result)
    source.rotation_euler = (0.0, 0.7, 0.3)  # the world lattice and the weather's direction turn under it
    assert live.wait() == 1
    assert not same_mesh(result, before)
    assert same_mesh(result, reference(ext, source, record, PREVIEW))


def test_the_last_of_rapid_changes_wins(ext, live, stone):
    source, result = stone
    record = result.stone_weathering
    st = None
    for k in range(20):
        record.seed = k + 1
        # Each change is read and its job started at once (as if the debounce had passed), then overtaken.
        live.step(float("inf"), force=True)
        st = live.state(result)
        assert st.running is None or st.running.job is not None
    assert live.wait() == 1  # exactly one mesh swapped in: the last change's
    assert record.seed == 20
    assert same_mesh(result, reference(ext, source, record, PREVIEW))
    assert live.wait() == 0


def test_changes_inside_the_debounce_start_one_job(ext, live, stone):
    source, result = stone
    record = result.stone_weathering
    live.wait()
    time.sleep(live.DEBOUNCE)  # quiet: the first change starts at once, the drag's later ones wait
    jobs = set()
    for k in range(20):
        record.radius = 1.0 + 0.05 * k
        live.step(time.monotonic())
        st = live.state(result)
        jobs |= {id(run.job) for run in (st.running, st.queued) if run is not None}
    assert len(jobs) == 1
    assert live.wait() == 1
    assert same_mesh(result, reference(ext, source, record, PREVIEW))


def test_turning_live_on_for_a_result_made_without_it_ties_it(ext, live, settings, select):
    settings.resolution = FULL
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2)
    source = bpy.context.active_object
    select(source)
    bpy.ops.object.weather_stone(live=False, preview_resolution=PREVIEW)
    result = bpy.data.objects[source.name + "_weathered"]
    record = result.stone_weathering
    assert record.live_source is None and not record.live
    record.live = True
    assert live.wait() == 1
    assert record.live_source == source and record.live_resolution == PREVIEW
    assert same_mesh(result, reference(ext, source, record, PREVIEW))


def test_undo_and_redo_restore_the_matching_mesh(ext, live, stone):
    source, result = stone
    record = result.stone_weathering
    bpy.ops.ed.undo_push(message="live result")
    first = local_vertices(result)
    record.radius = 3.0
    bpy.ops.ed.undo_push(message="radius 3")
    assert live.wait() == 1
    third = local_vertices(result)
    bpy.ops.ed.undo_push(message="after the preview")
    record.seed = 7
    bpy.ops.ed.undo_push(message="seed 7")
    live.step(float("inf"), force=True)  # its job runs and ends before the timer hears of it ...
    assert live.state(bpy.data.objects["Stone_weathered"]).running.job.wait(60)
    bpy.ops.ed.undo()  # ... and is stale now: it must never land
    bpy.ops.ed.undo()
    result = bpy.data.objects["Stone_weathered"]
    record = result.stone_weathering
    assert record.seed == 0 and record.radius == 3.0
    # That undo step was pushed before its preview landed, so its mesh is radius 1.5's: one re-run, and no
    # swap of the stale seed-7 mesh before it.
    assert live.wait() == 1
    assert same_mesh(result, third)
    bpy.ops.ed.undo()  # back to before radius 3: the file's own mesh, which is current
    result = bpy.data.objects["Stone_weathered"]
    assert result.stone_weathering.radius == 1.5
    assert live.wait() == 0
    assert same_mesh(result, first)
    bpy.ops.ed.redo()
    bpy.ops.ed.redo()
    result = bpy.data.objects["Stone_weathered"]
    live.wait()
    assert result.stone_weathering.radius == 3.0
    assert same_mesh(result, third)


def test_a_saved_file_keeps_its_live_results_live(ext, live, stone, tmp_path):
    source, result = stone
    path = str(tmp_path / "live.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    saved = local_vertices(result)
    bpy.ops.wm.read_homefile(app_template="")
    bpy.ops.wm.open_mainfile(filepath=path)
    result, source = bpy.data.objects["Stone_weathered"], bpy.data.objects["Stone"]
    assert live.wait() == 0 and same_mesh(result, saved)  # current as saved: nothing runs
    result.stone_weathering.radius = 2.5
    assert live.wait() == 1
    assert same_mesh(result, reference(ext, source, result.stone_weathering, PREVIEW))


def test_deleting_the_source_stops_its_job_and_keeps_the_mesh(ext, live, stone):
    source, result = stone
    record = result.stone_weathering
    before = local_vertices(result)
    record.radius = 2.5
    live.step(float("inf"), force=True)
    job = live.state(result).running.job
    bpy.data.objects.remove(source)
    assert live.wait() == 0
    assert job.wait(10) and job.cancelled
    assert live.state(result).running is None and same_mesh(result, before)
    assert record.live_source is None


def test_deleting_the_source_from_the_scene_stops_following(ext, live, stone, select):
    source, result = stone
    before = local_vertices(result)
    select(source)
    bpy.ops.object.delete()  # the result's pointer keeps it in the file, in no scene
    result.stone_weathering.radius = 2.5
    assert live.wait() == 0 and same_mesh(result, before)


def test_deleting_the_result_stops_its_job(ext, live, stone):
    source, result = stone
    result.stone_weathering.radius = 2.5
    live.step(float("inf"), force=True)
    job = live.state(result).running.job
    uid = result.session_uid
    bpy.data.objects.remove(result)
    live.wait()
    assert job.wait(10) and job.cancelled  # killed (or stopped before its process started)
    assert uid not in live._states  # noqa: SLF001 — nothing is followed any more


def test_several_live_results_each_have_their_own_bounded_jobs(ext, live, settings, select):
    settings.resolution = FULL
    results = []
    for k in range(3):
        bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2, location=(3.0 * k, 0.0, 0.0))
        select(bpy.context.active_object)
        bpy.ops.object.weather_stone(live=True, preview_resolution=PREVIEW)
        results.append(bpy.context.active_object)
    for result in results:
        result.stone_weathering.seed = 5
    live.step(float("inf"), force=True)
    assert live.running_count() == min(3, live.MAX_RUNNING)
    assert all(live.state(r).running is not None or live.state(r).queued is not None for r in results)
    assert live.wait() == 3
    for result in results:
        assert same_mesh(result, reference(ext, result.stone_weathering.live_source, result.stone_weathering,
                                           PREVIEW))


def test_live_off_keeps_the_last_mesh(ext, live, stone):
    source, result = stone
    record = result.stone_weathering
    record.radius = 2.5
    live.wait()
    kept = local_vertices(result)
    record.live = False
    record.radius = 3.5
    source.location.x += 1.0
    assert live.wait() == 0
    assert same_mesh(result, kept)
    record.live = True  # on again: it catches up with what changed meanwhile
    assert live.wait() == 1
    assert same_mesh(result, reference(ext, source, record, PREVIEW))


def test_weather_full_makes_the_full_resolution_mesh(ext, live, stone, select):
    source, result = stone
    record = result.stone_weathering
    record.radius = 2.5
    live.wait()
    select(result)
    assert bpy.ops.object.weather_stone_full() == {'FINISHED'}
    assert record.live_resolution == FULL
    assert same_mesh(result, reference(ext, source, record, FULL))
    assert live.wait() == 0  # the full mesh is current: no preview replaces it


def test_a_render_uses_the_full_resolution(ext, live, stone, tmp_path):
    source, result = stone
    record = result.stone_weathering
    record.radius = 2.5
    live.wait()
    assert record.live_resolution == PREVIEW
    scene = bpy.context.scene
    scene.render.engine = 'CYCLES'
    scene.cycles.samples = 1
    scene.cycles.device = 'CPU'
    scene.render.resolution_x = scene.render.resolution_y = 8
    scene.render.filepath = str(tmp_path / "frame.png")
    bpy.ops.render.render(write_still=True)
    assert record.live_resolution == FULL
    full = reference(ext, source, record, FULL)
    assert same_mesh(result, full)
    assert live.wait() == 0 and same_mesh(result, full)
    bpy.ops.render.render(write_still=True)  # nothing changed: the last full run is kept
    assert same_mesh(result, full)


def test_a_render_in_a_job_thread_has_the_main_thread_make_the_full_mesh(ext, live, stone):
    """F12 calls render_pre from its render job's thread while the window draws: the full mesh is made by
    the live timer on the main thread (here tick called as Blender's timer would), and the render's thread
    waits for it."""
    import threading

    source, result = stone
    record = result.stone_weathering
    record.seed = 8
    live.wait()
    assert record.live_resolution == PREVIEW
    threads, apply = [], live.apply

    def spy(obj, run):
        threads.append(threading.current_thread() is threading.main_thread())
        return apply(obj, run)

    live.apply = spy
    try:
        render = threading.Thread(target=live.on_render_pre, args=(bpy.context.scene,))
        render.start()
        deadline = time.monotonic() + 60
        while render.is_alive() and time.monotonic() < deadline:
            live.tick()
            time.sleep(0.01)
        render.join(1)
    finally:
        live.apply = apply
    assert not render.is_alive()
    assert threads == [True]  # one full mesh, written on the main thread
    assert record.live_resolution == FULL
    assert same_mesh(result, reference(ext, source, record, FULL))


def test_the_wait_operator_does_the_updates(ext, live, stone):
    source, result = stone
    result.stone_weathering.radius = 2.5
    assert bpy.ops.object.weather_stone_live_wait() == {'FINISHED'}
    assert result.stone_weathering.live_resolution == PREVIEW


def test_a_failing_update_is_one_line_and_keeps_the_mesh(ext, live, stone):
    source, result = stone
    before = local_vertices(result)
    result.stone_weathering.mask = "No Such Group"
    with pytest.raises(ext.core.errors.WeatheringError, match="Stone"):
        live.wait()
    assert same_mesh(result, before)


class Recorder:
    """Stands in for a UILayout (no window here): the settings drawn (holder, name) and the operators."""

    def __init__(self, drawn=None, operators=None):
        self.drawn = [] if drawn is None else drawn
        self.operators = [] if operators is None else operators

    def prop(self, holder, name, **_kw):
        self.drawn.append((holder, name))

    def operator(self, idname, **_kw):
        self.operators.append(idname)
        return Recorder(self.drawn, self.operators)

    def panel(self, *_args, **_kw):
        return self, self

    def __getattr__(self, _name):
        return lambda *_a, **_kw: Recorder(self.drawn, self.operators)


def test_the_panel_shows_an_active_live_results_own_settings(ext, live, stone, select):
    source, result = stone
    select(result)
    layout = Recorder()
    bpy.types.VIEW3D_PT_stone_weathering.draw(type("Panel", (), {"layout": layout})(), bpy.context)
    record, scene = result.stone_weathering, bpy.context.scene.stone_weathering
    mine = {name for holder, name in layout.drawn if holder == record}
    assert {"live", "preview_resolution", "resolution", "radius", "seed", "material_source"} <= mine
    assert not [name for holder, name in layout.drawn if holder == scene]  # like a modifier's panel
    assert "object.weather_stone_full" in layout.operators
    assert "object.weather_stone" not in layout.operators
    select(source)  # the source is no live result: the scene's settings and Weather Stone again
    layout = Recorder()
    bpy.types.VIEW3D_PT_stone_weathering.draw(type("Panel", (), {"layout": layout})(), bpy.context)
    assert "object.weather_stone" in layout.operators
    assert {name for holder, name in layout.drawn if holder == scene} >= {"live", "resolution"}


def face_materials(obj):
    values = np.empty(len(obj.data.polygons), dtype=np.int32)
    obj.data.polygons.foreach_get("material_index", values)
    return values


def test_a_moved_live_result_keeps_its_sources_materials_where_the_source_has_them(ext, live, settings, select):
    """Materials: Source on a preview: each face takes its nearest source face's slot, found in the source's
    space wherever the artist moved the result (the one-shot operator's result sits on the source)."""
    settings.resolution = FULL
    settings.materials = 'SOURCE'
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2)
    source = bpy.context.active_object
    for name in ("Left", "Right"):
        source.data.materials.append(bpy.data.materials.new(name))
    for polygon in source.data.polygons:
        polygon.material_index = 1 if polygon.center.x > 0 else 0
    select(source)
    bpy.ops.object.weather_stone(live=True, preview_resolution=PREVIEW)
    result = bpy.data.objects[source.name + "_weathered"]
    result.location.x = 5.0
    result.stone_weathering.seed = 3
    assert live.wait() == 1
    record = result.stone_weathering
    ext.operators.properties.copy_settings(record, bpy.context.scene.stone_weathering)
    (made,) = ext.operators.weather_stone.weather_objects(bpy.context, [source], resolution=PREVIEW, live=False)
    assert [m.name for m in result.data.materials] == ["Left", "Right"]
    assert set(face_materials(made)) == {0, 1}
    np.testing.assert_array_equal(face_materials(result), face_materials(made))


def test_turning_the_weather_object_reweathers(ext, live, stone):
    source, result = stone
    record = result.stone_weathering
    record.exposure_strength = 1.0
    record.exposure_object = "Light"
    assert live.wait() == 1
    before = local_vertices(result)
    bpy.data.objects["Light"].rotation_euler = (2.5, 0.0, 0.0)  # the weather now comes from below
    assert live.wait() == 1
    assert not same_mesh(result, before)
    assert same_mesh(result, reference(ext, source, record, PREVIEW))


def uv_corners(obj, name):
    layer = obj.data.uv_layers[name]
    values = np.empty(len(obj.data.loops) * 2, dtype=np.float32)
    layer.uv.foreach_get("vector", values)
    return values.reshape(-1, 2)


def test_a_full_resolution_swap_carries_uvs_and_attributes_mapped_in_its_job(ext, live, settings, select):
    """At a Preview Resolution equal to the Resolution every swap is a full mesh and takes the source's UV
    map and point attributes, mapped in the job's child process (the main thread only writes them): the same
    UVs and values as the one-shot operator's, which maps the mesh it wrote. The source is mirrored, so the
    child must map the corners in the winding the mirrored mesh is written with."""
    settings.resolution = PREVIEW
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2)  # with its UV map "UVMap"
    source = bpy.context.active_object
    source.scale = (-1.0, 1.0, 1.3)
    height = source.data.attributes.new("height", 'FLOAT', 'POINT')
    height.data.foreach_set("value", np.array([v.co.z for v in source.data.vertices], np.float32))
    select(source)
    bpy.ops.object.weather_stone(live=True, preview_resolution=PREVIEW)
    result = bpy.data.objects[source.name + "_weathered"]
    record = result.stone_weathering
    record.seed = 5
    assert live.wait() == 1
    run_carried = {"UVMap", "height"} <= set(result.data.attributes.keys()) | set(result.data.uv_layers.keys())
    assert run_carried and record.live_resolution == PREVIEW == record.resolution
    ext.operators.properties.copy_settings(record, bpy.context.scene.stone_weathering)
    (made,) = ext.operators.weather_stone.weather_objects(bpy.context, [source], resolution=PREVIEW, live=False)
    np.testing.assert_array_equal(local_vertices(result), local_vertices(made))
    np.testing.assert_array_equal(uv_corners(result, "UVMap"), uv_corners(made, "UVMap"))
    np.testing.assert_array_equal(ext.operators.mesh_io.read_attribute(result.data, "height"),
                                  ext.operators.mesh_io.read_attribute(made.data, "height"))
    assert result.data.uv_layers.active.name == "UVMap"


def test_a_preview_below_the_resolution_takes_no_uv_map(ext, live, stone):
    # A preview takes only the source's materials (its UV maps and attributes are not even read).
    source, result = stone
    assert "UVMap" in source.data.uv_layers and "UVMap" in result.data.uv_layers  # the operator's full run
    result.stone_weathering.seed = 4
    assert live.wait() == 1
    assert result.stone_weathering.live_resolution == PREVIEW and len(result.data.uv_layers) == 0


def test_escape_in_weather_fulls_modal_loop_keeps_the_mesh_it_had(ext, live, stone, select):
    # The window's path of Weather Full (the bpy module has no window, so the operator's own invoke and
    # modal methods run on a stand-in instance): Esc while the child weathers kills it, the result keeps
    # its preview mesh, and the live result is no longer held.
    from types import MethodType, SimpleNamespace

    source, result = stone
    record = result.stone_weathering
    record.resolution, record.iterations = 160, 3  # long enough to be at work when Esc comes
    live.wait()
    kept = local_vertices(result)
    select(result)
    cls = ext.operators.live_ops.OBJECT_OT_weather_stone_full
    reports = []
    op = SimpleNamespace(report=lambda kind, message: reports.append((set(kind), message)), _timer=None)
    for name in ("_prepare", "_status", "_stop", "_finished", "job_event"):
        setattr(op, name, MethodType(getattr(cls, name), op))
    obj, run = op._prepare(bpy.context)
    op._run, op._cancelling = run, False
    live.hold(obj, True)
    run.job.start()
    deadline = time.monotonic() + 60
    while run.job.fraction == 0.0 and time.monotonic() < deadline:  # the child is at work
        time.sleep(0.01)

    def modal(event_type, value='NOTHING'):
        return cls.modal(op, bpy.context, SimpleNamespace(type=event_type, value=value))

    assert modal('TIMER') == {'RUNNING_MODAL'} and not run.job.done
    process = run.job._process
    assert process is not None and process.poll() is None
    assert modal('ESC', 'PRESS') == {'CANCELLED'}
    assert run.job.cancelled and run.job.wait(5)
    assert reports == [({'INFO'}, "Weather Full cancelled; the result keeps the mesh it had")]
    assert same_mesh(result, kept) and record.live_resolution == PREVIEW
    # Not held any more: a change re-weathers it at the preview resolution again.
    record.seed += 1
    assert live.wait(timeout=30) == 1  # a result still held would wait for ever
