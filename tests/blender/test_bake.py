"""bpy.ops.object.weather_stone_bake (issue 12): a weathered result baked onto a copy of its source with
Cycles, in the real bpy module. Bakes are stochastic: the checks are shares of texels, not values."""
from __future__ import annotations

import os

import bpy
import numpy as np
import pytest
from PIL import Image, ImageDraw

SIZE = 128


def weathered_cube(select, **props):
    cube = bpy.data.objects["Cube"]
    select(cube)
    props.setdefault("resolution", 64)
    assert bpy.ops.object.weather_stone(**props) == {'FINISHED'}
    return cube, bpy.context.active_object


def pixels(path):
    """A written map as floats in [0, 1], row 0 at the top (as the file stores it)."""
    with Image.open(path) as im:
        a = np.asarray(im)
    return a.astype(np.float64) / (65535.0 if a.dtype == np.uint16 else 255.0)


def load16(path):
    """A 16-bit PNG through Blender (Pillow reads 16-bit RGB as 8 bits): floats, row 0 at the top."""
    image = bpy.data.images.load(path)
    image.colorspace_settings.name = 'Non-Color'
    w, h = image.size
    values = np.empty(w * h * 4, np.float32)
    image.pixels.foreach_get(values)
    bpy.data.images.remove(image)
    return values.reshape(h, w, 4)[::-1, :, :3].astype(np.float64)


def island_mask(obj, size=SIZE, shrink=2):
    """Texels inside the source's UV faces (drawn independently with Pillow), eroded by `shrink` texels
    so the filtered border between an island and the background does not count."""
    mask = Image.new("L", (size, size), 0)
    draw = ImageDraw.Draw(mask)
    uv = obj.data.uv_layers.active.uv
    for poly in obj.data.polygons:
        draw.polygon([(uv[i].vector.x * size, (1 - uv[i].vector.y) * size) for i in poly.loop_indices], fill=255)
    inside = np.asarray(mask) > 0
    from scipy import ndimage

    return ndimage.binary_erosion(inside, iterations=shrink)


def test_the_bake_writes_four_maps_and_a_wired_copy_of_the_source(select, state, tmp_path):
    cube, result = weathered_cube(select)
    before = state()["states"]["Cube"]
    before_result = state()["states"][result.name]
    engine = bpy.context.scene.render.engine
    assert bpy.ops.object.weather_stone_bake(size=SIZE, directory=str(tmp_path)) == {'FINISHED'}
    names = {f"Cube_baked_{k}.png" for k in ("normal", "occlusion", "colour", "depth")}
    assert names <= set(os.listdir(tmp_path))
    for name in names:
        with Image.open(tmp_path / name) as im:
            assert im.size == (SIZE, SIZE)
        head = (tmp_path / name).read_bytes()[:26]
        assert head[24] == (8 if "colour" in name else 16)  # PNG bit depth: data maps in 16 bits

    # The normal map: tangent space, so untouched faces read (0, 0, 1); weathering bent it.
    normal = load16(str(tmp_path / "Cube_baked_normal.png")) * 2 - 1
    inside = island_mask(cube)
    angle = np.degrees(np.arccos(np.clip(normal[..., 2] / np.linalg.norm(normal, axis=-1), -1, 1)))
    assert (angle[inside] > 5).mean() >= 0.02
    # Flat where the depth map says the stone is untouched, bent where it was eaten.
    depth = load16(str(tmp_path / "Cube_baked_depth.png"))[..., 0]
    untouched = inside & (depth < 0.01)
    eaten = inside & (depth > 0.25)
    assert untouched.sum() > 0.2 * inside.sum() and eaten.sum() > 0.02 * inside.sum()
    assert (angle[untouched] < 5).mean() > 0.95
    assert np.median(angle[eaten]) > 10

    # The copy: the source's topology and UVs, a material wired to the four maps; source and result as
    # they were; the scene renders with the engine it had.
    baked = bpy.data.objects["Cube_baked"]
    assert bpy.context.active_object == baked
    src, out = cube.data, baked.data
    assert (len(out.vertices), len(out.polygons), len(out.loops)) == (len(src.vertices), len(src.polygons),
                                                                       len(src.loops))
    a, b = (np.empty(len(m.loops), np.int32) for m in (src, out))
    src.loops.foreach_get("vertex_index", a)
    out.loops.foreach_get("vertex_index", b)
    np.testing.assert_array_equal(a, b)
    assert [layer.name for layer in out.uv_layers] == [layer.name for layer in src.uv_layers]
    assert tuple(baked.matrix_world) == tuple(cube.matrix_world)
    assert state()["states"]["Cube"] == before and state()["states"][result.name] == before_result
    assert bpy.context.scene.render.engine == engine
    (material,) = out.materials
    nodes = material.node_tree.nodes
    files = {os.path.basename(bpy.path.abspath(n.image.filepath)) for n in nodes if n.bl_idname == "ShaderNodeTexImage"}
    assert files == names
    bsdf = next(n for n in nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    normal_map = bsdf.inputs["Normal"].links[0].from_node
    assert normal_map.bl_idname == "ShaderNodeNormalMap" and normal_map.space == 'TANGENT'
    assert normal_map.inputs["Color"].links[0].from_node.image.name == "Cube_baked_normal"
    mix = bsdf.inputs["Base Color"].links[0].from_node
    assert mix.blend_type == 'MULTIPLY'
    fed = {link.from_node.image.name for s in mix.inputs for link in s.links}
    assert fed == {"Cube_baked_colour", "Cube_baked_occlusion"}
    assert any(n.bl_idname == "ShaderNodeMapRange" and n.inputs["Value"].links for n in nodes)  # depth, for masks


def test_the_colour_map_holds_the_mineral_colours(select, tmp_path):
    cube, result = weathered_cube(select, resolution=48)
    assert bpy.ops.object.weather_stone_bake(size=SIZE, directory=str(tmp_path)) == {'FINISHED'}
    colour = pixels(tmp_path / "Cube_baked_colour.png")[..., :3]
    inside = island_mask(cube)
    # The minerals' colours (sRGB in the file). Texels blend the colours of the vertices around them, so
    # each lies within the range the minerals span, and on average they are the stone's average colour.
    minerals = np.array([tuple(m.colour) for m in result.stone_weathering.minerals])
    srgb = np.where(minerals <= 0.0031308, 12.92 * minerals, 1.055 * minerals ** (1 / 2.4) - 0.055)
    texels = colour[inside]
    assert np.all(texels >= srgb.min(axis=0) - 0.03) and np.all(texels <= srgb.max(axis=0) + 0.03)
    vertex = result.data.attributes["mineral_colour"]
    values = np.empty(len(vertex.data) * 4, np.float32)
    vertex.data.foreach_get("color", values)
    mean = values.reshape(-1, 4)[:, :3].mean(axis=0)
    mean_srgb = np.where(mean <= 0.0031308, 12.92 * mean, 1.055 * mean ** (1 / 2.4) - 0.055)
    np.testing.assert_allclose(texels.mean(axis=0), mean_srgb, atol=0.05)
    assert np.ptp(texels, axis=0).max() > 0.05  # the grains show, not one flat colour


def test_a_source_without_uvs_is_refused_unless_smart_uv_project_is_asked_for(select, tmp_path):
    cube, result = weathered_cube(select, resolution=32)
    cube.data.uv_layers.remove(cube.data.uv_layers[0])
    select(result)
    with pytest.raises(RuntimeError, match="no UV map.*Smart UV Project"):
        bpy.ops.object.weather_stone_bake(size=32, directory=str(tmp_path))
    assert "Cube_baked" not in bpy.data.objects and not os.listdir(tmp_path)
    assert bpy.ops.object.weather_stone_bake(size=32, directory=str(tmp_path), smart_uv=True) == {'FINISHED'}
    assert len(bpy.data.objects["Cube_baked"].data.uv_layers) == 1
    assert len(cube.data.uv_layers) == 0  # the source stays as it was


def test_a_deleted_or_replaced_source_and_a_result_without_a_record_are_refused(select, tmp_path):
    cube, result = weathered_cube(select, resolution=32)
    bpy.data.objects.remove(cube)
    bpy.context.view_layer.update()
    select(result)
    with pytest.raises(RuntimeError, match="'Cube', the source of 'Cube_weathered', is gone"):
        bpy.ops.object.weather_stone_bake(size=32, directory=str(tmp_path))
    # Something else now has the source's name: not a mesh.
    bpy.data.objects.new("Cube", bpy.data.curves.new("Cube", 'CURVE'))
    with pytest.raises(RuntimeError, match="not a mesh"):
        bpy.ops.object.weather_stone_bake(size=32, directory=str(tmp_path))
    # An object the operator did not make: the poll says why.
    bpy.ops.mesh.primitive_plane_add()
    assert not bpy.ops.object.weather_stone_bake.poll()
    with pytest.raises(RuntimeError, match="weathered result"):
        bpy.ops.object.weather_stone_bake(size=32, directory=str(tmp_path))


def test_a_result_that_replaced_its_source_has_nothing_to_bake_onto(select, tmp_path):
    cube, result = weathered_cube(select, resolution=32, keep_original=False)
    assert result == cube
    with pytest.raises(RuntimeError, match="Keep Original"):
        bpy.ops.object.weather_stone_bake(size=32, directory=str(tmp_path))


def test_an_unsaved_file_bakes_relative_folders_into_the_working_directory(select, tmp_path, monkeypatch):
    weathered_cube(select, resolution=32)
    monkeypatch.chdir(tmp_path)
    assert not bpy.data.filepath
    assert bpy.ops.object.weather_stone_bake(size=32) == {'FINISHED'}  # the default, //textures/
    assert (tmp_path / "textures" / "Cube_baked_normal.png").is_file()


def test_an_aging_step_bakes_like_the_single_run_it_equals(select, settings, tmp_path):
    # Steps share one place and show one per frame; baking step 2 on frame 1 (step 1 showing) must not let
    # the other steps shade it.
    settings.iterations, settings.resolution, settings.radius = 2, 32, 2.0
    cube = bpy.data.objects["Cube"]
    select(cube)
    assert bpy.ops.object.weather_stone(sequence=True) == {'FINISHED'}
    bpy.context.scene.frame_set(bpy.context.scene.frame_start)
    step = bpy.data.objects["Cube_aging_2"]
    select(step)
    assert bpy.ops.object.weather_stone_bake(size=64, directory=str(tmp_path / "step")) == {'FINISHED'}
    for name in ("Cube_aging_1", "Cube_aging_2"):  # the keyframes still rule
        assert bpy.data.objects[name].animation_data.action is not None
    bpy.context.scene.frame_set(bpy.context.scene.frame_start)
    assert bpy.data.objects["Cube_aging_2"].hide_render and not bpy.data.objects["Cube_aging_1"].hide_render
    for obj in list(bpy.data.objects):
        if obj.name.startswith("Cube_aging") or obj.name.startswith("Cube_baked"):
            bpy.data.objects.remove(obj)
    bpy.context.view_layer.update()
    select(cube)
    assert bpy.ops.object.weather_stone(sequence=False) == {'FINISHED'}
    assert bpy.ops.object.weather_stone_bake(size=64, directory=str(tmp_path / "single")) == {'FINISHED'}
    inside = island_mask(cube, size=64)
    a, b = (load16(str(tmp_path / d / "Cube_baked_occlusion.png"))[..., 0] for d in ("step", "single"))
    assert np.mean(np.abs(a - b)[inside] < 0.1) > 0.95
    n1, n2 = (load16(str(tmp_path / d / "Cube_baked_normal.png")) for d in ("step", "single"))
    assert np.mean(np.abs(n1 - n2).max(axis=-1)[inside] < 0.05) > 0.95


# The UI path (invoke) is modal, one map per Blender bake job. In the bpy module there is no window, so the
# operator's invoke runs execute; these tests drive the same steps (bake_modal.ModalBake over a bake_run.BakeRun)
# with Blender's INVOKE_DEFAULT bake, which without a window bakes at once, or with a stand-in job.

def bake_module(ext):
    return ext.operators.bake


def folder_state(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())} if folder.exists() else None


def everything(state):
    """scene_state plus the node groups (the glTF output group a run may add) and the render settings."""
    scene = bpy.context.scene
    return {**state(), "node_groups": sorted(g.name for g in bpy.data.node_groups),
            "render": (scene.render.engine, scene.cycles.samples, sorted(o.name for o in scene.objects if o.hide_render))}


def modal_run(ext, result, folder, size=32, **kw):
    run = ext.operators.bake_run.BakeRun(bpy.context, result, size=size, directory=str(folder))
    run.begin()
    return ext.operators.bake_modal.ModalBake(run, **kw)


def test_the_modal_steps_write_the_four_maps_as_execute_does(ext, select, tmp_path):
    cube, result = weathered_cube(select, resolution=32)
    modal = modal_run(ext, result, tmp_path)
    states, fractions = [], []
    for _ in range(10):
        states.append(modal.step())
        fractions.append(modal.fraction)
        if states[-1] != 'RUNNING':
            break
    assert states == ['RUNNING'] * 4 + ['FINISHED']
    assert fractions == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert sorted(os.listdir(tmp_path)) == sorted(f"Cube_baked_{k}.png" for k in ("normal", "occlusion", "colour", "depth"))
    baked = bpy.data.objects["Cube_baked"]
    assert modal.done["object"] == baked and bpy.context.active_object == baked
    assert baked.data.materials[0].name == "Cube_baked"
    assert not [m for m in bpy.data.materials if m.name.startswith("Stone Weathering bake")]


@pytest.mark.parametrize("maps_done", [0, 2, 3])
def test_esc_between_maps_leaves_the_scene_and_the_folder_as_they_were(ext, select, state, tmp_path, maps_done):
    cube, result = weathered_cube(select, resolution=32)
    (tmp_path / "Cube_baked_normal.png").write_bytes(b"an earlier run's map")  # must survive a cancelled run
    (tmp_path / "notes.txt").write_text("the artist's")
    before, files = everything(state), folder_state(tmp_path)
    modal = modal_run(ext, result, tmp_path)
    for _ in range(maps_done + 1):
        assert modal.step() == 'RUNNING'
    partial = [name for name in os.listdir(tmp_path) if name.endswith("partial.png")]
    assert len(partial) == maps_done  # the map baked by the last step is saved by the next
    assert bpy.context.active_object.name == "Cube_baked"
    modal.cancel()
    assert modal.message == "cancelling…"
    assert modal.step() == 'CANCELLED'
    assert everything(state) == before
    assert folder_state(tmp_path) == files


def test_a_bake_job_the_artist_stopped_cancels_the_run(ext, select, state, tmp_path):
    # Esc goes to Blender's own bake, which stops its job; object_bake_cancel says so, and the run ends
    # once the job is gone. A folder the run made goes too.
    cube, result = weathered_cube(select, resolution=32)
    before = everything(state)
    running = {"job": False}

    def launch(options):
        running["job"] = True

    folder = tmp_path / "new" / "maps"
    modal = modal_run(ext, result, folder, launch=launch, job_running=lambda: running["job"])
    assert folder.is_dir()
    assert modal.step() == 'RUNNING' and modal.baking == "normal"
    assert modal.step() == 'RUNNING'  # the job still runs
    modal.on_cancel(result)
    assert modal.step() == 'RUNNING'  # stopped, but Blender has not let go of it yet
    running["job"] = False
    assert modal.step() == 'CANCELLED'
    assert everything(state) == before
    assert not (tmp_path / "new").exists()


def test_a_bake_job_that_ended_without_baking_is_an_error_and_changes_nothing(ext, select, state, tmp_path):
    cube, result = weathered_cube(select, resolution=32)
    before = everything(state)
    modal = modal_run(ext, result, tmp_path, launch=lambda options: None, job_running=lambda: False)
    assert modal.step() == 'RUNNING'
    with pytest.raises(Exception, match="ended without baking it"):
        modal.step()
    assert everything(state) == before and not os.listdir(tmp_path)


def test_a_failed_bake_in_execute_leaves_no_file_and_restores_the_selection(ext, select, state, tmp_path, monkeypatch):
    cube, result = weathered_cube(select, resolution=32)
    bpy.data.objects["Light"].select_set(True)  # selection beside the active result
    before = everything(state)
    run_module = ext.operators.bake_run
    calls = []
    real = run_module.BakeRun.save_map

    def save_map(self, key, **kw):
        calls.append(key)
        if len(calls) == 3:
            raise run_module.WeatheringError("disk full")
        return real(self, key, **kw)

    monkeypatch.setattr(run_module.BakeRun, "save_map", save_map)
    with pytest.raises(RuntimeError, match="disk full"):
        bpy.ops.object.weather_stone_bake(size=32, directory=str(tmp_path))
    assert everything(state) == before and not os.listdir(tmp_path)


def test_the_bake_replaces_an_earlier_runs_maps_only_at_the_end(select, tmp_path):
    weathered_cube(select, resolution=32)
    (tmp_path / "Cube_baked_normal.png").write_bytes(b"old")
    assert bpy.ops.object.weather_stone_bake(size=32, directory=str(tmp_path)) == {'FINISHED'}
    assert (tmp_path / "Cube_baked_normal.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(os.listdir(tmp_path)) == sorted(f"Cube_baked_{k}.png" for k in ("normal", "occlusion", "colour", "depth"))
    image = bpy.data.images["Cube_baked_normal"]
    assert bpy.path.abspath(image.filepath) == str(tmp_path / "Cube_baked_normal.png")


def test_while_a_bake_runs_the_button_says_why_it_is_greyed_out_and_the_panel_shows_it(ext, select, tmp_path,
                                                                                         monkeypatch):
    from unittest import mock

    cube, result = weathered_cube(select, resolution=32)
    modal = modal_run(ext, result, tmp_path)
    modal.step()
    bake = bake_module(ext)
    monkeypatch.setattr(bake, "_RUNNING", modal)
    select(result)
    assert not bpy.ops.object.weather_stone_bake.poll()
    with pytest.raises(RuntimeError, match="bake onto the original is running.*Esc"):
        bpy.ops.object.weather_stone_bake(size=32, directory=str(tmp_path))
    layout = mock.MagicMock()
    ext.ui.panel.draw_progress(layout)
    (call,) = layout.progress.call_args_list
    assert call.kwargs["factor"] == 0.0
    assert call.kwargs["text"] == "Baking normal 1/4 (Esc cancels)"
    assert modal.message == "normal map (1 of 4) onto 'Cube_baked'"  # the status bar's
    monkeypatch.setattr(bake, "_RUNNING", None)
    layout = mock.MagicMock()
    ext.ui.panel.draw_progress(layout)
    assert not layout.progress.called
    modal.cancel()
    modal.step()


def test_invoke_without_a_window_bakes_at_once_as_execute_does(ext, select, tmp_path):
    # The menu's call in a background Blender (or a script's INVOKE_DEFAULT): no window to run a modal in.
    weathered_cube(select, resolution=32)
    assert bpy.ops.object.weather_stone_bake('INVOKE_DEFAULT', size=32, directory=str(tmp_path)) == {'FINISHED'}
    assert len(os.listdir(tmp_path)) == 4 and "Cube_baked" in bpy.data.objects
    assert bake_module(ext).running_bake() is None


# --- issue 19: a bake that would find nothing is refused, not reported as a success with blank maps ---

def _delete_faces(obj, keep_share):
    """Delete obj's faces but the first `keep_share` of them (with their vertices)."""
    import bmesh

    mesh = obj.data
    bm = bmesh.new()
    bm.from_mesh(mesh)
    bm.faces.ensure_lookup_table()
    keep = int(len(bm.faces) * keep_share)
    bmesh.ops.delete(bm, geom=list(bm.faces)[keep:], context='FACES')
    bm.to_mesh(mesh)
    bm.free()


def _unrelated_mesh_named_cube(cube):
    bpy.data.objects.remove(cube)
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.5, segments=16, ring_count=8)
    sphere = bpy.context.active_object
    sphere.name = "Cube"
    return sphere


HOSTILE_MOVES = {
    "the result moved": lambda cube, result: setattr(result, "location", (4.0, 0.0, 0.0)),
    "the source moved": lambda cube, result: setattr(cube, "location", (0.0, -3.0, 1.0)),
    "the source's name belongs to an unrelated mesh": lambda cube, result: _unrelated_mesh_named_cube(cube),
    "most of the result deleted": lambda cube, result: _delete_faces(result, 0.1),
    "the result's geometry deleted": lambda cube, result: _delete_faces(result, 0.0),
}


@pytest.mark.parametrize("what", list(HOSTILE_MOVES))
def test_a_result_that_does_not_meet_its_source_is_refused_before_baking(select, state, tmp_path, what):
    # Before issue 19 each of these baked 'Cube_baked' with a normal map of one colour and a depth map of
    # zeros, and reported success.
    cube, result = weathered_cube(select, resolution=32)
    HOSTILE_MOVES[what](cube, result)
    bpy.context.view_layer.update()
    select(result)
    before = everything(state)
    message = "has no faces to bake" if what == "the result's geometry deleted" else "do not meet.*blank"
    with pytest.raises(RuntimeError, match=message) as refused:
        bpy.ops.object.weather_stone_bake(size=32, samples=1, directory=str(tmp_path / "maps"))
    assert len(str(refused.value).strip().splitlines()) == 1
    assert everything(state) == before and not (tmp_path / "maps").exists()


def test_the_reach_check_names_a_moved_transform_or_a_changed_mesh(select, tmp_path):
    cube, result = weathered_cube(select, resolution=32)
    result.location.x += 4
    with pytest.raises(RuntimeError, match="transforms differ.*put it back"):
        bpy.ops.object.weather_stone_bake(size=32, samples=1, directory=str(tmp_path))
    result.location.x -= 4
    _unrelated_mesh_named_cube(cube)
    select(result)
    with pytest.raises(RuntimeError, match="'Cube' is not the mesh 'Cube_weathered' was made from"):
        bpy.ops.object.weather_stone_bake(size=32, samples=1, directory=str(tmp_path))


def test_a_result_moved_a_little_still_bakes(select, tmp_path):
    # Within the cage's reach the rays still find the stone: no refusal for a nudge of a fraction of it.
    cube, result = weathered_cube(select, resolution=32)
    result.location.x += 0.05
    assert bpy.ops.object.weather_stone_bake(size=32, samples=1, directory=str(tmp_path)) == {'FINISHED'}


def test_islands_outside_the_uv_square_bake_nothing_and_are_refused_after_the_bake(select, state, tmp_path):
    # The meshes meet, so the bake runs; but a single image is baked only inside the 0-1 UV square, so
    # every map came out as Blender's clear colour. The check after the bake sees it.
    cube, result = weathered_cube(select, resolution=32)
    uv = cube.data.uv_layers.active.uv
    for corner in uv:
        corner.vector = (corner.vector.x + 2.0, corner.vector.y)
    select(result)
    before = everything(state)
    with pytest.raises(RuntimeError, match="found 'Cube_weathered' for only 0% of the UV islands.*0–1 UV square"):
        bpy.ops.object.weather_stone_bake(size=32, samples=1, directory=str(tmp_path))
    assert everything(state) == before and not os.listdir(tmp_path)


def test_a_good_bake_covers_its_islands(ext, select, tmp_path):
    cube, result = weathered_cube(select, resolution=32)
    done = ext.operators.bake.bake(bpy.context, result, size=64, samples=1, directory=str(tmp_path))
    assert done["covered"] > 0.97
    # The same share from the files, by an island mask drawn independently: texels inside the islands
    # that hold something other than the clear colour in some map.
    inside = island_mask(cube, size=64)
    blank = np.ones((64, 64), dtype=bool)
    for key, clear in (("normal", (0.5, 0.5, 1.0)), ("occlusion", (0, 0, 0)), ("depth", (0, 0, 0))):
        values = load16(done["paths"][key])
        blank &= np.abs(values - np.array(clear)).max(axis=-1) < 1e-3
    assert blank[inside].mean() < 0.03


def _set_uvs(obj, uv_of):
    for corner in obj.data.uv_layers.active.uv:
        corner.vector = uv_of(corner.vector.x, corner.vector.y)


def uv_areas(mesh):
    """Each face's area in the active UV map, by the shoelace formula over its corners."""
    uv = mesh.uv_layers.active.uv
    areas = []
    for poly in mesh.polygons:
        p = [tuple(uv[i].vector) for i in poly.loop_indices]
        areas.append(0.5 * abs(sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(p, p[1:] + p[:1]))))
    return np.array(areas)


DEGENERATE_UVS = {
    "every corner at (0, 0)": lambda u, v: (0.0, 0.0),
    "each island squashed onto a horizontal line": lambda u, v: (u, 0.5),
    "each island squashed onto a slanted line": lambda u, v: (0.1234567 + 0.5 * (u + 0.37 * v),
                                                             0.2 + 0.3141593 * (u + 0.37 * v)),
}


@pytest.mark.parametrize("what", list(DEGENERATE_UVS))
def test_a_uv_map_without_area_is_refused_like_a_missing_one_unless_smart_uv_project_is_on(select, state, tmp_path,
                                                                                             what):
    # Before issue 19 these baked a normal map of one colour without a word.
    cube, result = weathered_cube(select, resolution=32)
    _set_uvs(cube, DEGENERATE_UVS[what])
    assert uv_areas(cube.data).max() < 1e-6
    select(result)
    before = everything(state)
    with pytest.raises(RuntimeError, match="UV map 'UVMap' has no area on 100% .*turn on Smart UV Project"):
        bpy.ops.object.weather_stone_bake(size=32, samples=1, directory=str(tmp_path))
    assert everything(state) == before and not os.listdir(tmp_path)
    source_uvs = [tuple(c.vector) for c in cube.data.uv_layers.active.uv]

    assert bpy.ops.object.weather_stone_bake(size=64, samples=1, directory=str(tmp_path), smart_uv=True) == {'FINISHED'}
    baked = bpy.data.objects["Cube_baked"]
    assert uv_areas(baked.data).sum() > 0.3  # Smart UV Project filled a good part of the square
    assert [tuple(c.vector) for c in cube.data.uv_layers.active.uv] == source_uvs  # the source as it was


def test_a_uv_map_with_a_few_flat_faces_still_bakes(select, tmp_path):
    cube, result = weathered_cube(select, resolution=32)
    uv = cube.data.uv_layers.active.uv
    first = cube.data.polygons[0]
    for i in first.loop_indices:  # one face of six squashed to a point
        uv[i].vector = (0.0, 0.0)
    select(result)
    assert bpy.ops.object.weather_stone_bake(size=32, samples=1, directory=str(tmp_path)) == {'FINISHED'}


def test_a_source_replaced_by_a_later_run_is_refused(select, state, tmp_path):
    # Weathered with Keep Original on, then the source weathered again with it off: 'Cube' is now that
    # run's marching-cubes mesh. Before issue 19 the bake took it for the low-poly without a word.
    cube, result = weathered_cube(select, resolution=32)
    select(cube)
    assert bpy.ops.object.weather_stone(resolution=32, seed=7, keep_original=False) == {'FINISHED'}
    assert cube.stone_weathering.source == "Cube" and len(cube.data.polygons) > 1000
    select(result)
    before = everything(state)
    with pytest.raises(RuntimeError, match="'Cube', the source of 'Cube_weathered', was replaced by a later "
                                           "weathering run .*Keep Original on"):
        bpy.ops.object.weather_stone_bake(size=32, samples=1, directory=str(tmp_path))
    assert everything(state) == before and not os.listdir(tmp_path)


def test_a_result_made_from_an_already_replaced_source_bakes_onto_it(select, tmp_path):
    # The other order: the source's mesh was replaced first and this result made from it afterwards.
    # That is the mesh it was made from, so it bakes (the record's fingerprint tells the two apart).
    cube, _ = weathered_cube(select, resolution=32, keep_original=False)
    select(cube)
    assert bpy.ops.object.weather_stone(resolution=32, seed=7, keep_original=True) == {'FINISHED'}
    result = bpy.context.active_object
    assert result.stone_weathering.source == "Cube" and result != cube
    assert bpy.ops.object.weather_stone_bake(size=32, samples=1, directory=str(tmp_path)) == {'FINISHED'}
    baked = bpy.context.active_object
    assert len(baked.data.polygons) == len(cube.data.polygons)


def _maps_of(obj):
    """The files the baked object's material reads, by map."""
    nodes = obj.data.materials[0].node_tree.nodes
    return {n.name[len("Baked "):]: bpy.path.abspath(n.image.filepath) for n in nodes
            if n.bl_idname == "ShaderNodeTexImage"}


def test_two_bakes_of_one_source_into_one_folder_keep_their_own_maps(select, tmp_path):
    # Two results of one source (different seeds), baked into one folder. Before issue 19 both wrote
    # Cube_normal.png ..., and the first Cube_baked then showed the second's maps.
    cube, first = weathered_cube(select, resolution=32, seed=1)
    select(cube)
    second = weathered_cube(select, resolution=32, seed=2)[1]
    assert first != second
    select(first)
    assert bpy.ops.object.weather_stone_bake(size=32, samples=1, directory=str(tmp_path)) == {'FINISHED'}
    one = bpy.context.active_object
    written = {p: open(p, "rb").read() for p in _maps_of(one).values()}
    select(second)
    assert bpy.ops.object.weather_stone_bake(size=32, samples=1, directory=str(tmp_path)) == {'FINISHED'}
    two = bpy.context.active_object
    assert (one.name, two.name) == ("Cube_baked", "Cube_baked.001")
    keys = ("normal", "occlusion", "colour", "depth")
    assert sorted(os.listdir(tmp_path)) == sorted(f"{n}_{k}.png" for n in (one.name, two.name) for k in keys)
    assert _maps_of(one) == {k: str(tmp_path / f"Cube_baked_{k}.png") for k in keys}
    assert _maps_of(two) == {k: str(tmp_path / f"Cube_baked.001_{k}.png") for k in keys}
    assert {p: open(p, "rb").read() for p in _maps_of(one).values()} == written  # the first's maps untouched
    # Different stones, different normal maps: each object shows its own.
    a, b = (load16(_maps_of(obj)["normal"]) for obj in (one, two))
    assert np.abs(a - b).max() > 0.05


def test_a_bake_passes_over_a_name_whose_maps_a_renamed_copy_still_reads(select, tmp_path):
    cube, result = weathered_cube(select, resolution=32)
    assert bpy.ops.object.weather_stone_bake(size=32, samples=1, directory=str(tmp_path)) == {'FINISHED'}
    rock = bpy.context.active_object
    rock.name = "Rock"  # its maps are still Cube_baked_*.png
    written = {p: open(p, "rb").read() for p in _maps_of(rock).values()}
    select(result)
    assert bpy.ops.object.weather_stone_bake(size=32, samples=1, directory=str(tmp_path)) == {'FINISHED'}
    assert bpy.context.active_object.name == "Cube_baked.001"
    assert {p: open(p, "rb").read() for p in _maps_of(rock).values()} == written
    # Another folder has no maps of that name: the plain name is free there.
    select(result)
    assert bpy.ops.object.weather_stone_bake(size=32, samples=1, directory=str(tmp_path / "other")) == {'FINISHED'}
    assert bpy.context.active_object.name == "Cube_baked"


# --- issue 19 item 14: a Size too big for memory, or out of range, is refused before anything is allocated ---

@pytest.mark.parametrize("size", [100000, 16385, 7, 0, -64])
def test_a_size_out_of_range_is_refused_naming_the_range_not_clamped(select, state, tmp_path, size):
    # Before issue 19 the property clamped 100000 to 16384 without a word, and a 16384 bake then needed
    # some 13 GiB of images alone and failed inside Blender ("Uninitialized image").
    cube, result = weathered_cube(select, resolution=32)
    before = everything(state)
    with pytest.raises(RuntimeError, match=f"Size must be a whole number from 8 to 16384 pixels, got {size}$"):
        bpy.ops.object.weather_stone_bake(size=size, directory=str(tmp_path / "maps"))
    assert everything(state) == before and not (tmp_path / "maps").exists()


def test_a_size_too_big_for_memory_is_refused_naming_the_largest_that_fits(ext, select, state, tmp_path,
                                                                          monkeypatch):
    import re

    cube, result = weathered_cube(select, resolution=32)
    monkeypatch.setenv("STONE_WEATHERING_MEMORY_LIMIT", str(300 * 2 ** 20))
    before = everything(state)
    with pytest.raises(RuntimeError, match=r"Size 2048 would need about 1\.3 GiB for the four maps and Cycles' "
                                           r"bake, but only 300\.0 MiB is available; use Size \d+ or less$") as refused:
        bpy.ops.object.weather_stone_bake(size=2048, samples=1, directory=str(tmp_path / "maps"))
    assert everything(state) == before and not (tmp_path / "maps").exists()
    fits = int(re.search(r"use Size (\d+)", str(refused.value)).group(1))
    assert 256 <= fits < 1024
    # The largest Size named bakes; one more is refused.
    with pytest.raises(RuntimeError, match=f"Size {fits + 1} would need"):
        bpy.ops.object.weather_stone_bake(size=fits + 1, samples=1, directory=str(tmp_path / "maps"))
    assert bpy.ops.object.weather_stone_bake(size=fits, samples=1, directory=str(tmp_path / "maps")) == {'FINISHED'}
    # No limit at all ("inf"): nothing is refused for its size.
    monkeypatch.setenv("STONE_WEATHERING_MEMORY_LIMIT", "inf")
    select(result)
    assert bpy.ops.object.weather_stone_bake(size=64, samples=1, directory=str(tmp_path / "maps")) == {'FINISHED'}


MEASURE_BAKE = """
import json, os, sys, tempfile
sys.path.insert(0, os.getcwd())
import bpy
from scripts import blender_setup

def rss(field):
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) * 1024 for line in status if line.startswith(field + ":"))

bpy.ops.wm.read_homefile(app_template="")
ext = blender_setup.extension_module()
cube = bpy.data.objects["Cube"]
bpy.context.view_layer.objects.active = cube
cube.select_set(True)
assert bpy.ops.object.weather_stone(resolution=32) == {'FINISHED'}
result = bpy.context.active_object
size = int(sys.argv[1])
with open("/proc/self/clear_refs", "w") as clear:
    clear.write("5")  # the peak (VmHWM) from here on
start = rss("VmRSS")
ext.operators.bake.bake(bpy.context, result, size=size, samples=1, directory=tempfile.mkdtemp())
faces = len(result.data.polygons) + len(cube.data.polygons)
print(json.dumps({"peak": rss("VmHWM") - start, "estimate": ext.operators.bake_checks.bake_bytes(size, faces)}))
"""


@pytest.mark.skipif(not os.path.exists("/proc/self/clear_refs"), reason="needs Linux's /proc to reset the peak RSS")
def test_the_memory_estimate_bounds_a_measured_bake_within_a_factor_of_two():
    # The estimate refuses bakes, so it must not be below what a bake really takes, nor far above it
    # (it would refuse bakes that fit). Measured in a fresh process: its peak RSS over the whole bake.
    import json
    import subprocess
    import sys

    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    out = subprocess.run([sys.executable, "-c", MEASURE_BAKE, "1024"], cwd=root, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    measured = json.loads(out.stdout.strip().splitlines()[-1])
    assert measured["peak"] <= measured["estimate"] <= 2 * measured["peak"], measured


def test_the_modal_steps_refuse_a_bake_that_found_nothing_and_leave_nothing(ext, select, state, tmp_path):
    # The menu's path: the check after the last map refuses as execute's does, and the run is undone.
    cube, result = weathered_cube(select, resolution=32)
    _set_uvs(cube, lambda u, v: (u + 2.0, v))
    select(result)
    before, files = everything(state), folder_state(tmp_path)
    modal = modal_run(ext, result, tmp_path)
    states = [modal.step() for _ in range(4)]
    assert states == ['RUNNING'] * 4
    with pytest.raises(ext.core.errors.WeatheringError, match="for only 0% of the UV islands"):
        modal.step()
    assert everything(state) == before and folder_state(tmp_path) == files
