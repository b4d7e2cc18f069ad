"""Scene, light, camera and Cycles helpers for the main job, plus the contact sheet.

Works in the bpy module and in ``blender --background`` on Blender 4.2 to 5.3. It takes objects and makes
well-lit stone pictures of them; the stone shader itself is the extension's (``operators.shader``).

- :func:`reset_scene` empties the file (factory settings, no startup cube).
- :func:`setup_cycles` configures Cycles on the CPU with few samples and OpenImageDenoise when the build has
  it (falls back to no denoising, and says so).
- :func:`stone_material` is the extension's stone shader (``operators.shader.build_stone_nodes``) under a
  render material of its own name and feature size.
- :func:`build_stage` adds a neutral ground, a sun, an area fill light and a soft grey world.
- :func:`frame_camera` points a camera at objects so they fill the frame.
- :func:`render_objects` shows only the given objects, frames them and writes a PNG.
- :func:`contact_sheet` puts PNGs side by side with captions (numpy + PIL, no bpy).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable, Optional, Sequence

STAGE_COLLECTION = "Stage"


def extension():
    """The enabled extension (its operators' shader and node helpers), whether this module was imported from
    scripts/ or as scripts.render (the tests)."""
    try:
        import blender_setup
    except ImportError:
        from scripts import blender_setup

    return blender_setup.extension_module()


# --------------------------------------------------------------------------------------------- scene

def reset_scene():
    """Start from an empty scene (no cube, camera or light) and return it."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


def denoiser_available() -> bool:
    """True when this Cycles build has OpenImageDenoise (the bpy wheels and official builds do)."""
    try:
        import _cycles

        return bool(getattr(_cycles, "with_openimagedenoise", False))
    except ImportError:  # pragma: no cover - Cycles not built
        return False


def setup_cycles(scene, *, size: int = 480, samples: int = 24, denoise: bool = True) -> dict:
    """Cycles on the CPU, square ``size`` pixels, ``samples`` samples, AgX view. Returns what was set."""
    scene.render.engine = "CYCLES"
    cycles = scene.cycles
    cycles.device = "CPU"
    cycles.samples = int(samples)
    cycles.use_adaptive_sampling = True
    cycles.adaptive_threshold = 0.05
    # Opaque stone: few bounces are enough and keep the 2-core budget.
    cycles.max_bounces = 4
    cycles.diffuse_bounces = 2
    cycles.glossy_bounces = 1
    cycles.transmission_bounces = 0
    cycles.transparent_max_bounces = 0
    cycles.volume_bounces = 0
    cycles.caustics_reflective = False
    cycles.caustics_refractive = False
    used_denoiser = None
    if denoise and denoiser_available():
        try:
            cycles.use_denoising = True
            cycles.denoiser = "OPENIMAGEDENOISE"
            cycles.denoising_input_passes = "RGB_ALBEDO_NORMAL"
            cycles.denoising_prefilter = "ACCURATE"
            used_denoiser = "OpenImageDenoise"
        except (TypeError, AttributeError):
            cycles.use_denoising = False
    else:
        cycles.use_denoising = False
    render = scene.render
    render.resolution_x = render.resolution_y = int(size)
    render.resolution_percentage = 100
    render.film_transparent = False
    render.threads_mode = "AUTO"
    render.image_settings.file_format = "PNG"
    render.image_settings.color_mode = "RGB"
    render.image_settings.color_depth = "8"
    view = scene.view_settings
    for transform in ("AgX", "Filmic", "Standard"):
        try:
            view.view_transform = transform
            break
        except TypeError:
            continue
    try:
        view.look = "AgX - Medium High Contrast" if view.view_transform == "AgX" else "None"
    except TypeError:
        view.look = "None"
    view.exposure = -0.3
    return {"look": view.look, "size": int(size), "samples": int(samples), "denoiser": used_denoiser,
            "view_transform": view.view_transform}


# ----------------------------------------------------------------------------------------- materials

def stone_material(name: str = "Stone (render)", *, feature_size: float = 0.02,
                   depth_scale: float = 0.05, fallback_colour=(0.45, 0.41, 0.36)):
    """The extension's own stone shader (``operators.shader.build_stone_nodes``, the one a weathered result
    gets) in a material called ``name``, rebuilt on every call.

    feature_size: world size of one crystal of the speckle and bump (about a voxel or two).
    depth_scale: the weathering depth (world units) at which the surface is darkest (dirt in pits).
    Objects without the colour attribute ``mineral_colour`` render in ``fallback_colour``.
    """
    import bpy

    shader = extension().operators.shader
    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    shader.build_stone_nodes(mat, feature_size=feature_size, depth_scale=depth_scale,
                             fallback_colour=fallback_colour)
    return mat


def plain_material(name: str, colour, roughness: float = 0.9):
    import bpy

    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    tree = extension().operators.nodes.node_tree(mat)
    bsdf = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    bsdf.inputs["Base Color"].default_value = (*colour, 1.0)
    bsdf.inputs["Roughness"].default_value = roughness
    return mat


def assign_material(obj, mat):
    obj.data.materials.clear()
    obj.data.materials.append(mat)


def shade_smooth(obj):
    """Smooth shading without operators (works on any mesh, in any context)."""
    mesh = obj.data
    try:
        mesh.shade_smooth()  # 4.1+
    except AttributeError:  # pragma: no cover
        for poly in mesh.polygons:
            poly.use_smooth = True


# ------------------------------------------------------------------------------------------ staging

def _collection(name: str):
    import bpy

    col = bpy.data.collections.get(name)
    if col is None:
        col = bpy.data.collections.new(name)
        bpy.context.scene.collection.children.link(col)
    return col


def build_stage(scene, *, ground_colour=(0.32, 0.32, 0.31)):
    """Neutral ground plane, a warm sun, a cool area fill and a soft grey-blue world. Idempotent."""
    import bpy

    stage = _collection(STAGE_COLLECTION)
    if scene.world is None:
        scene.world = bpy.data.worlds.new("World")
    world = scene.world
    bg = next(n for n in extension().operators.nodes.node_tree(world).nodes if n.bl_idname == "ShaderNodeBackground")
    bg.inputs["Color"].default_value = (0.50, 0.56, 0.65, 1.0)
    bg.inputs["Strength"].default_value = 0.35

    if "Ground" not in bpy.data.objects:
        mesh = bpy.data.meshes.new("Ground")
        s = 1.0
        mesh.from_pydata([(-s, -s, 0), (s, -s, 0), (s, s, 0), (-s, s, 0)], [], [(0, 1, 2, 3)])
        ground = bpy.data.objects.new("Ground", mesh)
        stage.objects.link(ground)
        assign_material(ground, plain_material("Ground", ground_colour, 0.95))

    if "Sun" not in bpy.data.objects:
        sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
        sun.data.energy = 3.0
        sun.data.color = (1.0, 0.95, 0.86)
        sun.data.angle = math.radians(4.0)
        sun.rotation_euler = (math.radians(62), 0.0, math.radians(-75))  # raking: shows the relief
        stage.objects.link(sun)
    if "Fill" not in bpy.data.objects:
        fill = bpy.data.objects.new("Fill", bpy.data.lights.new("Fill", "AREA"))
        fill.data.color = (0.85, 0.9, 1.0)
        stage.objects.link(fill)
    if "Camera" not in bpy.data.objects:
        cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
        stage.objects.link(cam)
        scene.camera = cam
    return stage


def bounds(objects: Iterable) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """World-space axis-aligned bounds of the objects' bounding boxes."""
    from mathutils import Vector

    lo = [math.inf] * 3
    hi = [-math.inf] * 3
    for obj in objects:
        for corner in obj.bound_box:
            p = obj.matrix_world @ Vector(corner)
            for a in range(3):
                lo[a] = min(lo[a], p[a])
                hi[a] = max(hi[a], p[a])
    return tuple(lo), tuple(hi)


def frame_camera(scene, objects: Sequence, *, azimuth: float = -35.0, elevation: float = 24.0,
                 lens: float = 60.0, margin: float = 0.82, box=None):
    """Aim the stage camera at the objects from (azimuth, elevation) degrees, far enough that their
    bounding sphere fits with ``margin``; move ground and lights to suit the objects' size.
    ``box`` = (lower, upper) frames that part of the objects instead (a close-up)."""
    import bpy
    from mathutils import Vector

    bpy.context.view_layer.update()  # matrix_world is stale after moving objects until the depsgraph runs
    lo, hi = bounds(objects)
    ground_z = lo[2]
    if box is not None:
        lo, hi = tuple(box[0]), tuple(box[1])
    centre = Vector([(a + b) / 2 for a, b in zip(lo, hi)])
    extent = Vector([b - a for a, b in zip(lo, hi)])
    radius = 0.5 * extent.length
    cam = bpy.data.objects["Camera"]
    cam.data.lens = lens
    cam.data.sensor_fit = "AUTO"
    half_fov = 0.5 * cam.data.angle
    distance = margin * radius / math.sin(half_fov)
    az, el = math.radians(azimuth), math.radians(elevation)
    direction = Vector((math.sin(az) * math.cos(el), -math.cos(az) * math.cos(el), math.sin(el)))
    cam.location = centre + direction * distance
    cam.rotation_euler = (-direction).to_track_quat("-Z", "Y").to_euler()
    cam.data.clip_start = distance * 0.01
    cam.data.clip_end = distance * 10
    scene.camera = cam

    ground = bpy.data.objects["Ground"]
    ground.location = (centre.x, centre.y, ground_z)
    ground.scale = (radius * 30, radius * 30, 1)
    fill = bpy.data.objects["Fill"]
    fill_dir = Vector((-math.sin(az + 1.9), math.cos(az + 1.9), 0.6)).normalized()
    fill.location = centre + fill_dir * radius * 4
    fill.rotation_euler = (-fill_dir).to_track_quat("-Z", "Y").to_euler()
    fill.data.size = radius * 3
    fill.data.energy = 25.0 * radius * radius
    return cam


def render_objects(scene, objects: Sequence, path, **camera) -> Path:
    """Render only ``objects`` (plus the stage) to ``path`` (PNG)."""
    import bpy

    keep = {o.name for o in objects}
    stage = bpy.data.collections.get(STAGE_COLLECTION)
    staged = {o.name for o in stage.objects} if stage else set()
    for obj in scene.objects:
        hidden = obj.name not in keep and obj.name not in staged
        obj.hide_render = hidden
    frame_camera(scene, objects, **camera)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    return path


def render_alone(scene, obj, path: Path, *, ground: bool = True) -> Path:
    """Render only `obj` (and the stage, the ground too unless `ground` is False) with the camera as it is."""
    import bpy

    stage = bpy.data.collections.get(STAGE_COLLECTION)
    staged = {o.name for o in stage.objects} if stage else set()
    for other in scene.objects:
        other.hide_render = other != obj and (other.name not in staged or (other.name == "Ground" and not ground))
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    scene.objects["Ground"].hide_render = False
    return path


# ------------------------------------------------------------------------------------ contact sheet

def contact_sheet(images: Sequence, captions: Sequence[str], path, *, columns: Optional[int] = None,
                  title: str = "", tile: int = 320, pad: int = 8) -> Path:
    """Lay PNGs out in a grid with a caption under each (and an optional title); write a PNG.

    images: paths or PIL images. Pure PIL/numpy so it also runs without bpy.
    """
    from PIL import Image, ImageDraw

    if len(images) != len(captions):
        raise ValueError("one caption per image")
    columns = columns or len(images)
    rows = math.ceil(len(images) / columns)
    font = _font(16)
    title_font = _font(20)
    caption_h = 26
    title_h = 34 if title else 0
    width = columns * tile + (columns + 1) * pad
    height = title_h + rows * (tile + caption_h) + (rows + 1) * pad
    sheet = Image.new("RGB", (width, height), (24, 24, 26))
    draw = ImageDraw.Draw(sheet)
    if title:
        draw.text((pad + 2, pad + 4), title, fill=(235, 235, 235), font=title_font)
    for n, (img, caption) in enumerate(zip(images, captions)):
        im = img if isinstance(img, Image.Image) else Image.open(img)
        im = im.convert("RGB")
        im.thumbnail((tile, tile), Image.LANCZOS)
        r, c = divmod(n, columns)
        x = pad + c * (tile + pad)
        y = title_h + pad + r * (tile + caption_h + pad)
        sheet.paste(im, (x + (tile - im.width) // 2, y + (tile - im.height) // 2))
        tw = draw.textlength(caption, font=font) if hasattr(draw, "textlength") else 8 * len(caption)
        draw.text((x + (tile - tw) / 2, y + tile + 4), caption, fill=(220, 220, 220), font=font)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(path)
    return path


def _font(size: int):
    from PIL import ImageFont

    for name in ("DejaVuSans.ttf", "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf", "Arial.ttf"):
        try:
            return ImageFont.truetype(name, size)
        except OSError:
            continue
    try:
        return ImageFont.load_default(size=size)  # Pillow >= 10.1
    except TypeError:  # pragma: no cover
        return ImageFont.load_default()
