"""The bake's checks: what is refused before anything changes (the result and its source, their UV map, the
map size against memory, whether the two meshes meet within the cage) and, once baked, whether the maps found
the result on most of the UV islands."""
from __future__ import annotations

import bpy
import numpy as np

from ..core.errors import WeatheringError
from ..core.job import memory
from . import mesh_io
from .inputs import memory_budget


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
# four-map bake in a fresh process, Cycles on the CPU, bpy 4.2-5.3, 1024-4096 px): 230-250 bytes a texel
# (Blender's pixel arrays for the low- and the high-poly, the bake result, Cycles' render buffers, the
# four images: three float, one byte), 60-170 MiB for the scene and Cycles (the most on a fresh CI clone
# on 4.2, where 1024 px peaked at 410 MiB), and about 240 bytes a face of the high-poly (Cycles' copy and
# BVH); check_reach's arrays of both meshes come before Cycles. The constants sit above the largest of
# those, so the estimate is never under a bake and stays within 1.7x of one.
BYTES_PER_TEXEL = 288
BYTES_PER_FACE = 512
BAKE_OVERHEAD = 192 * memory.MIB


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
