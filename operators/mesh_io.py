"""The one place Blender meshes become numpy arrays and back.

Reading takes the *evaluated* object (modifiers applied) and bakes its world transform in, because the
weathering is isotropic in world space: a scaled cube must erode like the cube the artist sees.
Writing builds a fresh mesh; the caller decides which object gets it.
"""
from __future__ import annotations

import bpy
import numpy as np

from ..core.job.units import face_bounds
from ..core.surface.carry import local_mesh
from ..core.errors import WeatheringError

COLOUR_ATTRIBUTE = "mineral_colour"
INDEX_ATTRIBUTE = "mineral_index"
DEPTH_ATTRIBUTE = "weathering_depth"
ACCESSIBILITY_ATTRIBUTE = "accessibility"
WETNESS_ATTRIBUTE = "wetness"


def matrix_to_numpy(matrix) -> np.ndarray:
    return np.array([tuple(row) for row in matrix], dtype=np.float64)


def mesh_arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64 in the mesh's own space, triangles (T, 3) int64) of a mesh."""
    mesh.calc_loop_triangles()
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    tris = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int32)
    mesh.loop_triangles.foreach_get("vertices", tris)
    return co.reshape(-1, 3).astype(np.float64), tris.reshape(-1, 3).astype(np.int64)


def world_mesh(obj, depsgraph) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64 in world space, triangles (T, 3) int64) of the evaluated object."""
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        vertices, triangles = mesh_arrays(mesh)
    finally:
        evaluated.to_mesh_clear()
    matrix = matrix_to_numpy(evaluated.matrix_world)
    if np.linalg.det(matrix[:3, :3]) < 0:
        # A mirroring transform turns the winding over; Blender shows the mirrored object's faces the
        # way its local winding says, so the world triangles must be reversed to face the same way.
        triangles = triangles[:, ::-1]
    # Non-finite coordinates stay non-finite (core refuses them by name); numpy's warning would only repeat it.
    with np.errstate(invalid="ignore", over="ignore"):
        return vertices @ matrix[:3, :3].T + matrix[:3, 3], triangles


# The panel asks on every redraw; the faces' bounds of the active object's evaluated mesh are read once.
_face_bounds_cache: dict = {}


def world_bounds(obj, depsgraph) -> tuple[np.ndarray, np.ndarray]:
    """World bounds of the evaluated object's faces, for the panel's estimate.

    Loose vertices are left out, as the operator leaves them out (Blender's bounding box counts them).
    The local bounds' eight corners are carried to world space, so a rotated object gets a slightly
    larger box than the operator's exact one; that is good enough for an estimate and lets a transform
    change reuse what was read. Raises WeatheringError for a mesh without faces or with non-finite ones.
    """
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.data
    key = (mesh.as_pointer(), len(mesh.vertices), len(mesh.loops), tuple(tuple(c) for c in evaluated.bound_box))
    cached = _face_bounds_cache.get(obj.name)
    if cached is None or cached[0] != key:
        co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
        mesh.attributes["position"].data.foreach_get("vector", co)
        corners = np.empty(len(mesh.loops), dtype=np.int32)
        mesh.attributes[".corner_vert"].data.foreach_get("value", corners)
        try:
            found = face_bounds(co.reshape(-1, 3), corners.reshape(-1, 1))
        except WeatheringError as e:
            found = WeatheringError(f"'{obj.name}': {e}")
        _face_bounds_cache.clear()
        _face_bounds_cache[obj.name] = cached = (key, found)
    found = cached[1]
    if isinstance(found, WeatheringError):
        raise found
    lower, upper = found
    box = np.array([[x, y, z] for x in (lower[0], upper[0]) for y in (lower[1], upper[1])
                    for z in (lower[2], upper[2])])
    matrix = matrix_to_numpy(evaluated.matrix_world)
    world = box @ matrix[:3, :3].T + matrix[:3, 3]
    return world.min(axis=0), world.max(axis=0)


def build_mesh(name: str, vertices, faces, *, colours=None, mineral_index=None, depth=None,
               inverse_matrix=None) -> bpy.types.Mesh:
    """A new mesh from world-space arrays, optionally moved into an object's local space.

    faces: (F, k) vertex indices, all polygons with the same corner count (marching cubes gives triangles).
    colours: (V, 3|4) linear RGB(A); mineral_index: (V,) int; depth: (V,) float — all per vertex.
    """
    mesh = bpy.data.meshes.new(name)
    fill_mesh(mesh, vertices, faces, colours=colours, mineral_index=mineral_index, depth=depth,
              inverse_matrix=inverse_matrix)
    return mesh


def fill_mesh(mesh, vertices, faces, *, colours=None, mineral_index=None, depth=None, inverse_matrix=None) -> None:
    """Replace `mesh`'s geometry and attributes in place by build_mesh's arrays: the mesh keeps its name,
    its materials and every user, as a live result's swap needs."""
    # core.surface.carry maps a live preview's surface data onto these same local arrays in its child process.
    vertices, faces = local_mesh(vertices, faces, inverse_matrix)

    if len(mesh.vertices) or len(mesh.polygons):
        mesh.clear_geometry()  # every attribute and UV map goes with it; the material slots stay
    count, corners = faces.shape
    mesh.vertices.add(len(vertices))
    mesh.loops.add(count * corners)
    mesh.polygons.add(count)
    # The generic attributes behind vertices and loops (every Blender from 4.2 on has them) take a buffer
    # in one copy, tens of times faster than the MeshVertex / MeshLoop wrappers.
    mesh.attributes["position"].data.foreach_set("vector", vertices.astype(np.float32).ravel())
    mesh.attributes[".corner_vert"].data.foreach_set("value", faces.astype(np.int32).ravel())
    mesh.polygons.foreach_set("loop_start", (np.arange(count, dtype=np.int32) * corners))
    mesh.update(calc_edges=True)
    # Marching-cubes triangles are tiny; flat shading would show every one of them.
    mesh.shade_smooth()

    if colours is not None:
        colours = np.asarray(colours, dtype=np.float32).reshape(len(vertices), -1)
        if colours.shape[1] == 3:
            colours = np.concatenate([colours, np.ones((len(colours), 1), np.float32)], axis=1)
        attribute = mesh.color_attributes.new(COLOUR_ATTRIBUTE, 'FLOAT_COLOR', 'POINT')
        attribute.data.foreach_set("color", colours[:, :4].ravel())
        mesh.color_attributes.active_color = attribute
        mesh.color_attributes.render_color_index = mesh.color_attributes.active_color_index
    if mineral_index is not None:
        attribute = mesh.attributes.new(INDEX_ATTRIBUTE, 'INT', 'POINT')
        attribute.data.foreach_set("value", np.asarray(mineral_index, dtype=np.int32).ravel())
    if depth is not None:
        attribute = mesh.attributes.new(DEPTH_ATTRIBUTE, 'FLOAT', 'POINT')
        attribute.data.foreach_set("value", np.asarray(depth, dtype=np.float32).ravel())


def read_attribute(mesh, name: str) -> np.ndarray:
    """Per-element values of a generic attribute (colours as (N, 4), vectors as (N, 3))."""
    attribute = mesh.attributes[name]
    n = len(attribute.data)
    if attribute.data_type in {'FLOAT_COLOR', 'BYTE_COLOR'}:
        values = np.empty(n * 4, dtype=np.float32)
        attribute.data.foreach_get("color", values)
        return values.reshape(n, 4)
    if attribute.data_type == 'FLOAT_VECTOR':
        values = np.empty(n * 3, dtype=np.float32)
        attribute.data.foreach_get("vector", values)
        return values.reshape(n, 3)
    dtype = np.int32 if attribute.data_type == 'INT' else np.float32
    values = np.empty(n, dtype=dtype)
    attribute.data.foreach_get("value", values)
    return values


def mesh_identity(mesh) -> str:
    """A short fingerprint of a mesh's geometry (vertex positions and which vertex each face corner
    uses): equal for the same mesh, different once it is replaced or edited. UVs and materials do not
    count."""
    import zlib

    co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    corners = np.empty(len(mesh.loops), dtype=np.int32)
    mesh.loops.foreach_get("vertex_index", corners)
    return f"{len(mesh.vertices)}:{len(mesh.polygons)}:{zlib.crc32(corners.tobytes(), zlib.crc32(co.tobytes())):08x}"


def local_vertices(mesh) -> np.ndarray:
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    return co.reshape(-1, 3).astype(np.float64)


def surface_area(mesh) -> float:
    """Total polygon area in the mesh's local units."""
    areas = np.empty(len(mesh.polygons), dtype=np.float32)
    mesh.polygons.foreach_get("area", areas)
    return float(areas.sum(dtype=np.float64))


# What a mask may be besides a vertex group: a per-vertex number, or a colour read by its brightness.
MASK_ATTRIBUTE_TYPES = {'FLOAT', 'FLOAT_COLOR', 'BYTE_COLOR'}


def is_mask_attribute(attribute) -> bool:
    return attribute is not None and attribute.domain == 'POINT' and attribute.data_type in MASK_ATTRIBUTE_TYPES


def point_mask(obj, depsgraph, name: str) -> np.ndarray:
    """(V,) float32 of the evaluated object's vertices: the weights of vertex group `name` (0 where a
    vertex is not in it), or the point attribute `name` (a float, or a colour by its luminance).

    Raises WeatheringError naming what the object does have when it has neither, what the attribute is
    when it is not a point float or colour, and the modifier that drops it when the object has it but the
    evaluated mesh (what is weathered) does not: weights that vanish read as 0, which weathers nothing.
    """
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        attribute = mesh.attributes.get(name)
        if is_mask_attribute(attribute):
            values = read_attribute(mesh, name)
            if values.ndim == 2:  # colours: their luminance, as Blender's Color → BW node (Rec. 709)
                values = values[:, :3] @ np.array([0.2126, 0.7152, 0.0722], np.float32)
            return values.astype(np.float32)
        group = obj.vertex_groups.get(name)
        if group is not None:
            weights, members = _group_weights(mesh, group.index)
            if members or not _in_group(obj.data, group.index):
                return weights
            kind = "vertex group"
        elif is_mask_attribute(obj.data.attributes.get(name)):
            kind = "point attribute"
        else:
            wrong = attribute if attribute is not None else obj.data.attributes.get(name)
            if wrong is not None:
                raise WeatheringError(
                    f"'{obj.name}': the mask '{name}' is {_attribute_kind(wrong)}; a mask must be a point-domain "
                    "float or colour attribute, or a vertex group: convert it (Attributes ▸ Convert Attribute), "
                    "or paint a vertex group")
            groups = [g.name for g in obj.vertex_groups]
            points = [a.name for a in mesh.attributes if is_mask_attribute(a) and not a.name.startswith(".")]
            have = ", ".join(repr(n) for n in groups + points) or "none"
            raise WeatheringError(f"'{obj.name}' has no vertex group or point attribute '{name}' to mask with "
                                  f"(it has: {have}); paint one in Weight Paint, or clear Mask")
    finally:
        evaluated.to_mesh_clear()
    # The object has the mask and the evaluated mesh lost it (a Remesh rebuilds every vertex): say which
    # modifier, found once the mesh above is let go, since finding it evaluates the object again.
    if kind == "vertex group":
        def present(mesh):
            return _group_weights(mesh, group.index)[1]
    else:
        def present(mesh):
            return is_mask_attribute(mesh.attributes.get(name))
    raise WeatheringError(
        f"'{obj.name}': the mask {kind} '{name}' is on the object, but {_dropping_modifier(obj, depsgraph, present)} "
        "removes it from the evaluated mesh that is weathered; apply the modifier and paint the mask on the "
        "result, or turn the modifier off")


def _group_weights(mesh, index: int) -> tuple[np.ndarray, bool]:
    """(the weights of vertex group `index` per vertex, whether any vertex is in the group at all)."""
    weights = np.zeros(len(mesh.vertices), np.float32)
    members = False
    # Vertex groups have no buffer access; a vertex lists only the groups it belongs to.
    for vertex in mesh.vertices:
        for membership in vertex.groups:
            if membership.group == index:
                weights[vertex.index] = membership.weight
                members = True
                break
    return weights, members


def _in_group(mesh, index: int) -> bool:
    return any(membership.group == index for vertex in mesh.vertices for membership in vertex.groups)


def _attribute_kind(attribute) -> str:
    """'a Face attribute of type Boolean', in the names Blender's Attributes panel shows."""
    properties = attribute.bl_rna.properties
    domain = properties["domain"].enum_items[attribute.domain].name
    data_type = properties["data_type"].enum_items[attribute.data_type].name
    return f"{'an' if domain[0] in 'AEIOU' else 'a'} {domain} attribute of type {data_type}"


def _dropping_modifier(obj, depsgraph, present) -> str:
    """Which of obj's modifiers makes `present(evaluated mesh)` false, as "its modifier 'Remesh'": the first
    whose result lacks it, found by evaluating the stack up to each one in turn (the viewport switches
    are put back as they were). A linked object's stack cannot be switched: all its modifiers are named."""
    enabled = [m for m in obj.modifiers if m.show_viewport]
    if len(enabled) == 1:
        return f"its modifier '{enabled[0].name}'"
    if not enabled or obj.library is not None or obj.override_library is not None:
        names = ", ".join(f"'{m.name}'" for m in enabled)
        return f"one of its modifiers ({names})" if enabled else "its evaluation"
    try:
        for k, modifier in enumerate(enabled[:-1]):
            for later in enabled[k + 1:]:
                later.show_viewport = False
            depsgraph.update()
            evaluated = obj.evaluated_get(depsgraph)
            mesh = evaluated.to_mesh()
            try:
                if not present(mesh):
                    return f"its modifier '{modifier.name}'"
            finally:
                evaluated.to_mesh_clear()
            for later in enabled[k + 1:]:
                later.show_viewport = True
        return f"its modifier '{enabled[-1].name}'"
    finally:
        for modifier in enabled:
            modifier.show_viewport = True
        depsgraph.update()
