"""One bake of a weathered result onto a copy of its source, as steps (``BakeRun``): the baked copy and its
name, the maps' images, the materials the high-poly shows while each map is baked and the one the copy gets,
the partial files renamed when all four are written. ``operators.bake`` runs the steps at once (``bake()``),
``operators.bake_modal`` one map per Blender job; ``operators.bake_checks`` says what is refused."""
from __future__ import annotations

import contextlib
import os

import bpy
import numpy as np

from ..core.errors import WeatheringError
from . import mesh_io
from .bake_checks import (CLEAR, COVER_SAMPLES, MAX_FLAT_UV, MIN_COVERED, baked_texels, check_bake, check_reach,
                          check_size, island_texels, uv_without_area)
from .nodes import node_tree, socket
from .scene import beside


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


def _voxel_size(result, source) -> float:
    """The voxel size the result was made at: its source's longest side over the recorded resolution."""
    corners = np.array([tuple(source.matrix_world @ _vector(c)) for c in source.bound_box])
    return float(np.max(corners.max(axis=0) - corners.min(axis=0))) / max(int(result.stone_weathering.resolution), 1)


def _vector(c):
    from mathutils import Vector

    return Vector(c)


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
    beside(context, source).objects.link(copy)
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
    tree = node_tree(material)
    tree.nodes.clear()
    return tree.nodes, tree.links


def baked_material(name: str, images: dict, uv_map: str, max_depth: float):
    """Principled BSDF with base colour = colour × occlusion and the normal map through a Normal Map node
    on `uv_map`; the depth map feeds a Map Range (0–1 → 0–max_depth world units) labelled for masks."""
    material = bpy.data.materials.new(name)
    nodes, links = _nodes(material)
    output = nodes.new("ShaderNodeOutputMaterial")
    output.location = (700, 0)
    bsdf = nodes.new("ShaderNodeBsdfPrincipled")
    bsdf.location = (400, 0)
    socket(bsdf.inputs, "Roughness").default_value = 0.85
    links.new(socket(bsdf.outputs, "BSDF"), socket(output.inputs, "Surface"))
    uv = nodes.new("ShaderNodeUVMap")
    uv.uv_map = uv_map
    uv.location = (-900, 0)
    textures = {}
    for row, key in enumerate(MAPS):
        node = nodes.new("ShaderNodeTexImage")
        node.name = node.label = f"Baked {key}"
        node.image = images[key]
        node.location = (-600, 300 - 280 * row)
        links.new(socket(uv.outputs, "UV"), socket(node.inputs, "Vector"))
        textures[key] = node
    shade = nodes.new("ShaderNodeMix")
    shade.data_type = 'RGBA'
    shade.blend_type = 'MULTIPLY'
    shade.name = shade.label = "Colour × occlusion"
    shade.location = (-250, 300)
    socket(shade.inputs, "Factor_Float").default_value = 1.0
    links.new(socket(textures["colour"].outputs, "Color"), socket(shade.inputs, "A_Color"))
    links.new(socket(textures["occlusion"].outputs, "Color"), socket(shade.inputs, "B_Color"))
    links.new(socket(shade.outputs, "Result_Color"), socket(bsdf.inputs, "Base Color"))
    normal = nodes.new("ShaderNodeNormalMap")
    normal.space = 'TANGENT'
    normal.uv_map = uv_map
    normal.location = (-250, -300)
    links.new(socket(textures["normal"].outputs, "Color"), socket(normal.inputs, "Color"))
    links.new(socket(normal.outputs, "Normal"), socket(bsdf.inputs, "Normal"))
    depth = nodes.new("ShaderNodeMapRange")
    depth.name = depth.label = f"Weathering depth (0 to {max_depth:.4g} world units)"
    depth.location = (-250, -650)
    socket(depth.inputs, "To Max").default_value = float(max_depth)
    links.new(socket(textures["depth"].outputs, "Color"), socket(depth.inputs, "Value"))
    # glTF keeps occlusion as a map of its own (the exporter reads a "glTF Material Output" group's
    # Occlusion input), so an exported asset shades colour × occlusion as the material here does.
    gltf = nodes.new("ShaderNodeGroup")
    gltf.node_tree = _gltf_output_group()
    gltf.location = (400, -500)
    split = nodes.new("ShaderNodeSeparateColor")
    split.location = (100, -500)
    links.new(socket(textures["occlusion"].outputs, "Color"), socket(split.inputs, "Color"))
    links.new(socket(split.outputs, "Red"), gltf.inputs["Occlusion"])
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
        links.new(socket(diffuse.outputs, "BSDF"), socket(output.inputs, "Surface"))
        return material
    read = nodes.new("ShaderNodeAttribute")
    read.attribute_type = 'GEOMETRY'
    read.attribute_name = attribute
    emission = nodes.new("ShaderNodeEmission")
    if scale != 1.0:
        divide = nodes.new("ShaderNodeMath")
        divide.operation = 'MULTIPLY'
        socket(divide.inputs, "Value_001").default_value = scale
        links.new(socket(read.outputs, "Fac"), socket(divide.inputs, "Value"))
        links.new(socket(divide.outputs, "Value"), socket(emission.inputs, "Color"))
    else:
        links.new(socket(read.outputs, "Color"), socket(emission.inputs, "Color"))
    links.new(socket(emission.outputs, "Emission"), socket(output.inputs, "Surface"))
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
