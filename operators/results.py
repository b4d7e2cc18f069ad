"""Writing finished results into the scene (main thread): new objects, or the originals' meshes replaced."""
from __future__ import annotations

import bpy
import numpy as np
from mathutils import Matrix

from ..core.job.worn_away import worn_advice
from ..core.errors import WeatheringError
from ..core.job.live import inputs_key
from ..core.job.process import WeatherJob
from . import mesh_io
from .properties import copy_settings
from .scene import beside
from .shader import result_material


# A closed triangle mesh needs at least a tetrahedron's four faces.
MIN_FACES = 4


def decimate(context, obj, target_faces: int, bounds=None, voxel_size: float = 0.0) -> bool:
    """Collapse-decimate obj's mesh to about target_faces, keeping its attributes; True when it had to
    keep more faces than that.

    Far below what the shape needs, collapsing folds the stone into a sheet or pushes corners out of it.
    The target is then doubled until the result is closed, encloses volume and stays inside `bounds`
    (the original's world box) within a voxel, which is the accuracy the grid promises anyway.
    """
    faces = len(obj.data.polygons)
    if target_faces <= 0 or faces <= target_faces:
        return False
    target = max(int(target_faces), MIN_FACES)
    while target < faces:
        reduced = _collapsed(context, obj, target / faces)
        if bounds is None or _keeps_the_stone(reduced, obj.matrix_world, bounds, voxel_size):
            _swap_mesh(obj, reduced)
            return target > target_faces
        bpy.data.meshes.remove(reduced)
        target *= 2
    return True


def _collapsed(context, obj, ratio: float):
    modifier = obj.modifiers.new("Weathering Decimate", 'DECIMATE')
    modifier.decimate_type = 'COLLAPSE'
    modifier.ratio = ratio
    depsgraph = context.evaluated_depsgraph_get()
    reduced = bpy.data.meshes.new_from_object(obj.evaluated_get(depsgraph), preserve_all_data_layers=True,
                                              depsgraph=depsgraph)
    obj.modifiers.remove(modifier)
    return reduced


def _keeps_the_stone(mesh, matrix_world, bounds, voxel_size: float) -> bool:
    """Closed (every edge between exactly two faces, each way once), enclosing a positive volume, and
    inside the box `bounds` widened by a voxel, in world space."""
    vertices, triangles = mesh_io.mesh_arrays(mesh)
    if len(triangles) < MIN_FACES:
        return False
    directed = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    forward = np.unique(directed, axis=0)
    backward = np.unique(directed[:, ::-1], axis=0)
    if len(forward) != len(directed) or not np.array_equal(forward, backward):
        return False
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    # build_mesh winds the local faces outward whatever the transform, so the local volume's sign counts.
    if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() <= 0:
        return False
    m = mesh_io.matrix_to_numpy(matrix_world)
    world = vertices @ m[:3, :3].T + m[:3, 3]
    lower, upper = (np.asarray(x, dtype=np.float64) for x in bounds)
    return bool(np.all(world >= lower - voxel_size) and np.all(world <= upper + voxel_size))


def _swap_mesh(obj, reduced) -> None:
    full = obj.data
    name = full.name
    materials = list(full.materials)
    obj.data = reduced
    bpy.data.meshes.remove(full)
    reduced.name = name
    reduced.materials.clear()
    for material in materials:
        reduced.materials.append(material)


def fill_result(mesh, item, result) -> None:
    """A finished result's geometry and attributes into `mesh` (a new one, or a live result's own, whose
    name, materials and users stay), in the local space of the source it was read from (`item.matrix`)."""
    mesh_io.fill_mesh(mesh, result.vertices, result.faces, colours=result.colours,
                      mineral_index=result.mineral_index, depth=result.depth,
                      inverse_matrix=np.linalg.inv(item.matrix))
    for key, values in ((mesh_io.ACCESSIBILITY_ATTRIBUTE, getattr(result, "accessibility", None)),
                        (mesh_io.WETNESS_ATTRIBUTE, getattr(result, "wetness", None))):
        if values is not None:
            attribute = mesh.attributes.new(key, 'FLOAT', 'POINT')
            attribute.data.foreach_set("value", np.asarray(values, np.float32))


def tie_live(target, original, item, settings) -> None:
    """Record on a result made with Live on what it follows (its source) and what its mesh was made from
    (the inputs' fingerprint and resolution), so operators.live can tell later whether it is current."""
    record = target.stone_weathering
    record.live_source = original
    record.live_key = inputs_key([item], settings)
    record.live_resolution = int(settings.resolution)


def write_results(context, job: WeatherJob, props, notes: list | None = None) -> list:
    """Turn finished results into objects; returns the objects that now hold weathered meshes.

    notes: if given, gets one line for each thing done other than asked (an object weathered at its own
    voxel size, a face target raised to keep the stone closed), for the caller's report.
    """
    notes = [] if notes is None else notes
    if props.live and not props.keep_original:
        notes.append("Live needs Keep Original (a live result follows its source, which replacing would "
                     "lose); the result is not live")
    # Every check before the first write, so a refusal never leaves half the selection weathered.
    for item, result in zip(job.inputs, job.results):
        if result is not None and len(result.faces) == 0:
            raise WeatheringError(f"Weathering removed all of '{item.name}'; {worn_advice(props.mode)}")
    active = context.view_layer.objects.active
    active_name = active.name if active is not None else None
    written = []
    new_active = None
    for item, result in zip(job.inputs, job.results):
        original = bpy.data.objects.get(item.name)
        if original is None or result is None:
            continue
        voxel = item.estimate.voxel_size
        material = result_material(depth_scale=max(props.radius, 1.0) * voxel, feature_size=voxel,
                                   hollows=props.hollows)
        name = f"{item.name}_weathered"
        mesh = bpy.data.meshes.new(name)
        fill_result(mesh, item, result)
        mesh.materials.append(material)
        obj = bpy.data.objects.new(name, mesh)
        obj.matrix_world = Matrix(item.matrix.tolist())
        beside(context, original).objects.link(obj)
        if getattr(item, "note", ""):
            notes.append(item.note)
        target_faces = int(props.target_faces)
        if decimate(context, obj, target_faces, getattr(item, "bounds", None), voxel):
            notes.append(f"'{item.name}': Target Faces {target_faces} is too few to keep it closed and inside "
                         f"the original; it has {len(obj.data.polygons)} faces instead")

        # What the bake checks the source against: the mesh this result was made from.
        source_mesh = mesh_io.mesh_identity(original.data)
        if props.keep_original:
            target = obj
        else:
            # Modifiers are already baked into the result; keeping them would apply them twice.
            original.modifiers.clear()
            replaced = original.data
            original.data = obj.data
            bpy.data.objects.remove(obj)
            # Nothing else uses the old mesh: leaving it would only keep an orphan in the file (undo
            # brings it back). A mesh shared with other objects, or kept on purpose, stays.
            if replaced.users == 0 and not replaced.use_fake_user:
                bpy.data.meshes.remove(replaced)
            original.data.name = original.name
            target = original
        copy_settings(props, target.stone_weathering)
        target.stone_weathering.source = item.name
        target.stone_weathering.source_mesh = source_mesh
        if props.live and target is not original:
            tie_live(target, original, item, job.settings)
        elif props.live:
            target.stone_weathering.live = False
        written.append(target)
        if item.name == active_name:
            new_active = target

    if written:
        # Like Duplicate: afterwards only the results are selected, whatever else was selected before.
        for obj in context.selected_objects:
            obj.select_set(False)
    for obj in written:
        obj.select_set(True)
    if written:
        context.view_layer.objects.active = new_active or written[-1]
    return written
