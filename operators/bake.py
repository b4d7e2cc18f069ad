"""``bpy.ops.object.weather_stone_bake``: a weathered result baked onto a copy of its source.

Game and film pipelines want the original low-poly mesh with maps, not a million marching-cubes triangles.
This bakes the active weathered result (the high-poly) with Cycles, selected-to-active, onto
``<source>_baked``, a copy of its source (the record on the result names it), through the source's active
UV map: a tangent-space normal map (16-bit PNG), ambient occlusion, the mineral colour and the weathering
depth as grey (16-bit, 1 = the deepest point, whose depth in world units the material and the report
give). The copy gets a material wired to the maps; the source and the result are left as they were.

Rays start outside the low-poly by the largest weathering depth plus a margin (cage extrusion) and reach
as far again (max ray distance), so the deepest pit is found from wherever the original surface was.

A bake whose rays find nothing is not a success: Blender would write its clear colours (a flat normal map,
zero depth) and say nothing. So before baking the two meshes must meet (``check_reach``: at least half of
the points sampled on each lie within the cage extrusion of the other), and after baking the maps must
hold something for at least half of the texels sampled over the UV islands; otherwise the run is
refused and leaves nothing behind.

Two ways to run the same steps (``BakeRun``): ``execute`` (scripts, ``blender --background``, the file
command's ``--bake``) bakes the four maps one after another in this process and returns when they are
written. ``invoke`` (the menu, the panel's button) is modal: each map is Blender's own bake job
(``bpy.ops.object.bake('INVOKE_DEFAULT')``), which shows its progress in the status bar and stops on Esc;
a timer polls ``bpy.app.is_job_running('OBJECT_BAKE')``, saves the map and starts the next. Esc (or the
job stopped from the status bar) leaves the scene as it was before the operator: no copy, no images or
materials of the run, the high-poly's materials, the selection and the active object restored.

Files are named after the baked object, ``<name>_<key>.png`` (``Cube_baked_normal.png``), so each baked
object has maps of its own: a second bake of the same source makes ``Cube_baked.001`` with
``Cube_baked.001_normal.png`` …, and a name whose maps in that folder an image of the file still reads
(another baked object's, also one renamed since) is passed over. Each map is written under a hidden name
beside its own, ``.<name>_<key>.stone-weathering-partial.png``, and the four are renamed only when all
have been baked, so a cancelled or failed run deletes its partial files and leaves the folder as it found
it, maps of an earlier run included (a folder it had to make is removed again when empty).
"""
from __future__ import annotations

import contextlib
import os

import bpy
import numpy as np
from bpy.props import BoolProperty, IntProperty, StringProperty

from ..core.job import memory
from ..core.errors import WeatheringError
from ..core.job.process import NAVIGATION_EVENTS
from . import mesh_io
from .inputs import memory_budget
from .weather_stone import _redraw_panels, progress_printer

MAPS = ("normal", "occlusion", "colour", "depth")
# Rays start this many voxels beyond the largest depth: a result may stand proud of its original by up
# to a voxel, and the cage of a low-poly is its surface pushed out along smoothed normals.
MARGIN_VOXELS = 2.0
# A bake whose rays find nothing writes Blender's clear colours, which are also what an untouched flat
# face bakes to (flat normal, zero depth): it cannot be told from a good bake by looking at one map.
# So the two meshes must meet before the bake (at least this share of points sampled on each within the
# cage's reach of the other; weathering that wore a fin away or dropped fragments misses a little), and
# after it at least this share of texels sampled on the UV islands must hold something other than the
# clear colour in some map (a few texels on an island's border are filled by the margin, not the rays).
MIN_REACHED = 0.5
MIN_COVERED = 0.5
REACH_SAMPLES = 2048
COVER_SAMPLES = 4096
# What Blender clears each map to before it bakes (tangent normals to a flat (0, 0, 1), the rest black).
CLEAR = {"normal": (0.5, 0.5, 1.0), "occlusion": (0.0, 0.0, 0.0), "colour": (0.0, 0.0, 0.0),
         "depth": (0.0, 0.0, 0.0)}
# The map size (Size): from a script a value out of range is refused, not clamped, so the range is checked
# here rather than by the property (core.options checks the file command's --bake against the same).
MIN_SIZE, MAX_SIZE = 8, 16384
# Memory a bake needs at its peak, refused before anything is allocated. Measured (peak RSS of a whole
# four-map bake in a fresh process, Cycles on the CPU, bpy 5.3 and 4.2, 1024-4096 px): about 240 bytes
# a texel (Blender's pixel arrays for the low- and the high-poly, the bake result, Cycles' render buffers,
# the four images: three float, one byte), 60-120 MiB for the scene and Cycles, and about 240 bytes a
# face of the high-poly (Cycles' copy and BVH); check_reach's arrays of both meshes come before Cycles.
BYTES_PER_TEXEL = 256
BYTES_PER_FACE = 512
BAKE_OVERHEAD = 128 * memory.MIB


def bake_bytes(size: int, faces: int) -> int:
    """About the most memory a bake of `size`² maps from a result and onto a source of `faces` faces
    (together) needs at once."""
    return int(size) ** 2 * BYTES_PER_TEXEL + int(faces) * BYTES_PER_FACE + BAKE_OVERHEAD


def largest_size(budget: int, faces: int) -> int:
    """The largest Size whose bake_bytes fits in `budget` (below MIN_SIZE when none does)."""
    room = budget - int(faces) * BYTES_PER_FACE - BAKE_OVERHEAD
    return int(np.sqrt(room / BYTES_PER_TEXEL)) if room > 0 else 0


def check_size(context, size, faces: int) -> int:
    """`size` as a whole number of pixels, or a WeatheringError: out of range, or too big for memory."""
    if int(size) != size or not MIN_SIZE <= size <= MAX_SIZE:
        raise WeatheringError(f"Size must be a whole number from {MIN_SIZE} to {MAX_SIZE} pixels, got {size}")
    size = int(size)
    budget = memory_budget(context)
    need = bake_bytes(size, faces)
    if budget is not None and need > budget:
        fits = min(largest_size(budget, faces), MAX_SIZE)
        what = (f"use Size {fits} or less" if fits >= MIN_SIZE else
                f"not even Size {MIN_SIZE} fits; close other programs")
        raise WeatheringError(f"Size {size} would need about {memory.format_bytes(need)} for the four maps and "
                              f"Cycles' bake, but only {memory.format_bytes(budget)} is available; {what}")
    return size


# A UV map with no area on more of the surface than this is refused like a missing one (faces with
# none bake into no texel; a few slivers are an unwrap's business, most of the surface is a broken map).
MAX_FLAT_UV = 0.5


def output_directory(directory: str) -> str:
    """The absolute folder `directory` names: relative to the .blend, or, for a file never saved, to the
    current working directory (where a pipeline script runs)."""
    if directory.startswith("//"):
        base = os.path.dirname(bpy.data.filepath) if bpy.data.filepath else os.getcwd()
        directory = os.path.join(base, directory[2:])
    return os.path.abspath(bpy.path.abspath(directory) if not os.path.isabs(directory) else directory)


def bake_reach(max_depth: float, voxel_size: float) -> tuple[float, float]:
    """(cage extrusion, max ray distance) for a result eaten up to `max_depth` below its original."""
    extrusion = float(max_depth) + MARGIN_VOXELS * float(voxel_size)
    return extrusion, 2.0 * extrusion


def check_bake(result, smart_uv: bool = False):
    """The source object of `result`, or a WeatheringError saying why it cannot be baked."""
    if result is None:
        raise WeatheringError("Select a weathered result to bake")
    record = result.stone_weathering
    if not record.source:
        raise WeatheringError(f"'{result.name}' was not made by Weather Stone (it has no record of its source); "
                              "select a weathered result")
    if result.type != 'MESH' or mesh_io.DEPTH_ATTRIBUTE not in result.data.attributes:
        raise WeatheringError(f"'{result.name}' has no weathering depth; weather its source again")
    source = bpy.data.objects.get(record.source)
    if source is None:
        raise WeatheringError(f"'{record.source}', the source of '{result.name}', is gone (deleted or renamed); "
                              "bring it back, or weather a mesh again to bake onto it")
    if source == result:
        raise WeatheringError(f"'{result.name}' replaced its source's mesh (Keep Original was off): there is no "
                              "original left to bake onto; weather with Keep Original on")
    if source.type != 'MESH':
        raise WeatheringError(f"'{source.name}', the source of '{result.name}', is a {source.type.lower()}, "
                              "not a mesh; bake onto a mesh")
    # A run with Keep Original off leaves its result in the source object under the source's name, its
    # record naming itself: a source like that is the original only if this result was made from it.
    if source.stone_weathering.source == source.name and record.source_mesh != mesh_io.mesh_identity(source.data):
        raise WeatheringError(
            f"'{source.name}', the source of '{result.name}', was replaced by a later weathering run (Keep Original "
            f"off): its mesh is that run's result now, not the mesh '{result.name}' was made from; undo that run, "
            f"or weather the original again with Keep Original on to bake onto it")
    if len(source.data.polygons) == 0:
        raise WeatheringError(f"'{source.name}' has no faces to bake onto")
    if len(result.data.polygons) == 0:
        raise WeatheringError(f"'{result.name}' has no faces to bake (its geometry was deleted); weather "
                              f"'{source.name}' again")
    if not source.data.uv_layers and not smart_uv:
        raise WeatheringError(f"'{source.name}' has no UV map to bake into; unwrap it, or turn on Smart UV "
                              "Project to unwrap the baked copy (the source stays as it is)")
    flat = uv_without_area(source.data)
    if flat > MAX_FLAT_UV and not smart_uv:
        raise WeatheringError(
            f"'{source.name}''s UV map '{source.data.uv_layers.active.name}' has no area on {100 * flat:.0f}% of its "
            "surface (the faces' UV corners meet at a point or lie on a line), so nothing can be baked there; "
            "unwrap it, or turn on Smart UV Project to unwrap the baked copy (the source stays as it is)")
    return source


def uv_without_area(mesh) -> float:
    """The share of `mesh`'s surface whose faces have no area in its active UV map (0 with no UV map).

    A face counts when its UV area is below a millionth of its UV perimeter squared: corners at one point
    or on one line, to the rounding of single-precision UVs, whatever the face's size."""
    layer = mesh.uv_layers.active
    if layer is None or not len(mesh.polygons):
        return 0.0
    uv = np.empty(len(mesh.loops) * 2, np.float32)
    layer.uv.foreach_get("vector", uv)
    uv = uv.reshape(-1, 2).astype(np.float64)
    start, total = (np.empty(len(mesh.polygons), np.int32) for _ in range(2))
    mesh.polygons.foreach_get("loop_start", start)
    mesh.polygons.foreach_get("loop_total", total)
    area3d = np.empty(len(mesh.polygons), np.float32)
    mesh.polygons.foreach_get("area", area3d)
    face = np.repeat(np.arange(len(start)), total)
    following = np.arange(len(uv)) + 1
    following[start + total - 1] = start
    step = uv[following] - uv
    cross = uv[:, 0] * uv[following, 1] - uv[following, 0] * uv[:, 1]
    area = 0.5 * np.abs(np.bincount(face, cross, minlength=len(start)))
    perimeter = np.bincount(face, np.hypot(step[:, 0], step[:, 1]), minlength=len(start))
    flat = area <= 1e-6 * perimeter ** 2
    weight = area3d.astype(np.float64) if area3d.sum() > 0 else np.ones(len(start))
    return float(weight[flat].sum() / weight.sum())


def _voxel_size(result, source) -> float:
    """The voxel size the result was made at: its source's longest side over the recorded resolution."""
    corners = np.array([tuple(source.matrix_world @ _vector(c)) for c in source.bound_box])
    return float(np.max(corners.max(axis=0) - corners.min(axis=0))) / max(int(result.stone_weathering.resolution), 1)


def _vector(c):
    from mathutils import Vector

    return Vector(c)


def _surface_points(vertices, triangles, count: int, rng) -> np.ndarray:
    """`count` points on a triangle mesh, spread by area."""
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    if not len(area) or not area.sum() > 0:
        return np.empty((0, 3))
    pick = rng.choice(len(area), size=count, p=area / area.sum())
    root, t = np.sqrt(rng.random(count))[:, None], rng.random(count)[:, None]
    return (1 - root) * a[pick] + root * (1 - t) * b[pick] + root * t * c[pick]


def _share_within(points: np.ndarray, vertices, triangles, distance: float) -> float:
    """The share of `points` within `distance` of a triangle mesh, exactly.

    A point is within `distance` of a triangle only if within `distance` plus the triangle's radius
    (centre to farthest corner) of its centre, so the triangles are grouped by radius (doubling), each
    group with a tree of its centres: a point's few nearest centres answer almost every point, and those
    whose nearest few are all in reach but none near are searched over every centre in reach."""
    from scipy.spatial import cKDTree

    from ..core.surface.triangles import closest_on_triangles

    if not len(points) or not len(triangles):
        return 0.0
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    centre = (a + b + c) / 3.0
    radius = np.sqrt(np.max([np.einsum("ij,ij->i", x - centre, x - centre) for x in (a, b, c)], axis=0))
    group = np.floor(np.log2(np.maximum(radius / max(distance, 1e-30), 1.0))).astype(np.int64)
    near = np.zeros(len(points), dtype=bool)

    def close(p, tri):
        closest, _ = closest_on_triangles(p, a[tri], b[tri], c[tri])
        return np.linalg.norm(closest - p, axis=1) <= distance

    for g in np.unique(group):
        todo = np.flatnonzero(~near)
        if not len(todo):
            break
        members = np.flatnonzero(group == g)
        reach = distance + float(radius[members].max())
        tree = cKDTree(centre[members])
        k = min(8, len(members))
        _, index = tree.query(points[todo], k=k, distance_upper_bound=reach)
        index = index.reshape(len(todo), k)
        valid = index < len(members)
        rows, cols = np.nonzero(valid)
        hit = close(points[todo[rows]], members[index[rows, cols]])
        near[todo[rows[hit]]] = True
        if k < len(members):
            for i in todo[valid.all(axis=1) & ~near[todo]]:
                candidates = members[tree.query_ball_point(points[i], reach)]
                near[i] = bool(close(np.repeat(points[i][None], len(candidates), axis=0), candidates).any())
    return float(near.mean())


def check_reach(context, result, source, extrusion: float) -> None:
    """Refuse, before anything is baked, a result and a source that do not meet within the cage: the
    rays would find nothing (the result or the source moved, the name now another mesh's, geometry
    deleted) and every map would come out blank."""
    depsgraph = context.evaluated_depsgraph_get()
    rng = np.random.default_rng(0)
    low, high = mesh_io.world_mesh(source, depsgraph), mesh_io.world_mesh(result, depsgraph)
    low_share = _share_within(_surface_points(*low, REACH_SAMPLES, rng), *high, extrusion)
    high_share = _share_within(_surface_points(*high, REACH_SAMPLES, rng), *low, extrusion)
    if min(low_share, high_share) >= MIN_REACHED:
        return
    if not np.allclose(np.array(result.matrix_world), np.array(source.matrix_world), atol=1e-5):
        why = ("their transforms differ: one of them was moved, rotated or scaled after weathering; put it back "
               f"(a result is made where its source is), or weather '{source.name}' again")
    else:
        why = (f"'{source.name}' is not the mesh '{result.name}' was made from (its mesh changed, or the name now "
               f"belongs to another object); weather '{source.name}' again")
    raise WeatheringError(
        f"'{result.name}' and its source '{source.name}' do not meet: only {100 * low_share:.0f}% of "
        f"'{source.name}' and {100 * high_share:.0f}% of '{result.name}' lie within the bake's reach "
        f"({extrusion:.3g}) of the other, so the maps would be blank; {why}")


def island_texels(mesh, uv_map: str, size: int, count: int, rng) -> np.ndarray:
    """Indices into a `size`² image's pixels of `count` texels sampled over `mesh`'s UV faces, by UV
    area; -1 for a sample outside the 0–1 square, which a bake into one image never writes."""
    layer = mesh.uv_layers[uv_map]
    mesh.calc_loop_triangles()
    uv = np.empty(len(mesh.loops) * 2, np.float32)
    layer.uv.foreach_get("vector", uv)
    uv = uv.reshape(-1, 2).astype(np.float64)
    loops = np.empty(len(mesh.loop_triangles) * 3, np.int32)
    mesh.loop_triangles.foreach_get("loops", loops)
    a, b, c = (uv[loops.reshape(-1, 3)[:, k]] for k in range(3))
    area = 0.5 * np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1]))
    if not len(area) or not area.sum() > 0:
        return np.full(0, -1, np.int64)
    pick = rng.choice(len(area), size=count, p=area / area.sum())
    root, t = np.sqrt(rng.random(count))[:, None], rng.random(count)[:, None]
    point = (1 - root) * a[pick] + root * (1 - t) * b[pick] + root * t * c[pick]
    texel = np.floor(point * size).astype(np.int64)
    inside = np.all((texel >= 0) & (texel < size), axis=1)
    return np.where(inside, texel[:, 1] * size + texel[:, 0], -1)


def baked_texels(image, texels: np.ndarray, clear) -> np.ndarray:
    """Which of `texels` (island_texels) the bake wrote into `image`: anything but its clear colour."""
    size = image.size[0] * image.size[1]
    pixels = np.empty(size * 4, np.float32)
    image.pixels.foreach_get(pixels)
    rgb = pixels.reshape(-1, 4)[np.maximum(texels, 0), :3]
    del pixels
    return (np.abs(rgb - np.asarray(clear, np.float32)).max(axis=1) > 1e-4) & (texels >= 0)


def map_path(folder: str, name: str, key: str) -> str:
    """Where the `key` map of the baked object `name` is written: named after the baked object, so each
    baked object has files of its own."""
    return os.path.join(folder, f"{name}_{key}.png")


def baked_name(source, folder: str) -> str:
    """The name for the copy a bake of `source` makes: ``<source>_baked``, or ``<source>_baked.001`` … when
    an object has that name or an image in this file reads a map of that name in `folder` (another baked
    object's maps, also one renamed since), so a bake never overwrites maps that something else uses."""
    used = set()
    for image in bpy.data.images:
        if image.users and image.source == 'FILE' and image.filepath_raw:
            used.add(os.path.normcase(os.path.abspath(bpy.path.abspath(image.filepath_raw, library=image.library))))
    base = f"{source.name}_baked"
    for n in range(1_000_000):
        name = base if n == 0 else f"{base}.{n:03d}"
        if name in bpy.data.objects:
            continue
        if not any(os.path.normcase(os.path.abspath(map_path(folder, name, key))) in used for key in MAPS):
            return name
    raise WeatheringError(f"no free name for a baked copy of '{source.name}'; rename or delete its earlier copies")


def baked_copy(context, source, smart_uv: bool, name: str):
    """`name` (``<source>_baked``): the source object and mesh copied (modifiers, transform, UV maps), in its
    collection, with no material yet; unwrapped with Smart UV Project when it has no UV map or one with no
    area (only with smart_uv; check_bake refuses those otherwise)."""
    copy = source.copy()
    copy.data = source.data.copy()
    copy.name = copy.data.name = name
    copy.animation_data_clear()
    in_scene = set(context.scene.collection.children_recursive)
    collection = next((c for c in source.users_collection if c.library is None and c in in_scene),
                      context.scene.collection)
    collection.objects.link(copy)
    copy.data.materials.clear()
    if not copy.data.uv_layers or smart_uv and uv_without_area(copy.data) > MAX_FLAT_UV:
        _smart_uv(context, copy)
    return copy


def _smart_uv(context, obj):
    selected = list(context.selected_objects)
    active = context.view_layer.objects.active
    for other in selected:
        other.select_set(False)
    obj.select_set(True)
    context.view_layer.objects.active = obj
    try:
        bpy.ops.object.mode_set(mode='EDIT')
        bpy.ops.mesh.select_all(action='SELECT')
        bpy.ops.uv.smart_project(island_margin=0.02)
    finally:
        bpy.ops.object.mode_set(mode='OBJECT')
        obj.select_set(False)
        for other in selected:
            other.select_set(True)
        context.view_layer.objects.active = active


def _new_image(name: str, size: int, colour: bool):
    """The colour map in 8-bit sRGB; data maps (normal, occlusion, depth) as float, written as 16-bit PNGs."""
    image = bpy.data.images.get(name)
    if image is not None and image.users == 0:
        bpy.data.images.remove(image)
    image = bpy.data.images.new(name, size, size, alpha=False, float_buffer=not colour)
    image.colorspace_settings.name = 'sRGB' if colour else 'Non-Color'
    return image


def _nodes(material):
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    tree = material.node_tree
    tree.nodes.clear()
    return tree.nodes, tree.links


def _socket(sockets, identifier):
    return next(s for s in sockets if s.identifier == identifier)


def baked_material(name: str, images: dict, uv_map: str, max_depth: float):
    """Principled BSDF with base colour = colour × occlusion and the normal map through a Normal Map node
    on `uv_map`; the depth map feeds a Map Range (0–1 → 0–max_depth world units) labelled for masks."""
    material = bpy.data.materials.new(name)
    nodes, links = _nodes(material)
    output = nodes.new("ShaderNodeOutputMaterial")
    output.location = (700, 0)
    bsdf = nodes.new("ShaderNodeBsdfPrincipled")
    bsdf.location = (400, 0)
    _socket(bsdf.inputs, "Roughness").default_value = 0.85
    links.new(_socket(bsdf.outputs, "BSDF"), _socket(output.inputs, "Surface"))
    uv = nodes.new("ShaderNodeUVMap")
    uv.uv_map = uv_map
    uv.location = (-900, 0)
    textures = {}
    for row, key in enumerate(MAPS):
        node = nodes.new("ShaderNodeTexImage")
        node.name = node.label = f"Baked {key}"
        node.image = images[key]
        node.location = (-600, 300 - 280 * row)
        links.new(_socket(uv.outputs, "UV"), _socket(node.inputs, "Vector"))
        textures[key] = node
    shade = nodes.new("ShaderNodeMix")
    shade.data_type = 'RGBA'
    shade.blend_type = 'MULTIPLY'
    shade.name = shade.label = "Colour × occlusion"
    shade.location = (-250, 300)
    _socket(shade.inputs, "Factor_Float").default_value = 1.0
    links.new(_socket(textures["colour"].outputs, "Color"), _socket(shade.inputs, "A_Color"))
    links.new(_socket(textures["occlusion"].outputs, "Color"), _socket(shade.inputs, "B_Color"))
    links.new(_socket(shade.outputs, "Result_Color"), _socket(bsdf.inputs, "Base Color"))
    normal = nodes.new("ShaderNodeNormalMap")
    normal.space = 'TANGENT'
    normal.uv_map = uv_map
    normal.location = (-250, -300)
    links.new(_socket(textures["normal"].outputs, "Color"), _socket(normal.inputs, "Color"))
    links.new(_socket(normal.outputs, "Normal"), _socket(bsdf.inputs, "Normal"))
    depth = nodes.new("ShaderNodeMapRange")
    depth.name = depth.label = f"Weathering depth (0 to {max_depth:.4g} world units)"
    depth.location = (-250, -650)
    _socket(depth.inputs, "To Max").default_value = float(max_depth)
    links.new(_socket(textures["depth"].outputs, "Color"), _socket(depth.inputs, "Value"))
    # glTF keeps occlusion as a map of its own (the exporter reads a "glTF Material Output" group's
    # Occlusion input), so an exported asset shades colour × occlusion as the material here does.
    gltf = nodes.new("ShaderNodeGroup")
    gltf.node_tree = _gltf_output_group()
    gltf.location = (400, -500)
    split = nodes.new("ShaderNodeSeparateColor")
    split.location = (100, -500)
    links.new(_socket(textures["occlusion"].outputs, "Color"), _socket(split.inputs, "Color"))
    links.new(_socket(split.outputs, "Red"), gltf.inputs["Occlusion"])
    material["weathering_depth_max"] = float(max_depth)  # for scripts that read the depth map
    return material


_GLTF_GROUP = "glTF Material Output"


def _gltf_output_group():
    """The node group Blender's glTF exporter looks for by name to find the occlusion map."""
    group = bpy.data.node_groups.get(_GLTF_GROUP)
    if group is None:
        group = bpy.data.node_groups.new(_GLTF_GROUP, "ShaderNodeTree")
    if "Occlusion" not in group.interface.items_tree:
        group.interface.new_socket("Occlusion", in_out='INPUT', socket_type='NodeSocketFloat')
    return group


def _emission_material(name: str, attribute: str, scale: float = 1.0):
    """What the high-poly shows while a map is baked: an attribute as emission (EMIT bakes), or plain
    diffuse when attribute is empty (the normal and occlusion bakes read geometry only, not the shader's
    bump)."""
    material = bpy.data.materials.new(name)
    nodes, links = _nodes(material)
    output = nodes.new("ShaderNodeOutputMaterial")
    if not attribute:
        diffuse = nodes.new("ShaderNodeBsdfDiffuse")
        links.new(_socket(diffuse.outputs, "BSDF"), _socket(output.inputs, "Surface"))
        return material
    read = nodes.new("ShaderNodeAttribute")
    read.attribute_type = 'GEOMETRY'
    read.attribute_name = attribute
    emission = nodes.new("ShaderNodeEmission")
    if scale != 1.0:
        divide = nodes.new("ShaderNodeMath")
        divide.operation = 'MULTIPLY'
        _socket(divide.inputs, "Value_001").default_value = scale
        links.new(_socket(read.outputs, "Fac"), _socket(divide.inputs, "Value"))
        links.new(_socket(divide.outputs, "Value"), _socket(emission.inputs, "Color"))
    else:
        links.new(_socket(read.outputs, "Color"), _socket(emission.inputs, "Color"))
    links.new(_socket(emission.outputs, "Emission"), _socket(output.inputs, "Surface"))
    return material


# How each map is baked: Blender's bake type and the stand-in material the high-poly shows meanwhile.
KINDS = {"normal": ('NORMAL', "plain"), "occlusion": ('AO', "plain"), "colour": ('EMIT', "colour"),
         "depth": ('EMIT', "depth")}


def partial_path(folder: str, name: str, key: str) -> str:
    """Where a map is written while the run lasts: hidden, beside its final name, so the rename at the end
    is atomic and a map an earlier run left under the final name survives a cancelled or failed run."""
    return os.path.join(folder, f".{name}_{key}.stone-weathering-partial.png")


class BakeRun:
    """One bake of a weathered result onto a copy of its source, as steps both callers drive: ``bake()``
    runs them one after another (scripts, background), the modal operator one map per Blender bake job.

    The constructor only checks (check_bake, the size, the folder) and changes nothing but creating the
    folder. ``begin()`` makes the copy, the images and the materials and sets the scene up;
    ``start_map(key)`` shows the map's stand-in material and returns the options for
    ``bpy.ops.object.bake``; ``save_map(key)`` writes the baked image to its partial file;
    ``finish()`` renames the four partial files to their names, wires the copy's material and restores the
    scene; ``abort()`` instead removes everything ``begin()`` made, deletes this run's partial files and
    restores the scene, selection and active object as they were.
    """

    def __init__(self, context, result, *, size: int = 2048, directory: str = "//textures/", samples: int = 16,
                 margin: int = 16, smart_uv: bool = False):
        self.source = check_bake(result, smart_uv)
        size = check_size(context, size, len(result.data.polygons) + len(self.source.data.polygons))
        self.context, self.result = context, result
        self.size, self.samples, self.margin, self.smart_uv = size, int(samples), int(margin), smart_uv
        depth = mesh_io.read_attribute(result.data, mesh_io.DEPTH_ATTRIBUTE)
        self.max_depth = float(depth.max()) if len(depth) else 0.0
        self.extrusion, self.reach = bake_reach(self.max_depth, _voxel_size(result, self.source))
        check_reach(context, result, self.source, self.extrusion)
        # The folder last: a refusal above must not leave one behind.
        self.folder = folder = output_directory(directory)
        # The folders this run makes, deepest last, so a cancelled run can take them away again if empty.
        self.made_folders = []
        parent = folder
        while parent and not os.path.isdir(parent):
            self.made_folders.insert(0, parent)
            if os.path.dirname(parent) == parent:
                break
            parent = os.path.dirname(parent)
        try:
            os.makedirs(folder, exist_ok=True)
        except OSError as e:
            raise WeatheringError(f"cannot make the folder {folder} for the maps: {e.strerror}; choose another") from None
        if not os.access(folder, os.W_OK):
            raise WeatheringError(f"the folder {folder} is not writable; choose another")
        self.name = baked_name(self.source, folder)  # the copy's, and its maps' <name>_<key>.png
        self.copy = self.material = self.target = self.uv_map = None
        self.images, self.stand_ins, self.partials, self.paths = {}, {}, {}, {}
        self.saved = None
        self.texels = self.baked = None  # island texels sampled on the copy's UV map; which a map wrote

    def begin(self) -> None:
        context, result = self.context, self.result
        scene = context.scene
        active = context.view_layer.objects.active
        self.saved = {"engine": scene.render.engine, "samples": scene.cycles.samples,
                      "hidden": {o.name: o.hide_render for o in scene.objects},
                      "result": (result.hide_viewport, result.hide_get()),
                      "selected": [o.name for o in context.selected_objects],
                      "active": active.name if active else None,
                      "slots": [slot.material for slot in result.material_slots],
                      "gltf_group": _GLTF_GROUP in bpy.data.node_groups}
        try:
            self._make()
        except Exception:
            self.abort()
            raise

    def _make(self) -> None:
        context, result, source = self.context, self.result, self.source
        scene = context.scene
        self.copy = copy = baked_copy(context, source, self.smart_uv, self.name)
        self.name = copy.name  # as Blender has it (a name too long for it is cut short)
        self.uv_map = copy.data.uv_layers.active.name
        self.texels = island_texels(copy.data, self.uv_map, self.size, COVER_SAMPLES, np.random.default_rng(0))
        self.baked = np.zeros(len(self.texels), dtype=bool)
        self.images = {key: _new_image(f"{self.name}_{key}", self.size, key == "colour") for key in MAPS}
        self.material = baked_material(self.name, self.images, self.uv_map, self.max_depth)
        # The bakes write into image nodes of a material that reads nothing: the final one reads the maps,
        # which Blender would call a circular dependency while they are being written.
        self.target = target = bpy.data.materials.new("Stone Weathering bake: target")
        nodes, _ = _nodes(target)
        for key in MAPS:
            node = nodes.new("ShaderNodeTexImage")
            node.name = key
            node.image = self.images[key]
        copy.data.materials.append(target)
        copy.data.polygons.foreach_set("material_index", np.zeros(len(copy.data.polygons), dtype=np.int32))
        max_depth = self.max_depth
        self.stand_ins = {"plain": _emission_material("Stone Weathering bake: geometry", ""),
                          "colour": _emission_material("Stone Weathering bake: colour", mesh_io.COLOUR_ATTRIBUTE),
                          "depth": _emission_material("Stone Weathering bake: depth", mesh_io.DEPTH_ATTRIBUTE,
                                                      1.0 / max_depth if max_depth > 0 else 0.0)}
        scene.render.engine = 'CYCLES'
        scene.cycles.samples = self.samples
        # Only the stone: the rest of the scene (ground, other objects, the source) must not shade it.
        for obj in scene.objects:
            obj.hide_render = obj not in (result, copy)
        result.hide_render = copy.hide_render = False
        for obj in context.selected_objects:
            obj.select_set(False)
        # A hidden object cannot be selected, and the bake takes only what is selected (an aging step is
        # hidden on every frame but its own).
        for obj in (result, copy):
            obj.hide_viewport = False
            obj.hide_set(False)
        result.select_set(True)
        copy.select_set(True)
        context.view_layer.objects.active = copy
        if not result.material_slots:
            result.data.materials.append(None)

    def start_map(self, key: str) -> dict:
        """Shows `key`'s stand-in on the high-poly and makes its image the bake target; the options for
        ``bpy.ops.object.bake``."""
        kind, stand_in = KINDS[key]
        for slot in self.result.material_slots:
            slot.material = self.stand_ins[stand_in]
        self.target.node_tree.nodes.active = self.target.node_tree.nodes[key]
        return dict(type=kind, use_selected_to_active=True, cage_extrusion=self.extrusion,
                    max_ray_distance=self.reach, margin=self.margin, margin_type='EXTEND', normal_space='TANGENT',
                    target='IMAGE_TEXTURES', use_clear=True, uv_layer=self.uv_map, use_cage=False)

    def save_map(self, key: str, *, check: bool = False) -> str:
        """Writes `key`'s image to its partial file; returns the map's final path. check: refuse an image
        the bake never wrote into (a bake job that ended without baking, its reason in Blender's report)."""
        image = self.images[key]
        if check and not image.is_dirty:
            raise WeatheringError(f"Blender's bake of the {key} map ended without baking it (its reason is in "
                                  "the Info editor); nothing was changed")
        self.baked |= baked_texels(image, self.texels, CLEAR[key])
        partial = partial_path(self.folder, self.name, key)
        image.filepath_raw = partial
        image.file_format = 'PNG'
        self.partials[key] = partial
        try:
            image.save()
        except RuntimeError as e:
            raise WeatheringError(f"cannot write the {key} map to {self.folder}: {str(e).strip()}") from None
        self.paths[key] = path = map_path(self.folder, self.name, key)
        return path

    def finish(self) -> dict:
        """The finished bake: the maps under their names, the copy wired to them and active; returns
        {"object", "paths", "cage_extrusion", "max_ray_distance", "max_depth", "uv_map", "covered"}; refuses
        (and aborts) a bake that found nothing for most of the UV islands."""
        covered = float(self.baked.mean()) if len(self.baked) else 0.0
        if covered < MIN_COVERED:
            self.abort()
            raise WeatheringError(
                f"the bake found '{self.result.name}' for only {100 * covered:.0f}% of the UV islands of "
                f"'{self.source.name}' (UV map '{self.uv_map}'), so the maps would be blank; the islands must lie "
                f"inside the 0–1 UV square, and '{self.result.name}' on '{self.source.name}'; nothing was changed")
        try:
            for key in MAPS:
                os.replace(self.partials[key], self.paths[key])
                del self.partials[key]
        except OSError as e:
            self.abort()
            raise WeatheringError(f"cannot rename the maps in {self.folder}: {e.strerror}; nothing was changed") from None
        # A map the bake replaced on disk: the new image is read from its final name from now on.
        for key in MAPS:
            self.images[key].filepath_raw = self.paths[key]
        copy = self.copy
        self._restore()
        copy.data.materials[0] = self.material
        bpy.data.materials.remove(self.target)
        self.target = None
        if bpy.data.filepath:
            for image in self.images.values():
                image.filepath = bpy.path.relpath(image.filepath_raw)
        context = self.context
        for obj in context.selected_objects:
            obj.select_set(False)
        copy.select_set(True)
        context.view_layer.objects.active = copy
        return {"object": copy, "paths": dict(self.paths), "cage_extrusion": self.extrusion,
                "max_ray_distance": self.reach, "max_depth": self.max_depth, "uv_map": self.uv_map,
                "covered": covered}

    def abort(self) -> None:
        """Everything as it was before ``begin()``: no copy, images, materials or partial files of this run."""
        # The files first: they go even when the data went with a file loaded meanwhile (ReferenceError).
        for partial in self.partials.values():
            with contextlib.suppress(FileNotFoundError):
                os.remove(partial)
        self.partials, self.paths = {}, {}
        for folder in reversed(self.made_folders):
            with contextlib.suppress(OSError):  # not empty: something else wrote there meanwhile
                os.rmdir(folder)
        copy = self.copy
        if copy is not None:
            mesh = copy.data
            bpy.data.objects.remove(copy)
            if mesh is not None and mesh.users == 0:
                bpy.data.meshes.remove(mesh)
            self.copy = None
        self._restore()
        for material in (self.material, self.target):
            if material is not None:
                bpy.data.materials.remove(material)
        self.material = self.target = None
        for image in self.images.values():
            bpy.data.images.remove(image)
        self.images = {}
        if self.saved is not None and not self.saved["gltf_group"]:
            group = bpy.data.node_groups.get(_GLTF_GROUP)
            if group is not None and group.users == 0:
                bpy.data.node_groups.remove(group)
        if self.saved is not None:
            context = self.context
            for obj in context.selected_objects:
                obj.select_set(False)
            for name in self.saved["selected"]:
                obj = bpy.data.objects.get(name)
                if obj is not None:
                    obj.select_set(True)
            active = self.saved["active"]
            context.view_layer.objects.active = bpy.data.objects.get(active) if active else None

    def _restore(self) -> None:
        """The scene's render settings and the high-poly as they were; the stand-ins gone. Runs once."""
        saved, result = self.saved, self.result
        if saved is None or saved.get("restored"):
            return
        saved["restored"] = True
        slots = saved["slots"]
        for slot, original in zip(result.material_slots, slots):
            slot.material = original
        if not slots:
            result.data.materials.clear()
        for stand_in in self.stand_ins.values():
            bpy.data.materials.remove(stand_in)
        self.stand_ins = {}
        scene = self.context.scene
        scene.render.engine = saved["engine"]
        scene.cycles.samples = saved["samples"]
        for name, hidden in saved["hidden"].items():
            obj = bpy.data.objects.get(name)
            if obj is not None:
                obj.hide_render = hidden
        result.hide_viewport = saved["result"][0]
        result.hide_set(saved["result"][1])


def bake(context, result, *, size: int = 2048, directory: str = "//textures/", samples: int = 16,
         margin: int = 16, smart_uv: bool = False, progress=None) -> dict:
    """Bake `result` onto a copy of its source, now, in this process; returns {"object", "paths",
    "cage_extrusion", "max_ray_distance", "max_depth", "uv_map"}. Raises WeatheringError before changing
    anything when it cannot bake, and leaves the scene and the folder as they were when a bake fails.
    progress(fraction, message) hears about each map."""
    report = progress or (lambda fraction, message: None)
    run = BakeRun(context, result, size=size, directory=directory, samples=samples, margin=margin,
                  smart_uv=smart_uv)
    run.begin()
    try:
        for n, key in enumerate(MAPS):
            report(n / len(MAPS), f"baking {key}")
            options = run.start_map(key)
            try:
                outcome = bpy.ops.object.bake(**options)
            except RuntimeError as e:
                text = str(e).replace("Error: ", "").strip().splitlines()
                raise WeatheringError(f"Blender's bake of the {key} map failed: {text[0] if text else e}") from None
            if 'FINISHED' not in outcome:
                raise WeatheringError(f"Blender's bake of the {key} map gave up ({', '.join(outcome)})")
            run.save_map(key)
            report((n + 1) / len(MAPS), f"baked {key}")
    except Exception:
        run.abort()
        raise
    done = run.finish()
    report(1.0, f"wrote {len(done['paths'])} maps into {run.folder}")
    return done


def _launch(options: dict) -> None:
    """One map as Blender's own bake job (status-bar progress, Esc stops it); refused as a WeatheringError."""
    try:
        outcome = bpy.ops.object.bake('INVOKE_DEFAULT', **options)
    except RuntimeError as e:
        text = str(e).replace("Error: ", "").strip().splitlines()
        raise WeatheringError(f"Blender's bake of the {options['type'].lower()} pass failed: "
                              f"{text[0] if text else e}") from None
    # RUNNING_MODAL: the job runs; FINISHED: Blender baked at once (no window to run a job in).
    if not outcome & {'RUNNING_MODAL', 'FINISHED'}:
        raise WeatheringError("Blender would not start the bake (is another bake running?); nothing was changed")


def _bake_job_running() -> bool:
    return bpy.app.is_job_running('OBJECT_BAKE')


class ModalBake:
    """The operator's UI path without the operator: a BakeRun driven one map per Blender bake job.

    ``step()`` is called on every timer event: while a map's job runs it waits; when the job has ended it
    saves the map and starts the next one (``launch``), or after the last calls ``BakeRun.finish``. A job
    the artist stopped (Esc is Blender's own bake's: it stops the job; the status bar's cancel button
    too), seen through ``bpy.app.handlers.object_bake_cancel``, or ``cancel()`` (Esc or right-click that
    reached the operator between two maps) aborts the run once no job runs. Returns 'RUNNING', 'FINISHED'
    or 'CANCELLED'; raises WeatheringError (the run aborted) when a bake fails.
    """

    def __init__(self, run: BakeRun, launch=_launch, job_running=_bake_job_running):
        self.run, self.launch, self.job_running = run, launch, job_running
        self.index = 0          # maps saved
        self.baking = None      # the map whose job was started and has not been saved
        self.stopped = False    # Blender said the job was cancelled
        self.cancelling = False
        self.done = None        # what finish() returned

    @property
    def fraction(self) -> float:
        return self.index / len(MAPS)

    @property
    def key(self) -> str:
        """The map being baked (or next)."""
        return self.baking or MAPS[min(self.index, len(MAPS) - 1)]

    @property
    def number(self) -> int:
        """Which of the maps that is, from 1."""
        return min(self.index + 1, len(MAPS))

    @property
    def message(self) -> str:
        if self.cancelling or self.stopped:
            return "cancelling…"
        return f"{self.key} map ({self.number} of {len(MAPS)}) onto '{self.run.name}'"

    def on_cancel(self, *_args) -> None:
        """bpy.app.handlers.object_bake_cancel: Blender's job was stopped before it finished its map."""
        if self.baking is not None:
            self.stopped = True

    def cancel(self) -> None:
        self.cancelling = True

    def step(self) -> str:
        try:
            return self._step()
        except Exception:
            self.run.abort()
            raise

    def _step(self) -> str:
        if self.baking is not None:
            if self.job_running():
                return 'RUNNING'
            key, self.baking = self.baking, None
            if self.stopped or self.cancelling:
                self.run.abort()
                return 'CANCELLED'
            self.run.save_map(key, check=True)
            self.index += 1
        if self.cancelling:
            self.run.abort()
            return 'CANCELLED'
        if self.index == len(MAPS):
            self.done = self.run.finish()
            return 'FINISHED'
        key = MAPS[self.index]
        options = self.run.start_map(key)
        self.stopped = False
        self.baking = key
        self.launch(options)
        return 'RUNNING'


# The bake the interactive operator is running, for the panel's progress bar and the polls; None when idle.
_RUNNING = None


def running_bake():
    """The ModalBake the operator is running (``fraction``, ``message``), or None."""
    return _RUNNING


class OBJECT_OT_weather_stone_bake(bpy.types.Operator):
    """Bake the active weathered result onto a copy of its source: normal, occlusion, colour and depth maps"""

    bl_idname = "object.weather_stone_bake"
    bl_label = "Bake onto Original"
    bl_options = {'REGISTER', 'UNDO'}

    # No hard limits: Blender would clamp a script's out-of-range Size without a word; check_size refuses it.
    size: IntProperty(name="Size", description=f"Width and height of each map in pixels ({MIN_SIZE} to {MAX_SIZE})",
                      default=2048, soft_min=MIN_SIZE, soft_max=8192)
    directory: StringProperty(
        name="Folder",
        description="Where the maps are written, named after the baked object: <name>_normal.png, "
                    "_occlusion.png, _colour.png and _depth.png; // is the .blend's folder (the current working directory for a file never saved)",
        default="//textures/", subtype='DIR_PATH')
    samples: IntProperty(name="Samples", description="Cycles samples per texel (the occlusion map's noise)",
                         default=16, min=1, soft_max=256)
    margin: IntProperty(name="Margin", description="Pixels each UV island's colours spread beyond it, so "
                                                   "filtering at seams does not pick up the background",
                        default=16, min=0, soft_max=64)
    smart_uv: BoolProperty(name="Smart UV Project",
                           description="Unwrap the baked copy with Smart UV Project when the source has no UV map "
                                       "(the source keeps none)", default=False)

    @classmethod
    def poll(cls, context):
        if running_bake() is not None:
            cls.poll_message_set("A bake onto the original is running; wait for it or press Esc to cancel it")
            return False
        if bpy.app.is_job_running('OBJECT_BAKE'):
            cls.poll_message_set("Blender is baking; wait for that bake to finish")
            return False
        if context.mode != 'OBJECT':
            cls.poll_message_set("Switch to Object Mode to bake")
            return False
        obj = context.active_object
        if obj is None or not obj.stone_weathering.source:
            cls.poll_message_set("Make a weathered result the active object to bake it onto its original")
            return False
        return True

    def _options(self) -> dict:
        return dict(size=self.size, directory=self.directory, samples=self.samples, margin=self.margin,
                    smart_uv=self.smart_uv)

    def execute(self, context):
        show = progress_printer("Stone Weathering bake") if bpy.app.background else None
        wm = context.window_manager
        if not bpy.app.background:
            wm.progress_begin(0, 100)
            show = (lambda fraction, _message: wm.progress_update(fraction * 100))
        try:
            done = bake(context, context.active_object, progress=show, **self._options())
        except WeatheringError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        finally:
            if not bpy.app.background:
                wm.progress_end()
        self.report({'INFO'}, summary(done))
        return {'FINISHED'}

    def invoke(self, context, _event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            run = BakeRun(context, context.active_object, **self._options())
            run.begin()
        except WeatheringError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        global _RUNNING
        self._bake = _RUNNING = ModalBake(run)
        bpy.app.handlers.object_bake_cancel.append(self._bake.on_cancel)
        wm = context.window_manager
        # Our handler goes first, so each map's bake, started from modal(), sits above it and gets Esc.
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, 100)
        self._status(context)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        modal_bake = self._bake
        if event.type in {'ESC', 'RIGHTMOUSE'} and event.value == 'PRESS':
            modal_bake.cancel()
        elif event.type != 'TIMER':
            # The scene must not change under the bake; the view may.
            return {'PASS_THROUGH'} if event.type in NAVIGATION_EVENTS else {'RUNNING_MODAL'}
        try:
            state = modal_bake.step()
        except WeatheringError as e:
            self._stop(context)
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        except Exception:
            self._stop(context)
            raise
        if state == 'RUNNING':
            context.window_manager.progress_update(int(modal_bake.fraction * 100))
            self._status(context)
            return {'RUNNING_MODAL'}
        self._stop(context)
        if state == 'CANCELLED':
            self.report({'INFO'}, "Bake cancelled; nothing was changed")
            return {'CANCELLED'}
        self.report({'INFO'}, summary(modal_bake.done))
        return {'FINISHED'}

    def cancel(self, context):
        # Blender calls this when the window closes or another file loads mid-bake (its jobs stopped).
        with contextlib.suppress(ReferenceError):  # a new file: the run's data went with the old one
            self._bake.run.abort()
        self._stop(context)

    def _status(self, context):
        modal_bake = self._bake
        text = f"Baking {modal_bake.message}   (Esc to cancel)"
        if modal_bake.cancelling or modal_bake.stopped:
            text = "Baking: cancelling…"
        if context.workspace is not None:
            context.workspace.status_text_set(text)
        _redraw_panels(context)

    def _stop(self, context):
        global _RUNNING
        if _RUNNING is self._bake:
            _RUNNING = None
        with contextlib.suppress(ValueError):
            bpy.app.handlers.object_bake_cancel.remove(self._bake.on_cancel)
        _redraw_panels(context)
        wm = context.window_manager
        if getattr(self, "_timer", None) is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)

    def draw(self, _context):
        layout = self.layout
        layout.use_property_split = True
        for name in ("size", "directory", "samples", "margin", "smart_uv"):
            layout.prop(self, name)


def summary(done: dict) -> str:
    folder = os.path.dirname(next(iter(done["paths"].values())))
    return (f"Baked {len(done['paths'])} maps onto '{done['object'].name}' (UV map '{done['uv_map']}', cage "
            f"{done['cage_extrusion']:.3g}, rays {done['max_ray_distance']:.3g}, deepest {done['max_depth']:.3g}) "
            f"into {folder}")


classes = (OBJECT_OT_weather_stone_bake,)


def bake_results(context, results, size: int, directory: str, quiet: bool = False, **options) -> list:
    """bake() for each of `results` (the file command's); returns what each bake returned."""
    return [bake(context, obj, size=size, directory=directory,
                 progress=None if quiet else progress_printer("Stone Weathering bake"), **options)
            for obj in results]
