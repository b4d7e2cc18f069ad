"""The main job's directable-weathering scene (issue 13, item 5): three results of the operator's Mask,
Exposure and Mode settings, rendered and measured.

1. ``rain`` / ``rain_none``: the paper's bell (Fig. 10's minerals, grains and radius) weathered under rain
   from above (``exposure_strength`` 1, ``exposure_direction`` (0, 0, 1)), and the same bell weathered as
   many times without exposure, both rendered with one camera: the crown and the top of the band are worn,
   the surfaces facing down (the band's underside, the flared lip) keep their crisp edges.
2. ``tafoni``: a bevelled sandstone block (1 × 0.6 × 0.7) in cavernous mode with the desert tafoni preset's
   settings (``scripts/make_presets.py``'s table, the one the shipped preset is written from): honeycomb
   hollows.
3. ``painted``: Suzanne (Subdivision level 2) weathered only where the vertex group "weather" is painted
   (her right half, a soft edge down the middle), with a large radius so the contrast reads.

The figures (what the tests check the direction of) come from the results' ``weathering_depth`` attribute
and their meshes, with the functions below (numpy only, so the tests use them on paper.blend too).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

PAINTED_GROUP = "weather"
BLOCK_SIZE = (1.0, 0.6, 0.7)
BLOCK_BEVEL = 0.06
# The painted half: x < 0 in Suzanne's own space (her right, the picture's left from the front camera,
# the side the sun lights), weights ramping from 0 at x = +EDGE to 1 at x = -EDGE.
PAINT_EDGE = 0.08
MEASURE_GAP = 0.2  # the halves compared leave out |x| < this, the painted edge and what the ball reaches


# ------------------------------------------------------------------------------------------ figures


def scene_operator(ext, R, collection, notes: list):
    """operator(source, name, **props): the Weather Stone operator on `source` (kept), its result renamed,
    moved into the scene's `collection` and shaded smooth; the operator's notes go to `notes`."""
    import bpy

    weather_objects = ext("operators.weather_stone").weather_objects

    def operator(source, name, **props):
        (obj,) = weather_objects(bpy.context, [source], notes=notes, keep_original=True, **props)
        obj.name = name
        for col in list(obj.users_collection):
            col.objects.unlink(obj)
        collection.objects.link(obj)
        R.shade_smooth(obj)
        return obj

    return operator

def vertex_normals(vertices, triangles) -> np.ndarray:
    """Area-weighted unit vertex normals of a triangle mesh (outward for an outward-wound mesh)."""
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    face = np.cross(b - a, c - a)
    normals = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(normals, triangles[:, k], face)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return normals / np.maximum(length, 1e-30)


def volume(vertices, triangles) -> float:
    """Enclosed volume of a closed, outward-wound triangle mesh (divergence theorem)."""
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def facing_depths(vertices, triangles, depth, *, cosine: float = 0.5) -> dict:
    """Mean weathering depth of the vertices facing up (normal z > cosine), sideways (|z| ≤ cosine) and
    down (< -cosine)."""
    nz = vertex_normals(vertices, triangles)[:, 2]
    return {"up": float(depth[nz > cosine].mean()), "side": float(depth[np.abs(nz) <= cosine].mean()),
            "down": float(depth[nz < -cosine].mean())}


def pits(vertices, triangles, depth, threshold: float, min_vertices: int = 30) -> dict:
    """Hollows as connected patches of the surface deeper than `threshold`: their count (patches of at
    least `min_vertices` vertices), the median and the largest of their deepest points, and the share of
    the surface vertices they hold."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    deep = depth > threshold
    keep = deep[triangles[:, 0]] & deep[triangles[:, 1]] & deep[triangles[:, 2]]
    t = triangles[keep]
    rows = np.concatenate([t[:, 0], t[:, 1], t[:, 2]])
    cols = np.concatenate([t[:, 1], t[:, 2], t[:, 0]])
    graph = coo_matrix((np.ones(rows.size), (rows, cols)), shape=(len(vertices),) * 2)
    _, label = connected_components(graph, directed=False)
    label = np.where(deep, label, -1)
    ids, counts = np.unique(label[label >= 0], return_counts=True)
    big = ids[counts >= min_vertices]
    deepest = np.array([depth[label == i].max() for i in big]) if big.size else np.zeros(0)
    return {"count": int(big.size), "median_depth": float(np.median(deepest)) if big.size else 0.0,
            "max_depth": float(deepest.max()) if big.size else 0.0, "share": float(deep.mean())}


def half_depths(vertices, depth, gap: float = MEASURE_GAP) -> dict:
    """Suzanne's mean weathering depth on the painted half (x < -gap) and the unpainted one (x > gap),
    in her own space (the result's mesh, made where the source stood)."""
    x = vertices[:, 0]
    return {"painted": float(depth[x < -gap].mean()), "unpainted": float(depth[x > gap].mean())}


# ------------------------------------------------------------------------------------------ inputs

def tafoni_settings() -> dict:
    """The desert tafoni preset's settings as operator overrides, from the table its file is written from."""
    try:
        from make_presets import PRESETS
    except ImportError:  # imported as scripts.directed_scenes
        from scripts.make_presets import PRESETS

    row = dict(PRESETS["desert_tafoni"])
    row["minerals"] = [{"name": name, "lower": lo, "upper": hi, "radius_scale": r, "spread_scale": s,
                        "colour": colour} for name, lo, hi, r, s, colour in row["minerals"]]
    return row


def block_object(collection, name: str = "Sandstone block"):
    """A box BLOCK_SIZE large with bevelled edges (three segments), standing on z = 0."""
    import bmesh
    import bpy

    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=1.0)
    for v in bm.verts:
        v.co = (v.co.x * BLOCK_SIZE[0], v.co.y * BLOCK_SIZE[1], (v.co.z + 0.5) * BLOCK_SIZE[2])
    bmesh.ops.bevel(bm, geom=list(bm.edges), offset=BLOCK_BEVEL, segments=3, affect='EDGES', profile=0.5)
    bmesh.ops.triangulate(bm, faces=bm.faces)
    mesh = bpy.data.meshes.new(name)
    bm.to_mesh(mesh)
    bm.free()
    obj = bpy.data.objects.new(name, mesh)
    collection.objects.link(obj)
    return obj


def painted_suzanne(collection, name: str = "Suzanne (painted)"):
    """Suzanne with a Subdivision Surface modifier (level 2) and the vertex group PAINTED_GROUP painted on
    her right half (x < 0), fading to 0 across the middle."""
    import bmesh
    import bpy

    mesh = bpy.data.meshes.new(name)
    bm = bmesh.new()
    bmesh.ops.create_monkey(bm)
    bm.to_mesh(mesh)
    bm.free()
    obj = bpy.data.objects.new(name, mesh)
    collection.objects.link(obj)
    subsurf = obj.modifiers.new("Subdivision", "SUBSURF")
    subsurf.levels = subsurf.render_levels = 2
    group = obj.vertex_groups.new(name=PAINTED_GROUP)
    for vertex in mesh.vertices:
        t = min(1.0, max(0.0, (PAINT_EDGE - vertex.co.x) / (2 * PAINT_EDGE)))
        weight = t * t * (3 - 2 * t)
        if weight > 0:
            group.add([vertex.index], weight, 'REPLACE')
    return obj


# ------------------------------------------------------------------------------------------- the scene

def _arrays(ext, obj):
    mesh_io = ext("operators.mesh_io")
    vertices, triangles = mesh_io.mesh_arrays(obj.data)
    return vertices, triangles, mesh_io.read_attribute(obj.data, mesh_io.DEPTH_ATTRIBUTE).astype(np.float64)


def run(ext, R, scene, plan, collection, input_collection, renders: Path, out: Path, timer, notes: list, *,
        bell, bell_settings, results: dict, render: bool) -> tuple[dict, dict, list]:
    """The scene. bell(): the paper's bell input; bell_settings: Fig. 10's overrides (minerals, grains,
    resolution, radius); results: the job's results so far (Fig. 10's bell weathered k times is reused).
    The inputs go into input_collection. Returns (results by key, pictures by key, the inputs made)."""
    import bpy

    operator = scene_operator(ext, R, collection, notes)
    mine, pictures, inputs = {}, {}, []

    # 1. The bell under rain from above, and without exposure.
    k, radius = plan.directed_iterations, bell_settings["radius"]
    source = bell()
    with timer.step(f"directed: bell under rain from above, {k}x radius {radius:g} (exposure 1, (0, 0, 1))"):
        mine["rain"] = operator(source, f"Bell under rain ({k}x, r {radius:g})", iterations=k,
                                exposure_strength=1.0, exposure_direction=(0.0, 0.0, 1.0), **bell_settings)
    reuse = results.get(f"iteration_{k}")
    if reuse is not None:
        mine["rain_none"] = reuse  # Fig. 10's bell weathered k times: the same settings without exposure
    else:
        with timer.step(f"directed: bell without exposure, {k}x radius {radius:g}"):
            mine["rain_none"] = operator(source, f"Bell weathered {k}x (r {radius:g})", iterations=k,
                                         **bell_settings)
    voxel = 1.0 / bell_settings["resolution"]
    # The job's own render material for the bell (main_job gives it to every bell result, with these sizes).
    bell_stone = R.stone_material(feature_size=voxel, depth_scale=3.0 * voxel * plan.opening_radius / 6.0)
    for key in ("rain", "rain_none"):
        R.assign_material(mine[key], bell_stone)
        R.shade_smooth(mine[key])
    rain = {key: facing_depths(*_arrays(ext, mine[key])) for key in ("rain", "rain_none")}
    for key, label in (("rain", "under rain"), ("rain_none", "no exposure")):
        f = rain[key]
        notes.append(f"directed: bell {label}: mean weathering depth facing up {f['up'] / voxel:.2f} voxels, "
                     f"sideways {f['side'] / voxel:.2f}, facing down {f['down'] / voxel:.2f} (normal z > 0.5, "
                     f"between, < -0.5)")

    # 2. The sandstone block with tafoni.
    block = block_object(input_collection)
    inputs.append(block)
    tafoni = dict(tafoni_settings(), resolution=plan.tafoni_resolution, seed=0, target_faces=0)
    if plan.tafoni_steps is not None:
        tafoni["steps"] = plan.tafoni_steps
    block_voxel = max(BLOCK_SIZE) / plan.tafoni_resolution
    with timer.step(f"directed: sandstone block, cavernous {tafoni['steps']} steps, bubble "
                    f"{tafoni['bubble_radius']:g} (desert tafoni, resolution {plan.tafoni_resolution})"):
        mine["tafoni"] = operator(block, "Sandstone block with tafoni", **tafoni)
    R.assign_material(mine["tafoni"], R.stone_material("Desert sandstone (render)", feature_size=block_voxel,
                                                       depth_scale=6.0 * block_voxel))
    mesh_io = ext("operators.mesh_io")
    v0, t0 = mesh_io.world_mesh(block, bpy.context.evaluated_depsgraph_get())
    v1, t1, d1 = _arrays(ext, mine["tafoni"])
    kept = volume(v1, t1) / volume(v0, t0)
    # A flat face recedes too (the preset's flat rate): a hollow is what lies a bubble radius deeper
    # than the median depth of the surface.
    receded = float(np.median(d1))
    hollows = pits(v1, t1, d1, threshold=receded + tafoni["bubble_radius"] * block_voxel)
    notes.append(f"directed: tafoni block keeps {kept:.1%} of its volume; the surface receded {receded / block_voxel:.1f}"
                 f" voxels (median), {hollows['count']} hollows a bubble radius deeper than that "
                 f"({hollows['share']:.0%} of the surface vertices), their deepest points "
                 f"{hollows['median_depth'] / block_voxel:.1f} voxels (median), {hollows['max_depth'] / block_voxel:.1f}"
                 f" (max); voxel {block_voxel:.4g}")

    # 3. Suzanne weathered where her vertex group is painted.
    suzanne = painted_suzanne(input_collection)
    inputs.append(suzanne)
    painted = dict(resolution=plan.painted_resolution, radius=plan.painted_radius,
                   iterations=plan.painted_iterations, mask=PAINTED_GROUP, seed=0, smoothing=plan.smoothing,
                   target_faces=0, material_source="GRAINS",
                   scale=plan.painted_grain_voxels * 2.73 / plan.painted_resolution)
    with timer.step(f"directed: Suzanne painted on one half, radius {plan.painted_radius:g} "
                    f"{plan.painted_iterations}x (resolution {plan.painted_resolution})"):
        mine["painted"] = operator(suzanne, "Suzanne weathered where painted", **painted)
    suzanne_voxel = 2.73 / plan.painted_resolution  # Suzanne is 2.73 wide (ears)
    R.assign_material(mine["painted"], R.stone_material("Suzanne stone (render)", feature_size=suzanne_voxel,
                                                        depth_scale=3.0 * suzanne_voxel))
    v, _, d = _arrays(ext, mine["painted"])
    halves = half_depths(v, d)
    notes.append(f"directed: Suzanne mean weathering depth painted half {halves['painted'] / suzanne_voxel:.2f} "
                 f"voxels, unpainted half {halves['unpainted'] / suzanne_voxel:.2f} (|x| > {MEASURE_GAP:g})")

    # Rendered where they were made (the two bells at one place, one camera), then laid out in a row.
    if render:
        pictures = render_scene(R, scene, mine, renders, out, timer)
    for n, key in enumerate(("rain", "tafoni", "painted")):
        mine[key].location.x += 1.5 * n
        mine[key].location.y += 8.0
    if reuse is None:
        mine["rain_none"].location.x -= 1.5
        mine["rain_none"].location.y += 8.0
    for key, obj in mine.items():
        if key != "rain_none" or reuse is None:
            notes.append(_stats(ext, obj))
    if reuse is not None:
        del mine["rain_none"]
    return mine, pictures, inputs


def _stats(ext, obj) -> str:
    mesh_io = ext("operators.mesh_io")
    d = mesh_io.read_attribute(obj.data, mesh_io.DEPTH_ATTRIBUTE)
    return (f"{obj.name}: {len(obj.data.vertices)} vertices, {len(obj.data.polygons)} faces, area "
            f"{mesh_io.surface_area(obj.data):.4f}, depth mean {d.mean():.4f} max {d.max():.4f}")


def render_scene(R, scene, mine: dict, renders: Path, out: Path, timer) -> dict:
    """The two bells with one camera (framed on the bell without exposure: both stand where the bell
    does), from above and, without the ground, from below towards the band and the lip; the block and
    Suzanne framed on their own; the scene's contact sheet."""
    pictures = {}
    plain = mine["rain_none"]
    R.frame_camera(scene, [plain], azimuth=-35.0, elevation=30.0, margin=0.8)
    for key in ("rain_none", "rain"):
        with timer.step(f"render directed_{key}"):
            pictures[f"directed_{key}"] = R.render_alone(scene, mine[key], renders / f"directed_{key}.png")
    lo, hi = R.bounds([plain])
    height = hi[2] - lo[2]
    below = ((lo[0], lo[1], lo[2]), (hi[0], hi[1], lo[2] + 0.45 * height))
    R.frame_camera(scene, [plain], box=below, azimuth=-35.0, elevation=-28.0, margin=0.85)
    for key in ("rain_none", "rain"):
        with timer.step(f"render directed_{key}_below"):
            pictures[f"directed_{key}_below"] = R.render_alone(
                scene, mine[key], renders / f"directed_{key}_below.png", ground=False)
    with timer.step("render directed_tafoni"):
        pictures["directed_tafoni"] = R.render_objects(scene, [mine["tafoni"]], renders / "directed_tafoni.png",
                                                       azimuth=-30.0, elevation=22.0, margin=0.9)
    with timer.step("render directed_painted"):
        pictures["directed_painted"] = R.render_objects(scene, [mine["painted"]], renders / "directed_painted.png",
                                                        azimuth=0.0, elevation=8.0, margin=0.8)
    with timer.step("contact sheet directed"):
        keys = ["directed_rain_none", "directed_rain", "directed_rain_none_below", "directed_rain_below",
                "directed_tafoni", "directed_painted"]
        captions = ["no exposure", "rain from above", "no exposure, from below", "rain, from below",
                    "tafoni (cavernous)", "painted half only"]
        R.contact_sheet([pictures[k] for k in keys], captions, out / "sheet_directed.png", columns=2,
                        title="Directable weathering (issue 13)")
    return pictures
