"""``bpy.ops.object.weather_stone_bake``: a weathered result baked onto a copy of its source.

Game and film pipelines want the original low-poly mesh with maps, not a million marching-cubes triangles.
This bakes the active weathered result (the high-poly) with Cycles, selected-to-active, onto
``<source>_baked``, a copy of its source (the record on the result names it), through the source's active
UV map: a tangent-space normal map (16-bit PNG), ambient occlusion, the mineral colour and the weathering
depth as grey (16-bit, 1 = the deepest point, whose depth in world units the material and the report
give). The copy gets a material wired to the maps; the source and the result are left as they were.

Rays start outside the low-poly by the largest weathering depth plus a margin (cage extrusion) and reach
as far again (max ray distance), so the deepest pit is found from wherever the original surface was.
The four bakes run one after another in this process: Blender offers no way to stop a bake started from a
script, so this operator cannot be cancelled once it runs (it prints a line per map, and shows progress).
"""
from __future__ import annotations

import os
import bpy
import numpy as np
from bpy.props import BoolProperty, IntProperty, StringProperty

from ..core.errors import WeatheringError
from . import mesh_io
from .weather_stone import progress_printer

MAPS = ("normal", "occlusion", "colour", "depth")
# Rays start this many voxels beyond the largest depth: a result may stand proud of its original by up
# to a voxel, and the cage of a low-poly is its surface pushed out along smoothed normals.
MARGIN_VOXELS = 2.0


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
    if len(source.data.polygons) == 0:
        raise WeatheringError(f"'{source.name}' has no faces to bake onto")
    if not source.data.uv_layers and not smart_uv:
        raise WeatheringError(f"'{source.name}' has no UV map to bake into; unwrap it, or turn on Smart UV "
                              "Project to unwrap the baked copy (the source stays as it is)")
    return source


def _voxel_size(result, source) -> float:
    """The voxel size the result was made at: its source's longest side over the recorded resolution."""
    corners = np.array([tuple(source.matrix_world @ _vector(c)) for c in source.bound_box])
    return float(np.max(corners.max(axis=0) - corners.min(axis=0))) / max(int(result.stone_weathering.resolution), 1)


def _vector(c):
    from mathutils import Vector

    return Vector(c)


def baked_copy(context, source, smart_uv: bool):
    """``<source>_baked``: the source object and mesh copied (modifiers, transform, UV maps), in its
    collection, with no material yet; unwrapped with Smart UV Project when it has no UV map."""
    copy = source.copy()
    copy.data = source.data.copy()
    copy.name = copy.data.name = f"{source.name}_baked"
    copy.animation_data_clear()
    in_scene = set(context.scene.collection.children_recursive)
    collection = next((c for c in source.users_collection if c.library is None and c in in_scene),
                      context.scene.collection)
    collection.objects.link(copy)
    copy.data.materials.clear()
    if not copy.data.uv_layers:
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


def _gltf_output_group():
    """The node group Blender's glTF exporter looks for by name to find the occlusion map."""
    name = "glTF Material Output"
    group = bpy.data.node_groups.get(name)
    if group is None:
        group = bpy.data.node_groups.new(name, "ShaderNodeTree")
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


def bake(context, result, *, size: int = 2048, directory: str = "//textures/", samples: int = 16,
         margin: int = 16, smart_uv: bool = False, progress=None) -> dict:
    """Bake `result` onto a copy of its source; returns {"object", "paths", "cage_extrusion",
    "max_ray_distance", "max_depth", "uv_map"}. Raises WeatheringError before changing anything when it
    cannot bake. progress(fraction, message) hears about each map."""
    report = progress or (lambda fraction, message: None)
    source = check_bake(result, smart_uv)
    if int(size) < 8:
        raise WeatheringError(f"the map size must be at least 8 pixels, got {size}")
    folder = output_directory(directory)
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as e:
        raise WeatheringError(f"cannot make the folder {folder} for the maps: {e.strerror}; choose another") from None
    if not os.access(folder, os.W_OK):
        raise WeatheringError(f"the folder {folder} is not writable; choose another")
    depth = mesh_io.read_attribute(result.data, mesh_io.DEPTH_ATTRIBUTE)
    max_depth = float(depth.max()) if len(depth) else 0.0
    voxel = _voxel_size(result, source)
    extrusion, reach = bake_reach(max_depth, voxel)

    scene = context.scene
    saved = {"engine": scene.render.engine, "hidden": {o.name: o.hide_render for o in scene.objects},
             "result": (result.hide_viewport, result.hide_get()),
             "selected": [o.name for o in context.selected_objects],
             "active": context.view_layer.objects.active.name if context.view_layer.objects.active else None}
    copy = baked_copy(context, source, smart_uv)
    uv_map = copy.data.uv_layers.active.name
    images = {key: _new_image(f"{source.name}_{key}", int(size), key == "colour") for key in MAPS}
    material = baked_material(f"{source.name}_baked", images, uv_map, max_depth)
    # The bakes write into image nodes of a material that reads nothing: the final one reads the maps,
    # which Blender would call a circular dependency while they are being written.
    target = bpy.data.materials.new("Stone Weathering bake: target")
    nodes, _ = _nodes(target)
    for key in MAPS:
        node = nodes.new("ShaderNodeTexImage")
        node.name = key
        node.image = images[key]
    copy.data.materials.append(target)
    copy.data.polygons.foreach_set("material_index", np.zeros(len(copy.data.polygons), dtype=np.int32))
    stand_ins = {"plain": _emission_material("Stone Weathering bake: geometry", ""),
                 "colour": _emission_material("Stone Weathering bake: colour", mesh_io.COLOUR_ATTRIBUTE),
                 "depth": _emission_material("Stone Weathering bake: depth", mesh_io.DEPTH_ATTRIBUTE,
                                             1.0 / max_depth if max_depth > 0 else 0.0)}
    slots = [slot.material for slot in result.material_slots]
    cycles_samples = scene.cycles.samples
    paths = {}
    try:
        scene.render.engine = 'CYCLES'
        scene.cycles.samples = int(samples)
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
        kinds = {"normal": ('NORMAL', "plain"), "occlusion": ('AO', "plain"), "colour": ('EMIT', "colour"),
                 "depth": ('EMIT', "depth")}
        for n, key in enumerate(MAPS):
            kind, stand_in = kinds[key]
            report(n / len(MAPS), f"baking {key}")
            for slot in result.material_slots:
                slot.material = stand_ins[stand_in]
            target.node_tree.nodes.active = target.node_tree.nodes[key]
            try:
                outcome = bpy.ops.object.bake(
                    type=kind, use_selected_to_active=True, cage_extrusion=extrusion, max_ray_distance=reach,
                    margin=int(margin), margin_type='EXTEND', normal_space='TANGENT', target='IMAGE_TEXTURES',
                    use_clear=True, uv_layer=uv_map, use_cage=False)
            except RuntimeError as e:
                text = str(e).replace("Error: ", "").strip().splitlines()
                raise WeatheringError(f"Blender's bake of the {key} map failed: {text[0] if text else e}") from None
            if 'FINISHED' not in outcome:
                raise WeatheringError(f"Blender's bake of the {key} map gave up ({', '.join(outcome)})")
            path = os.path.join(folder, f"{source.name}_{key}.png")
            image = images[key]
            image.filepath_raw = path
            image.file_format = 'PNG'
            image.save()
            paths[key] = path
            report((n + 1) / len(MAPS), f"wrote {path}")
    except Exception:
        bpy.data.objects.remove(copy)
        bpy.data.materials.remove(material)
        for image in images.values():
            bpy.data.images.remove(image)
        raise
    finally:
        for slot, original in zip(result.material_slots, slots):
            slot.material = original
        if not slots:
            result.data.materials.clear()
        for stand_in in stand_ins.values():
            bpy.data.materials.remove(stand_in)
        if copy.name in bpy.data.objects:
            copy.data.materials[0] = material
        bpy.data.materials.remove(target)
        scene.render.engine = saved["engine"]
        scene.cycles.samples = cycles_samples
        for name, hidden in saved["hidden"].items():
            obj = bpy.data.objects.get(name)
            if obj is not None:
                obj.hide_render = hidden
        result.hide_viewport = saved["result"][0]
        result.hide_set(saved["result"][1])
    if bpy.data.filepath:
        for image in images.values():
            image.filepath = bpy.path.relpath(image.filepath_raw)
    for obj in context.selected_objects:
        obj.select_set(False)
    copy.select_set(True)
    context.view_layer.objects.active = copy
    return {"object": copy, "paths": paths, "cage_extrusion": extrusion, "max_ray_distance": reach,
            "max_depth": max_depth, "uv_map": uv_map}


class OBJECT_OT_weather_stone_bake(bpy.types.Operator):
    """Bake the active weathered result onto a copy of its source: normal, occlusion, colour and depth maps"""

    bl_idname = "object.weather_stone_bake"
    bl_label = "Bake onto Original"
    bl_options = {'REGISTER', 'UNDO'}

    size: IntProperty(name="Size", description="Width and height of each map in pixels", default=2048, min=8,
                      soft_max=8192, max=16384)
    directory: StringProperty(
        name="Folder",
        description="Where the maps are written as <source>_normal.png, _occlusion.png, _colour.png and "
                    "_depth.png; // is the .blend's folder (the current working directory for a file never saved)",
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
        if context.mode != 'OBJECT':
            cls.poll_message_set("Switch to Object Mode to bake")
            return False
        obj = context.active_object
        if obj is None or not obj.stone_weathering.source:
            cls.poll_message_set("Make a weathered result the active object to bake it onto its original")
            return False
        return True

    def execute(self, context):
        show = progress_printer("Stone Weathering bake") if bpy.app.background else None
        wm = context.window_manager
        if not bpy.app.background:
            wm.progress_begin(0, 100)
            show = (lambda fraction, _message: wm.progress_update(fraction * 100))
        try:
            done = bake(context, context.active_object, size=self.size, directory=self.directory,
                        samples=self.samples, margin=self.margin, smart_uv=self.smart_uv, progress=show)
        except WeatheringError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        finally:
            if not bpy.app.background:
                wm.progress_end()
        self.report({'INFO'}, summary(done))
        return {'FINISHED'}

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

