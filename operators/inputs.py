"""Reading what a job needs from Blender (main thread): the meshes, their bounds and the memory budget.

Everything is read before any work starts, so a refused or cancelled job has changed nothing.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..core.job.costs import Estimate
from ..core.job.run import estimate
from ..core.job.units import face_bounds, voxel_size_for

from ..core.settings import MIN_RESOLUTION, WeatherSettings, check_settings, standard_joints
from ..core.errors import WeatheringError
from ..core.surface.carry import CarryRequest
from ..core.job.process import WeatherJob
from ..core.job import memory
from . import image_stack, mesh_io
from ..core import schema
from .preferences import preferences
from .properties import weather_settings


def selected_meshes(context) -> list:
    return [obj for obj in context.selected_objects if obj.type == 'MESH']


@dataclass
class ObjectInput:
    name: str
    vertices: np.ndarray
    triangles: np.ndarray
    matrix: np.ndarray  # world matrix when read; results go back into this object's local space
    estimate: Estimate
    bounds: tuple  # (lower, upper) world bounds of the vertices its faces use
    voxel_size: Optional[float] = None  # its own, when the shared one is too coarse for it
    point_mask: Optional[np.ndarray] = None  # per vertex, from the Mask vertex group or attribute
    note: str = ""  # for the report: what was done with it other than asked
    hint: str = ""  # for a refusal about it: a fix that is not in the engine's message
    carry: Optional[CarryRequest] = None  # the source's surface data to map onto the result in the job (live)


def read_objects(context, objects, settings, mask: str = "", budget: Optional[int] = None) -> list[ObjectInput]:
    depsgraph = context.evaluated_depsgraph_get()
    inputs = []
    for obj in objects:
        vertices, triangles = mesh_io.world_mesh(obj, depsgraph)
        if len(triangles) == 0:
            raise WeatheringError(f"'{obj.name}' has no faces to weather")
        point_mask = mesh_io.point_mask(obj, depsgraph, mask) if mask else None
        if point_mask is not None and len(point_mask) != len(vertices):
            raise WeatheringError(f"'{obj.name}': its mask '{mask}' does not cover the evaluated mesh (a modifier "
                                  "changes the vertices and drops it); apply the modifiers or paint after them")
        matrix = mesh_io.matrix_to_numpy(obj.evaluated_get(depsgraph).matrix_world)
        if not np.isfinite(matrix).all():
            raise WeatheringError(f"'{obj.name}' has a transform that is not finite (NaN or infinity in its "
                                  "location, rotation or scale); fix its transform first")
        if abs(np.linalg.det(matrix[:3, :3])) < 1e-12:
            raise WeatheringError(f"'{obj.name}' is scaled to zero along an axis; fix its scale first")
        bounds = named(obj.name, face_bounds, vertices, triangles)
        inputs.append(ObjectInput(obj.name, vertices, triangles, matrix,
                                  named(obj.name, _estimate, *bounds, settings, budget, point_mask is not None),
                                  bounds, point_mask=point_mask))
    return inputs


def exposure_direction(name: str, scene=None) -> tuple:
    """The way the weather comes from, for an object whose -Z axis points the way it goes (a Sun lamp
    shines along its -Z): the object's world +Z. scene: the one being weathered, which the object must be in."""
    return object_z(name, scene, "Weather Object", "Weather From")


def object_z(name: str, scene=None, label: str = "Weather Object", instead: str = "Weather From") -> tuple:
    """The world +Z of the object `name` as a unit vector, refused (naming the setting `label` and what
    clearing it falls back to, `instead`) when it is gone, in another scene or scaled to nothing."""
    import bpy

    obj = bpy.data.objects.get(name)
    if obj is None:
        raise WeatheringError(f"the {label} '{name}' is gone (deleted or renamed); pick another, or clear "
                              f"it to use {instead}")
    if scene is not None and scene.objects.get(name) != obj:
        # Only this scene is evaluated: another scene's object has a stale transform (identity, weather
        # from above, when it is new) that would be read without a word.
        others = [s.name for s in bpy.data.scenes if s.objects.get(name) == obj]
        where = ("it is in scene " + ", ".join(f"'{n}'" for n in others) if others else "it is in no scene")
        raise WeatheringError(f"the {label} '{name}' is not in this scene ('{scene.name}'; {where}); link "
                              f"it into this scene, pick another, or clear it to use {instead}")
    z = mesh_io.matrix_to_numpy(obj.matrix_world)[:3, 2]
    if not np.isfinite(z).all() or float(np.linalg.norm(z)) < 1e-12:
        raise WeatheringError(f"the {label} '{name}' is scaled to zero or not finite; it points nowhere")
    return tuple(float(x) for x in z / np.linalg.norm(z))


def _estimate(lower, upper, settings, budget, directed=False):
    # The budget (and a mask, which keeps it dense) decides whether the job runs in tiles, whose figures the
    # memory check then compares.
    return estimate(lower, upper, settings, budget=budget, directed=directed)


def named(name: str, check, *args):
    """check(*args), with a refusal's message saying which object it is about."""
    try:
        return check(*args)
    except WeatheringError as e:
        raise WeatheringError(f"'{name}': {e}") from None


def shared_voxel_size(inputs: list[ObjectInput], settings: WeatherSettings,
                      budget: Optional[int] = None) -> WeatherSettings:
    """Several objects share the voxel size that `resolution` gives the largest of them.

    A set of assets weathered together then erodes by the same depth in world units, and every object
    sits on one world lattice, so the random perturbation agrees where they touch. An object that would be
    fewer voxels across than any resolution allows (a pebble beside a cliff) cannot be represented at that
    size, and the only fix would be to weather it on its own: it gets its own voxel size, as it would alone,
    and the report says so.
    """
    if len(inputs) < 2 or settings.voxel_size is not None:
        return settings
    largest = max(inputs, key=lambda i: voxel_size_for(*i.bounds, settings))
    size = voxel_size_for(*largest.bounds, settings)
    shared = dataclasses.replace(settings, voxel_size=size)
    for item in inputs:
        across = float(np.max(item.bounds[1] - item.bounds[0])) / size
        if across < MIN_RESOLUTION:
            item.voxel_size = voxel_size_for(*item.bounds, settings)
            item.estimate = _estimate(*item.bounds, settings, budget, item.point_mask is not None)
            item.note = (f"'{item.name}' was weathered at its own voxel size ({item.voxel_size:.3g}): at the "
                         f"one it would share with '{largest.name}' ({size:.3g}) it would be only "
                         f"{across:.2g} voxels across")
        else:
            item.estimate = _estimate(*item.bounds, shared, budget, item.point_mask is not None)
            if item is not largest:
                item.hint = (f"it shares the voxel size of '{largest.name}' ({size:.3g}); weathered on its own "
                             "it gets a finer one")
    return shared


def check_memory(inputs: list[ObjectInput], limit: Optional[int], source: Optional[str] = None) -> None:
    """Refuse before allocating: objects run one after another, so the biggest one sets the peak. source:
    what set the limit (``core.job.memory.limit_source``), which the refusal names."""
    if limit is None or not inputs:
        return
    worst = max(inputs, key=lambda i: i.estimate.peak_bytes)
    if worst.estimate.peak_bytes > limit:
        shape = "×".join(str(n) for n in worst.estimate.grid_shape)
        raise WeatheringError(f"'{worst.name}' "
                              + memory.over_budget(worst.estimate.peak_bytes, limit, source, f" (grid {shape})"))


def memory_budget(context) -> Optional[int]:
    prefs = preferences(context)
    return memory.memory_limit(prefs.memory_limit if prefs else 0.0)


def budget_source(context) -> Optional[str]:
    """What set memory_budget's figure (``core.job.memory.limit_source``)."""
    prefs = preferences(context)
    return memory.limit_source(prefs.memory_limit if prefs else 0.0)


def active_estimate(context):
    """(Estimate, budget) for the panel, from the active object's bounds and the scene settings.

    Returns None when there is nothing to estimate; raises WeatheringError when the settings are invalid
    or the mesh cannot be weathered (no faces, non-finite vertices).
    """
    obj = context.active_object
    if obj is None or obj.type != 'MESH':
        return None
    # The view layer's depsgraph is already evaluated; asking for a fresh one could evaluate during draw.
    bounds = mesh_io.world_bounds(obj, context.view_layer.depsgraph)
    settings = weather_settings(context.scene.stone_weathering)
    budget = memory_budget(context)
    # A mask keeps the job dense, as the operator's estimate knows from the mask it reads.
    directed = bool(context.scene.stone_weathering.mask)
    return estimate(bounds[0], bounds[1], settings, budget=budget, directed=directed), budget


def check_hollows(objects, props) -> None:
    """Hollows are drawn by the StoneWeathering material, which Materials: Source replaces with the
    source's own wherever it has one: refused then, rather than computed and dropped without a word.

    (Refused, not painted into copies of the source's materials: their node trees are the artist's, any
    shape at all, and a result whose materials differ from its source's is not what Source promises.)
    """
    if props.hollows == 'NONE' or props.materials != 'SOURCE':
        return
    for obj in objects:
        names = [slot.material.name for slot in obj.material_slots if slot.material is not None]
        if names:
            hollows = next(c.label for c in schema.setting("hollows").items if c.id == props.hollows)
            raise WeatheringError(
                f"'{obj.name}': Hollows ({hollows}) needs Materials: Minerals: it is drawn by the StoneWeathering "
                f"material, and Materials: Source gives the result the source's own "
                f"({', '.join(repr(n) for n in names)}); set Materials to Minerals, or Hollows to None")


def prepare_job(context, props, on_progress=None, objects=None) -> WeatherJob:
    """Read everything a job needs from Blender (meshes, images) and refuse what cannot work.

    props: any holder of WeatherProperties. objects: the meshes to weather (default: the selected ones).
    Raises WeatheringError before anything big is allocated.
    """
    objects = selected_meshes(context) if objects is None else [o for o in objects if o.type == 'MESH']
    if not objects:
        raise WeatheringError("Select one or more mesh objects to weather")
    if not props.keep_original:
        linked = next((obj for obj in objects if obj.library is not None), None)
        if linked is not None:
            raise WeatheringError(f"'{linked.name}' is linked from another file and cannot be replaced; "
                                  "turn Keep Original on")
    check_hollows(objects, props)
    settings = weather_settings(props)
    if props.exposure_object and props.exposure_strength > 0:
        direction = exposure_direction(props.exposure_object, context.scene)
        settings = dataclasses.replace(settings, exposure_direction=direction)
    if props.bedding_object and props.bedding_source == 'DIRECTION':
        bedding = object_z(props.bedding_object, context.scene, "Bedding Object", "Bedding Normal")
        # the joint sets are laid out about the bedding too
        joints = standard_joints(int(props.joint_sets), strike=float(props.joint_strike),
                                 spacing=float(props.joint_spacing), width=float(props.joint_width),
                                 jitter=float(props.joint_jitter), bedding=bedding)
        settings = dataclasses.replace(settings, bedding=bedding,
                                       material=dataclasses.replace(settings.material, joints=joints))
    check_settings(settings)
    budget = memory_budget(context)
    inputs = read_objects(context, objects, settings, props.mask, budget)
    settings = shared_voxel_size(inputs, settings, budget)
    check_memory(inputs, budget, budget_source(context))
    if props.material_source == 'IMAGE_STACK':
        images = image_stack.load_images(props.image_folder)
        settings = dataclasses.replace(settings, material=dataclasses.replace(settings.material, images=images))
    prefs = preferences(context)
    return WeatherJob(inputs, settings, on_progress, memory_budget=budget,
                      cluster=prefs.cluster_address if prefs else "")
