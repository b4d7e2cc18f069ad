"""The source's surface data on the weathered result: UV maps, material slots, point attributes.

The source is read on the main thread before the job starts (``read_sources``), from the same evaluated
mesh the job weathers, and carried onto each result after it is written (``carry_over``) with
``core.surface``: every result vertex takes the values at its nearest point of the source surface, every
face the material of its nearest source face, and a face across a UV seam all its corners from one island.
A live preview's mapping runs in its child process instead (``carry_request`` goes with the job, the
child answers ``core.surface.carry.Carried``), and its swap only writes the arrays (``write_carried``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import bpy
import numpy as np

from ..core.errors import WeatheringError
from ..core.surface.carry import Carried, CarryRequest, carry
from . import mesh_io

# The result's own attributes, which the source's (a result weathered again) must not replace.
OWN_ATTRIBUTES = {mesh_io.COLOUR_ATTRIBUTE, mesh_io.INDEX_ATTRIBUTE, mesh_io.DEPTH_ATTRIBUTE}
# Point attributes that carry over, with the foreach key and width of their values.
CARRIED_TYPES = {'FLOAT': ("value", 1), 'FLOAT2': ("vector", 2), 'FLOAT_VECTOR': ("vector", 3),
                 'FLOAT_COLOR': ("color", 4), 'BYTE_COLOR': ("color", 4)}

@dataclass
class SourceSurface:
    """What a result can take from its source, in world space."""

    name: str
    vertices: np.ndarray
    triangles: np.ndarray  # (T, 3) vertex indices
    triangle_polygons: np.ndarray  # (T,) the polygon each triangle belongs to
    polygon_materials: np.ndarray  # (P,) material slot indices
    materials: list  # the source's slot materials (None for an empty slot)
    uv_maps: dict = field(default_factory=dict)  # name -> (T, 3, 2) UVs at the triangle corners
    active_uv: Optional[str] = None
    render_uv: Optional[str] = None
    attributes: dict = field(default_factory=dict)  # name -> (data type, (V, width) values)
    active_colour: Optional[str] = None
    render_colour: Optional[str] = None

    @property
    def has_materials(self) -> bool:
        return any(m is not None for m in self.materials)


def read_source(obj, depsgraph, with_uv_maps: bool = True, with_attributes: bool = True) -> SourceSurface:
    """The evaluated object's surface data (what the job weathers: modifiers applied, world space); without
    `with_uv_maps` or `with_attributes` those are left unread (a live preview carries neither)."""
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        mesh.calc_loop_triangles()
        count = len(mesh.loop_triangles)
        triangles = _read(mesh.loop_triangles, "vertices", np.int32, count * 3).reshape(-1, 3).astype(np.int64)
        loops = _read(mesh.loop_triangles, "loops", np.int32, count * 3).reshape(-1, 3)
        polygons = _read(mesh.loop_triangles, "polygon_index", np.int32, count).astype(np.int64)
        polygon_materials = _read(mesh.polygons, "material_index", np.int32, len(mesh.polygons))
        co = _read(mesh.vertices, "co", np.float32, len(mesh.vertices) * 3).reshape(-1, 3).astype(np.float64)
        uv_maps = {}
        for layer in (mesh.uv_layers if with_uv_maps else ()):
            uv = _read(layer.uv, "vector", np.float32, len(mesh.loops) * 2).reshape(-1, 2).astype(np.float64)
            uv_maps[layer.name] = uv[loops]
        active_uv = mesh.uv_layers.active.name if mesh.uv_layers.active else None
        render_uv = next((layer.name for layer in mesh.uv_layers if layer.active_render), None)
        attributes = {}
        for attribute in (mesh.attributes if with_attributes else ()):
            if (attribute.domain != 'POINT' or attribute.data_type not in CARRIED_TYPES
                    or attribute.name.startswith(".") or attribute.is_internal or attribute.is_required
                    or attribute.name in OWN_ATTRIBUTES):
                continue
            key, width = CARRIED_TYPES[attribute.data_type]
            values = _read(attribute.data, key, np.float32, len(mesh.vertices) * width)
            attributes[attribute.name] = (attribute.data_type, values.reshape(len(mesh.vertices), width))
        colours = mesh.color_attributes
        active_colour = colours.active_color.name if colours.active_color is not None else None
        render = colours.render_color_index
        render_colour = colours[render].name if 0 <= render < len(colours) else None
    finally:
        evaluated.to_mesh_clear()
    matrix = mesh_io.matrix_to_numpy(evaluated.matrix_world)
    world = co @ matrix[:3, :3].T + matrix[:3, 3]
    materials = [slot.material for slot in obj.material_slots]
    return SourceSurface(obj.name, world, triangles, polygons, polygon_materials, materials, uv_maps, active_uv,
                         render_uv, attributes, active_colour, render_colour)


def read_sources(context, inputs, with_uv_maps: bool = True, with_attributes: bool = True) -> dict:
    """The surfaces of a job's inputs by name, read now, before anything runs (a job's objects may change
    while it runs in a child process); `with_uv_maps` and `with_attributes` as for :func:`read_source`."""
    depsgraph = context.evaluated_depsgraph_get()
    surfaces = {}
    for item in inputs:
        obj = bpy.data.objects.get(item.name)
        if obj is not None and obj.type == 'MESH':
            surfaces[item.name] = read_source(obj, depsgraph, with_uv_maps, with_attributes)
    return surfaces


def _read(collection, key, dtype, count):
    values = np.empty(count, dtype=dtype)
    if count:
        collection.foreach_get(key, values)
    return values


def carry_request(surface: SourceSurface, mode: str, voxel_size: float, matrix,
                  uv_maps: bool = True, attributes: bool = True) -> Optional[CarryRequest]:
    """What a result in the space of `matrix` is to take from `surface` (``core.surface.carry``), or None
    when there is nothing to carry: no UV map or attribute (or they are left out), and `mode` 'MINERALS'
    or a source without materials."""
    request = CarryRequest(surface.vertices, surface.triangles, np.asarray(matrix, np.float64), float(voxel_size),
                           uv_maps=dict(surface.uv_maps) if uv_maps else {},
                           attributes=({name: values for name, (_, values) in surface.attributes.items()}
                                       if attributes else {}))
    if mode == 'SOURCE' and surface.has_materials:
        request.triangle_materials = surface.polygon_materials[surface.triangle_polygons]
    return request if request.wanted else None


def carry_over(obj, surface: SourceSurface, mode: str, voxel_size: float, index=None, matrix=None) -> dict:
    """Give `obj` (a result, its mesh already written) the source's UV maps, materials and point attributes.

    mode: 'SOURCE' keeps the source's material slots when it has materials, 'MINERALS' keeps what the
    result has (StoneWeathering). index: a ``core.surface.nearest.SurfaceIndex`` of the source to reuse (the
    aging sequence's steps share one). Returns what was done (:func:`write_carried`) and ``index`` for reuse.
    matrix: the world matrix of the mesh's space (default the object's; a live result's mesh is in its
    source's space, wherever the result itself was moved).
    """
    mesh = obj.data
    matrix = mesh_io.matrix_to_numpy(obj.matrix_world) if matrix is None else np.asarray(matrix, np.float64)
    request = carry_request(surface, mode, voxel_size, matrix)
    if request is None:
        # nothing to carry: no surface query (a second or more on a big result)
        return {"uv_maps": [], "seam_faces": {}, "materials": False, "attributes": [], "index": index}
    count = len(mesh.vertices)
    local = _read(mesh.attributes["position"].data, "vector", np.float32, count * 3).reshape(-1, 3)
    world = local.astype(np.float64) @ matrix[:3, :3].T + matrix[:3, 3]
    corner_vertices = _read(mesh.attributes[".corner_vert"].data, "value", np.int32, len(mesh.loops))
    faces = len(mesh.polygons)
    if len(mesh.loops) == 3 * faces:
        # Every face has at least three corners, so here each has three (marching cubes' triangles): no
        # need to read loop_total through MeshPolygon, a hundred times slower than the corner attribute.
        corner_faces = np.repeat(np.arange(faces), 3)
    else:
        corner_faces = np.repeat(np.arange(faces), _read(mesh.polygons, "loop_total", np.int32, faces))
    carried, index = carry(request, world, corner_vertices, corner_faces, faces, index)
    done = write_carried(obj, surface, carried, mode)
    done["index"] = index
    return done


def write_carried(obj, surface: SourceSurface, carried: Carried, mode: str) -> dict:
    """Write `carried` (mapped for `obj`'s mesh as it is now) into it: UV maps, point attributes, the
    source's material slots and face materials. Only foreach_set work: what a live swap does on the main
    thread. Returns what was done: ``uv_maps``, ``seam_faces`` (per UV map, the faces that straddled a
    seam), ``materials`` (True when the source's slots were kept) and ``attributes``."""
    mesh = obj.data
    done = {"uv_maps": [], "seam_faces": {}, "materials": False, "attributes": []}
    for name, corner_uvs in carried.corner_uvs.items():
        layer = mesh.uv_layers.new(name=name, do_init=False)
        if layer is None:
            raise WeatheringError(f"'{obj.name}' cannot take the UV map '{name}': a mesh holds at most "
                                  f"{len(mesh.uv_layers)} UV maps")
        layer.uv.foreach_set("vector", np.asarray(corner_uvs, np.float32).ravel())
        done["uv_maps"].append(layer.name)
        done["seam_faces"][layer.name] = carried.seam_faces.get(name, 0)
    for layer in mesh.uv_layers:
        if layer.name == surface.active_uv:
            mesh.uv_layers.active = layer
        layer.active_render = layer.name == (surface.render_uv or surface.active_uv)

    for name, values in carried.point_values.items():
        if name in mesh.attributes or name not in surface.attributes:
            continue
        data_type = surface.attributes[name][0]
        key, _width = CARRIED_TYPES[data_type]
        attribute = mesh.attributes.new(name, data_type, 'POINT')
        attribute.data.foreach_set(key, np.asarray(values, np.float32).ravel())
        done["attributes"].append(name)

    if mode == 'SOURCE' and surface.has_materials and carried.face_materials is not None:
        mesh.materials.clear()
        for material in surface.materials:
            mesh.materials.append(material)
        slots = max(len(surface.materials), 1)
        # The generic attribute takes the buffer in one copy; MeshPolygon's wrapper is a few hundred times slower.
        index = mesh.attributes.get("material_index") or mesh.attributes.new("material_index", 'INT', 'FACE')
        index.data.foreach_set("value", np.clip(carried.face_materials, 0, slots - 1).astype(np.int32))
        done["materials"] = True
        # The source's shaders read its colours by name or, unnamed, the render colour: point them at the
        # source's again.
        colours = mesh.color_attributes
        for name, setter in ((surface.render_colour, "render"), (surface.active_colour, "active")):
            if name is not None and name in colours:
                position = next(i for i, a in enumerate(colours) if a.name == name)
                if setter == "render":
                    colours.render_color_index = position
                else:
                    colours.active_color_index = position
    mesh.update()
    return done


def summary(name: str, done: dict) -> str:
    """One report line: what the result took from its source."""
    parts = []
    if done["uv_maps"]:
        seams = sum(done["seam_faces"].values())
        parts.append(f"UV map{'s' if len(done['uv_maps']) > 1 else ''} "
                     + ", ".join(f"'{n}'" for n in done["uv_maps"])
                     + f" ({seams} face{'' if seams == 1 else 's'} across UV seams kept to one island)")
    if done["materials"]:
        parts.append("its materials")
    if done["attributes"]:
        parts.append("attribute" + ("s " if len(done["attributes"]) > 1 else " ")
                     + ", ".join(f"'{n}'" for n in done["attributes"]))
    return f"'{name}' kept " + "; ".join(parts) if parts else ""


def carry_over_results(written, surfaces: dict, inputs, mode: str) -> list:
    """carry_over for every written result (its record names its source), one index per source (an aging
    sequence's steps share it); returns a report line per source."""
    sizes = {item.name: item.estimate.voxel_size for item in inputs}
    indexes, lines = {}, {}
    for obj in written:
        source = obj.stone_weathering.source
        surface = surfaces.get(source)
        if surface is None:
            continue
        done = carry_over(obj, surface, mode, sizes[source], indexes.get(source))
        indexes[source] = done["index"]
        lines[source] = summary(obj.name, done)
    return [line for line in lines.values() if line]
