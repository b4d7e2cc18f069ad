"""Writing finished results into the scene (main thread): new objects, or the originals' meshes replaced."""
from __future__ import annotations

import bpy
import numpy as np
from mathutils import Matrix

from ..core.errors import WeatheringError
from ..core.jobs import WeatherJob
from . import mesh_io
from .properties import copy_settings
from .shader import result_material


def decimate(context, obj, target_faces: int) -> None:
    """Collapse-decimate obj's mesh to about target_faces, keeping its attributes."""
    faces = len(obj.data.polygons)
    if target_faces <= 0 or faces <= target_faces:
        return
    modifier = obj.modifiers.new("Weathering Decimate", 'DECIMATE')
    modifier.decimate_type = 'COLLAPSE'
    modifier.ratio = target_faces / faces
    depsgraph = context.evaluated_depsgraph_get()
    reduced = bpy.data.meshes.new_from_object(obj.evaluated_get(depsgraph), preserve_all_data_layers=True,
                                              depsgraph=depsgraph)
    obj.modifiers.remove(modifier)
    full = obj.data
    name = full.name
    materials = list(full.materials)
    obj.data = reduced
    bpy.data.meshes.remove(full)
    reduced.name = name
    reduced.materials.clear()
    for material in materials:
        reduced.materials.append(material)


def write_results(context, job: WeatherJob, props) -> list:
    """Turn finished results into objects; returns the objects that now hold weathered meshes."""
    # Every check before the first write, so a refusal never leaves half the selection weathered.
    for item, result in zip(job.inputs, job.results):
        if result is not None and len(result.faces) == 0:
            raise WeatheringError(f"Weathering removed all of '{item.name}'; lower the radius or iterations")
    active = context.view_layer.objects.active
    active_name = active.name if active is not None else None
    written = []
    new_active = None
    for item, result in zip(job.inputs, job.results):
        original = bpy.data.objects.get(item.name)
        if original is None or result is None:
            continue
        voxel = item.estimate.voxel_size
        material = result_material(depth_scale=max(props.radius, 1.0) * voxel)
        name = f"{item.name}_weathered"
        mesh = mesh_io.build_mesh(
            name, result.vertices, result.faces, colours=result.colours, mineral_index=result.mineral_index,
            depth=result.depth, inverse_matrix=np.linalg.inv(item.matrix))
        mesh.materials.append(material)
        obj = bpy.data.objects.new(name, mesh)
        obj.matrix_world = Matrix(item.matrix.tolist())
        in_scene = set(context.scene.collection.children_recursive)
        collection = next((c for c in original.users_collection if c.library is None and c in in_scene),
                          context.scene.collection)
        collection.objects.link(obj)
        decimate(context, obj, int(props.target_faces))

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
