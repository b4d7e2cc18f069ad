"""The main job's game-asset scene (issue 12): a UV-mapped, textured column weathered, baked back onto its
low-poly, and aged along the timeline.

1. ``Column``: a low-poly Doric column built by code (a lathe of 32 sides: plinth, torus, a shaft with
   entasis, echinus and abacus) with its own UV layout (the shaft unrolled with one seam, each cap a disc
   of its own) and a procedural limestone image texture through that UV map.
2. ``Column_weathered``: the operator with Materials: Source, so the high-poly keeps the column's material
   and UV map: the texture sits on the worn stone as on the original.
3. ``Column_baked``: ``bpy.ops.object.weather_stone_bake``'s copy of the column with its four maps.
4. ``Column_aging``: the aging sequence, steps 1 … N, one per frame, made after the other pictures (one step
   is visible on every frame) and set beside the column; each step is rendered on its own frame, so the
   keyframed visibility itself picks what the camera sees.

The high-poly, in a plain material of its mineral colours, and the low-poly with its maps are rendered with
the same camera and lights; the mean absolute difference of the two pictures (0–255 per channel) goes into
timings.txt, with the same over the pixels where either picture shows stone.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from blender_setup import ext

# (radius, height) from the bottom centre up, in a column 2 units tall.
PROFILE = [(0.0, 0.0), (0.46, 0.0), (0.46, 0.12), (0.42, 0.14), (0.40, 0.20), (0.36, 0.24), (0.34, 0.30),
           (0.345, 0.7), (0.34, 1.1), (0.32, 1.5), (0.29, 1.76), (0.30, 1.78), (0.36, 1.84), (0.42, 1.89),
           (0.44, 1.90), (0.44, 2.0), (0.0, 2.0)]
SIDES = 32
SANDSTONE = [
    {"name": "quartz", "lower": 0.0, "upper": 0.4, "radius_scale": 0.85, "spread_scale": 0.3,
     "colour": (0.70, 0.62, 0.50)},
    {"name": "cement", "lower": 0.4, "upper": 0.8, "radius_scale": 1.0, "spread_scale": 0.35,
     "colour": (0.62, 0.52, 0.40)},
    {"name": "clay", "lower": 0.8, "upper": 1.0, "radius_scale": 1.5, "spread_scale": 0.4,
     "colour": (0.48, 0.38, 0.29)},
]


def column_object(name: str, collection, texture_size: int = 512):
    """The low-poly column with its UV map "UVMap" and material "Column limestone"."""
    import bmesh
    import bpy

    bm = bmesh.new()
    uv = bm.loops.layers.uv.new("UVMap")
    rings = PROFILE[1:-1]  # the two centres close the caps
    verts = [[bm.verts.new((r * math.cos(2 * math.pi * j / SIDES), r * math.sin(2 * math.pi * j / SIDES), z))
              for j in range(SIDES)] for r, z in rings]
    lengths = np.concatenate([[0.0], np.cumsum([math.dist(a, b) for a, b in zip(rings, rings[1:])])])
    v_of = lengths / lengths[-1]
    for i in range(len(rings) - 1):
        for j in range(SIDES):
            k = (j + 1) % SIDES
            face = bm.faces.new((verts[i][j], verts[i][k], verts[i + 1][k], verts[i + 1][j]))
            # The shaft unrolled over u 0 … 0.75: the last column of quads ends at 0.75, not back at 0.
            for loop, (uu, vv) in zip(face.loops, ((j, i), (j + 1, i), (j + 1, i + 1), (j, i + 1))):
                loop[uv].uv = (0.75 * uu / SIDES, 0.02 + 0.96 * v_of[vv])
    for ring, centre in ((verts[0][::-1], (0.875, 0.2)), (verts[-1], (0.875, 0.7))):
        face = bm.faces.new(ring)
        for loop in face.loops:
            x, y, _ = loop.vert.co
            loop[uv].uv = (centre[0] + 0.2 * x, centre[1] + 0.2 * y)
    bm.normal_update()
    mesh = bpy.data.meshes.new(name)
    bm.to_mesh(mesh)
    bm.free()
    # Smooth before anything is baked: a tangent-space map holds normals relative to the shading it was
    # baked with.
    mesh.shade_smooth()
    mesh.materials.append(limestone_material(texture_size))
    obj = bpy.data.objects.new(name, mesh)
    collection.objects.link(obj)
    return obj


def limestone_texture(size: int, seed: int = 12) -> np.ndarray:
    """A limestone picture (size², RGBA linear floats): fractal noise with darker veins along its ridges."""
    from scipy import ndimage

    rng = np.random.default_rng(seed)
    field = np.zeros((size, size))
    for octave in range(5):
        cells = 4 * 2 ** octave
        coarse = rng.random((cells + 3, cells + 3))
        fine = ndimage.zoom(coarse, size / cells, order=3, mode="grid-wrap")[:size, :size]
        field += fine / 2 ** octave
    field = (field - field.min()) / np.ptp(field)
    veins = np.exp(-((field - 0.55) / 0.025) ** 2)
    base = np.array([0.60, 0.55, 0.46]) * (0.8 + 0.35 * field[..., None])
    rgb = base * (1 - 0.45 * veins[..., None])
    return np.concatenate([np.clip(rgb, 0, 1), np.ones((size, size, 1))], axis=2).astype(np.float32)


def limestone_material(size: int):
    import bpy

    image = bpy.data.images.new("Column limestone", size, size, alpha=False)
    image.pixels.foreach_set(limestone_texture(size).ravel())
    image.pack()
    material = bpy.data.materials.new("Column limestone")
    tree = ext("operators.nodes").node_tree(material)
    nodes, links = tree.nodes, tree.links
    bsdf = next(n for n in nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    bsdf.inputs["Roughness"].default_value = 0.85
    texture = nodes.new("ShaderNodeTexImage")
    texture.image = image
    texture.location = (-400, 200)
    links.new(texture.outputs["Color"], bsdf.inputs["Base Color"])
    return material


def plain_mineral_material():
    """The high-poly's mineral colours in the baked material's shading (Principled, roughness 0.85), so its
    picture and the low-poly's differ only where the maps do."""
    import bpy

    material = bpy.data.materials.get("Mineral colour (plain)") or bpy.data.materials.new("Mineral colour (plain)")
    tree = ext("operators.nodes").node_tree(material)
    nodes, links = tree.nodes, tree.links
    nodes.clear()
    output = nodes.new("ShaderNodeOutputMaterial")
    bsdf = nodes.new("ShaderNodeBsdfPrincipled")
    bsdf.inputs["Roughness"].default_value = 0.85
    colour = nodes.new("ShaderNodeAttribute")
    colour.attribute_type = 'GEOMETRY'
    colour.attribute_name = "mineral_colour"
    links.new(colour.outputs["Color"], bsdf.inputs["Base Color"])
    links.new(bsdf.outputs["BSDF"], output.inputs["Surface"])
    return material


def difference(a: Path, b: Path) -> tuple[float, float]:
    """(mean absolute difference of two renders over every pixel, and over the pixels where either shows
    something other than the background), in 0–255 units per channel."""
    from PIL import Image

    x, y = (np.asarray(Image.open(p).convert("RGB"), dtype=np.float64) for p in (a, b))
    d = np.abs(x - y)
    # The background (sky and ground) is what the top-left corner and bottom rows show in both.
    background = np.median(np.concatenate([x[:8].reshape(-1, 3), y[:8].reshape(-1, 3)]), axis=0)
    stone = (np.abs(x - background).max(axis=2) > 12) | (np.abs(y - background).max(axis=2) > 12)
    return float(d.mean()), float(d[stone].mean()) if stone.any() else 0.0


def run(ext, R, scene, plan, collection, renders: Path, out: Path, timer, notes: list, render: bool) -> dict:
    """The scene; returns {picture name: path} for the contact sheets (empty without renders)."""
    import bpy

    weather_objects = ext("operators.weather_stone").weather_objects
    bake = ext("operators.bake").bake
    resolution = plan.asset_resolution
    voxel = 2.0 / resolution
    settings = dict(resolution=resolution, radius=plan.asset_radius, iterations=plan.asset_iterations, seed=3,
                    material_source="GRAINS", scale=5.0 * voxel, minerals=SANDSTONE, smoothing=plan.smoothing,
                    target_faces=0, keep_original=True, materials='SOURCE')
    with timer.step("asset: a UV-mapped, textured column (low-poly, 32 sides)"):
        column = column_object("Column", collection, texture_size=64 if plan.size <= 128 else 512)
        column.location = (-4.0, 0.0, 0.0)
        bpy.context.view_layer.update()
    with timer.step(f"asset: weathered {plan.asset_iterations}x (radius {plan.asset_radius:g}, resolution "
                    f"{resolution}), keeping its material and UV map"):
        (high,) = weather_objects(bpy.context, [column], notes=notes, **settings)
    with timer.step(f"asset: baked onto its low-poly ({plan.asset_bake} px maps)"):
        done = bake(bpy.context, high, size=plan.asset_bake, directory=str(out / "textures"),
                    samples=max(4, plan.samples // 2))
        low = done["object"]
    notes.append(f"asset: {len(column.data.polygons)}-face column, high-poly {len(high.data.polygons)} faces; "
                 f"baked {plan.asset_bake} px maps (cage {done['cage_extrusion']:.3g}, rays "
                 f"{done['max_ray_distance']:.3g}, deepest {done['max_depth']:.3g}) into "
                 f"{Path(done['paths']['normal']).parent}")
    normal = _normal_stats(done["paths"]["normal"])
    notes.append(f"asset: normal map texels bent more than 5 degrees: {normal:.1%}")
    R.shade_smooth(high)
    pictures, stone = {}, None
    if render:
        pictures, stone = compare(R, scene, column, high, low, renders, timer, notes)
    with timer.step(f"asset: aging sequence, {plan.asset_steps} steps in one pass"):
        steps = weather_objects(bpy.context, [column], notes=notes, sequence=True,
                                **dict(settings, iterations=plan.asset_steps))
    # Beside the column rather than on it: one step is always visible, whatever the frame.
    for obj in steps:
        R.shade_smooth(obj)
        obj.location.x += 1.5
    if render:
        pictures.update(aging_strip(R, scene, steps, renders, out, timer, pictures, stone))
    return pictures


def compare(R, scene, column, high, low, renders: Path, timer, notes: list) -> tuple[dict, float]:
    """The column, its weathered high-poly (textured, then in mineral colours) and the baked low-poly, one
    camera and one set of lights for all: framed once on the low-poly. Returns (pictures, the mean absolute
    difference over the stone)."""
    pictures = {}
    R.frame_camera(scene, [low], azimuth=-30.0, elevation=12.0, margin=0.9)
    with timer.step("render asset_source"):
        pictures["asset_source"] = R.render_alone(scene, column, renders / "asset_source.png")
    with timer.step("render asset_high_textured"):
        pictures["asset_high_textured"] = R.render_alone(scene, high, renders / "asset_high_textured.png")
    kept = [slot.material for slot in high.material_slots]
    plain = plain_mineral_material()
    for slot in high.material_slots:
        slot.material = plain
    with timer.step("render asset_high"):
        pictures["asset_high"] = R.render_alone(scene, high, renders / "asset_high.png")
    for slot, material in zip(high.material_slots, kept):
        slot.material = material
    with timer.step("render asset_low"):
        pictures["asset_low"] = R.render_alone(scene, low, renders / "asset_low.png")
    whole, stone = difference(pictures["asset_high"], pictures["asset_low"])
    notes.append(f"asset: mean absolute difference, high-poly (mineral colours) vs low-poly with its maps, same "
                 f"camera and lights: {whole:.2f} of 255 over the picture, {stone:.2f} over the stone")
    return pictures, stone


def aging_strip(R, scene, steps, renders: Path, out: Path, timer, pictures: dict, stone: float) -> dict:
    """One small render per step on its own frame, and the asset's contact sheet (with `pictures`)."""
    R.frame_camera(scene, [steps[0]], azimuth=-30.0, elevation=12.0, margin=0.9)
    pictures = dict(pictures)
    size = scene.render.resolution_x
    scene.render.resolution_x = scene.render.resolution_y = max(64, size // 2)
    try:
        for k, step in enumerate(steps, start=1):
            # The step's own frame: its keyframed visibility shows it and hides the others.
            scene.frame_set(scene.frame_start + k - 1)
            with timer.step(f"render aging_{k} (frame {scene.frame_current})"):
                pictures[f"aging_{k}"] = R.render_alone(scene, step, renders / f"aging_{k}.png")
    finally:
        scene.render.resolution_x = scene.render.resolution_y = size
        scene.frame_set(scene.frame_start)
    with timer.step("contact sheet asset"):
        keys = ["asset_source", "asset_high_textured", "asset_high", "asset_low"]
        captions = ["low-poly, textured", "weathered, same UVs", "high-poly", "low-poly + baked maps"]
        aging = [f"aging_{k}" for k in range(1, len(steps) + 1)]
        R.contact_sheet([pictures[k] for k in keys + aging],
                        captions + [f"frame {k}: {k}x" for k in range(1, len(steps) + 1)], out / "sheet_asset.png",
                        columns=4, title=f"Game asset: baked onto the low-poly (MAD {stone:.1f}/255 on the stone); "
                                         "aging along the timeline")
    return pictures


def _normal_stats(path: str) -> float:
    """Share of a normal map's texels bent more than 5 degrees from the surface normal (the background
    between islands reads straight up, so it counts as flat)."""
    import bpy

    image = bpy.data.images.load(path)
    image.colorspace_settings.name = 'Non-Color'
    values = np.empty(image.size[0] * image.size[1] * 4, np.float32)
    image.pixels.foreach_get(values)
    bpy.data.images.remove(image)
    n = values.reshape(-1, 4)[:, :3] * 2 - 1
    length = np.linalg.norm(n, axis=1)
    inside = length > 0.5
    angle = np.degrees(np.arccos(np.clip(n[inside, 2] / length[inside], -1, 1)))
    return float((angle > 5).mean())
