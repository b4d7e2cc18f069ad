"""``bpy.ops.object.weather_stone``: selected meshes in, weathered meshes out.

A thin adapter around ``core.pipeline.weather_mesh``. All Blender data is read on the main thread before
any work starts and all results are written on the main thread after every object has finished, so a
cancelled or failed job leaves the scene exactly as it was, and the worker thread never touches bpy.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Optional

import bpy
import numpy as np
from mathutils import Matrix

from ..core import pipeline
from ..core.errors import WeatheringError
from ..core.jobs import WeatherJob
from . import image_stack, memory, mesh_io
from .properties import MATERIAL_FIELDS, WeatherProperties, copy_settings, preferences, settings_holder

MATERIAL_NAME = "StoneWeathering"
# The estimate refuses jobs that cannot fit, but other programs may take memory while one runs.
OUT_OF_MEMORY = "Ran out of memory while weathering; nothing was changed. Lower the resolution or close other programs"
# Events that still reach Blender while a job runs, so the artist can look around but not edit the scene
# the job was started from.
NAVIGATION_EVENTS = {
    'MIDDLEMOUSE', 'WHEELUPMOUSE', 'WHEELDOWNMOUSE', 'WHEELINMOUSE', 'WHEELOUTMOUSE',
    'TRACKPADPAN', 'TRACKPADZOOM', 'MOUSEROTATE', 'MOUSEMOVE', 'INBETWEEN_MOUSEMOVE',
    'NDOF_MOTION', 'WINDOW_DEACTIVATE',
}


# ---------------------------------------------------------------------------------------------------------
# Reading settings and meshes (main thread)

def selected_meshes(context) -> list:
    return [obj for obj in context.selected_objects if obj.type == 'MESH']


def mineral_specs(minerals) -> tuple[pipeline.MineralSpec, ...]:
    specs = tuple(
        pipeline.MineralSpec(m.name, float(m.lower), float(m.upper), float(m.radius_scale),
                             float(m.spread_scale), tuple(float(c) for c in m.colour))
        for m in minerals
    )
    return specs or pipeline.DEFAULT_MINERALS


def weather_settings(props, images=None) -> pipeline.WeatherSettings:
    """The core settings a holder of WeatherProperties (operator, scene or object record) describes."""
    material = pipeline.MaterialSource(
        kind=props.material_source.lower(),
        scale=float(props.scale),
        normal=tuple(float(v) for v in props.normal),
        jitter=float(props.jitter),
        brick_size=tuple(float(v) for v in props.brick_size),
        mortar=float(props.mortar),
        bond_offset=float(props.bond_offset),
        octaves=int(props.octaves),
        images=images,
        permute=bool(props.permute),
        interpolate=bool(props.interpolate),
    )
    return pipeline.WeatherSettings(
        resolution=int(props.resolution),
        radius=float(props.radius),
        iterations=int(props.iterations),
        seed=int(props.seed),
        minerals=mineral_specs(props.minerals),
        material=material,
        correlation_length=None if props.auto_correlation else float(props.correlation_length),
        smoothing=float(props.smoothing),
        drop_fragments=float(props.drop_fragments),
        target_faces=int(props.target_faces),
    )


@dataclass
class ObjectInput:
    name: str
    vertices: np.ndarray
    triangles: np.ndarray
    matrix: np.ndarray  # world matrix when read; results go back into this object's local space
    estimate: pipeline.Estimate


def read_objects(context, objects, settings) -> list[ObjectInput]:
    depsgraph = context.evaluated_depsgraph_get()
    inputs = []
    for obj in objects:
        vertices, triangles = mesh_io.world_mesh(obj, depsgraph)
        if len(triangles) == 0:
            raise WeatheringError(f"'{obj.name}' has no faces to weather")
        matrix = mesh_io.matrix_to_numpy(obj.evaluated_get(depsgraph).matrix_world)
        if abs(np.linalg.det(matrix[:3, :3])) < 1e-12:
            raise WeatheringError(f"'{obj.name}' is scaled to zero along an axis; fix its scale first")
        lower, upper = mesh_io.vertex_bounds(vertices)
        inputs.append(ObjectInput(obj.name, vertices, triangles, matrix,
                                  pipeline.estimate(lower, upper, settings)))
    return inputs


def shared_voxel_size(inputs: list[ObjectInput], settings: pipeline.WeatherSettings) -> pipeline.WeatherSettings:
    """Several objects share the voxel size that `resolution` gives the largest of them.

    A set of assets weathered together then erodes by the same depth in world units, and every object
    sits on one world lattice, so the random perturbation agrees where they touch.
    """
    if len(inputs) < 2 or settings.voxel_size is not None:
        return settings
    size = max(pipeline.voxel_size_for(*mesh_io.vertex_bounds(i.vertices), settings) for i in inputs)
    settings = dataclasses.replace(settings, voxel_size=size)
    for item in inputs:
        item.estimate = pipeline.estimate(*mesh_io.vertex_bounds(item.vertices), settings)
    return settings


def check_memory(inputs: list[ObjectInput], limit: Optional[int]) -> None:
    """Refuse before allocating: objects run one after another, so the biggest one sets the peak."""
    if limit is None or not inputs:
        return
    worst = max(inputs, key=lambda i: i.estimate.peak_bytes)
    if worst.estimate.peak_bytes > limit:
        shape = "×".join(str(n) for n in worst.estimate.grid_shape)
        raise WeatheringError(
            f"'{worst.name}' would need about {memory.format_bytes(worst.estimate.peak_bytes)} "
            f"(grid {shape}) but only {memory.format_bytes(limit)} is available; lower the resolution"
        )


def memory_budget(context) -> Optional[int]:
    prefs = preferences(context)
    return memory.memory_limit(prefs.memory_limit if prefs else 0.0)


def active_estimate(context):
    """(Estimate, budget) for the panel, from the active object's bounds and the scene settings.

    Returns None when there is nothing to estimate; raises WeatheringError when the settings are invalid.
    """
    obj = context.active_object
    if obj is None or obj.type != 'MESH':
        return None
    # The view layer's depsgraph is already evaluated; asking for a fresh one could evaluate during draw.
    bounds = mesh_io.world_bounds(obj, context.view_layer.depsgraph)
    if bounds is None:
        return None
    settings = weather_settings(context.scene.stone_weathering)
    return pipeline.estimate(bounds[0], bounds[1], settings), memory_budget(context)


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
    settings = weather_settings(props)
    pipeline.check_settings(settings)
    inputs = read_objects(context, objects, settings)
    settings = shared_voxel_size(inputs, settings)
    check_memory(inputs, memory_budget(context))
    if props.material_source == 'IMAGE_STACK':
        images = image_stack.load_images(props.image_folder)
        settings = dataclasses.replace(settings, material=dataclasses.replace(settings.material, images=images))
    return WeatherJob(inputs, settings, on_progress)


def weather_objects(context, objects, **overrides) -> list:
    """Weather `objects` now, in this process, with the scene's Weathering settings and `overrides`
    (operator property names) on top; returns the objects that hold the results.

    The plain function scripts call (the file command, the main job). Raises WeatheringError; unlike the
    operator it pushes no undo step and leaves the scene's settings as they were.
    """
    props = settings_holder(context.scene.stone_weathering, **overrides)
    job = prepare_job(context, props, objects=objects)
    job.run()
    return write_results(context, job, props)


# ---------------------------------------------------------------------------------------------------------
# Writing results (main thread)

def result_material(depth_scale: float) -> bpy.types.Material:
    """The shared "StoneWeathering" material: mineral colours, darkened in weathered hollows.

    Reused when it exists so an artist who rewired it keeps their shader for every later result.
    """
    material = bpy.data.materials.get(MATERIAL_NAME)
    if material is not None and material.library is None and material.node_tree is not None:
        return material
    material = bpy.data.materials.new(MATERIAL_NAME)
    if bpy.app.version < (5, 0, 0):  # always on, and deprecated, from 5.0
        material.use_nodes = True
    nodes = material.node_tree.nodes
    links = material.node_tree.links
    nodes.clear()

    output = nodes.new("ShaderNodeOutputMaterial")
    output.location = (600, 0)
    bsdf = nodes.new("ShaderNodeBsdfPrincipled")
    bsdf.location = (300, 0)
    bsdf.inputs["Roughness"].default_value = 0.85
    links.new(bsdf.outputs["BSDF"], output.inputs["Surface"])

    colour = nodes.new("ShaderNodeAttribute")
    colour.name = colour.label = "Mineral colour"
    colour.attribute_type = 'GEOMETRY'
    colour.attribute_name = mesh_io.COLOUR_ATTRIBUTE
    colour.location = (-500, 150)

    depth = nodes.new("ShaderNodeAttribute")
    depth.name = depth.label = "Weathering depth (world units)"
    depth.attribute_type = 'GEOMETRY'
    depth.attribute_name = mesh_io.DEPTH_ATTRIBUTE
    depth.location = (-500, -150)

    darken = nodes.new("ShaderNodeMapRange")
    darken.name = darken.label = "Darken hollows (depth → brightness)"
    darken.location = (-250, -150)
    darken.clamp = True
    darken.inputs["From Min"].default_value = 0.0
    darken.inputs["From Max"].default_value = max(depth_scale, 1e-6)
    darken.inputs["To Min"].default_value = 1.0
    darken.inputs["To Max"].default_value = 0.6
    links.new(depth.outputs["Fac"], darken.inputs["Value"])

    shade = nodes.new("ShaderNodeHueSaturation")
    shade.name = shade.label = "Weathered colour"
    shade.location = (0, 100)
    links.new(colour.outputs["Color"], shade.inputs["Color"])
    links.new(darken.outputs["Result"], shade.inputs["Value"])
    links.new(shade.outputs["Color"], bsdf.inputs["Base Color"])

    material.diffuse_color = (0.45, 0.41, 0.36, 1.0)
    material.roughness = 0.85
    return material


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
            original.data = obj.data
            bpy.data.objects.remove(obj)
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


# ---------------------------------------------------------------------------------------------------------

def modal_action(job: WeatherJob, event_type: str, event_value: str, cancelling: bool) -> str:
    """What the modal loop does with one event: 'CANCEL' the job, 'PASS' it to Blender (navigation),
    'IGNORE' it (editing the scene mid-job), show 'PROGRESS', or 'FINISH' once the worker has stopped."""
    if event_type in {'ESC', 'RIGHTMOUSE'} and event_value == 'PRESS' and not cancelling:
        return 'CANCEL'
    if event_type != 'TIMER':
        return 'PASS' if event_type in NAVIGATION_EVENTS else 'IGNORE'
    return 'FINISH' if job.done else 'PROGRESS'


class OBJECT_OT_weather_stone(WeatherProperties, bpy.types.Operator):
    """Weather the selected stones: erode them with the minerals' structuring elements and remesh"""

    bl_idname = "object.weather_stone"
    bl_label = "Weather Stone"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        if running_job() is not None:
            cls.poll_message_set("A weathering job is running; wait for it or press Esc to cancel it")
            return False
        if context.mode != 'OBJECT':
            cls.poll_message_set("Switch to Object Mode to weather stones")
            return False
        if not selected_meshes(context):
            cls.poll_message_set("Select one or more mesh objects to weather")
            return False
        return True

    def prepare(self, context, on_progress=None) -> WeatherJob:
        # What the caller left unset comes from the panel's settings, so a bare call does what the panel shows.
        copy_settings(context.scene.stone_weathering, self, only_unset=True)
        return prepare_job(context, self, on_progress)

    def execute(self, context):
        wm = context.window_manager
        show = _printer() if bpy.app.background else (lambda fraction, _message: wm.progress_update(fraction * 100))
        if not bpy.app.background:
            wm.progress_begin(0, 100)
        try:
            job = self.prepare(context, on_progress=show)
            job.run()
            written = write_results(context, job, self)
        except WeatheringError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        except MemoryError:
            self.report({'ERROR'}, OUT_OF_MEMORY)
            return {'CANCELLED'}
        finally:
            if not bpy.app.background:
                wm.progress_end()
        return self._finished(written)

    def invoke(self, context, _event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            self._job = self.prepare(context)
        except WeatheringError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        self._cancelling = False
        global _RUNNING
        _RUNNING = self._job
        self._job.start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, 100)
        self._status(context)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        job = self._job
        action = modal_action(job, event.type, event.value, self._cancelling)
        if action == 'CANCEL':
            # A child process is killed at once; work in this process stops at its next progress report,
            # and the UI stays alive until it has.
            job.cancel()
            self._cancelling = True
            if not job.done:
                self._status(context)
                return {'RUNNING_MODAL'}
            action = 'FINISH'
        if action == 'PASS':
            return {'PASS_THROUGH'}
        if action == 'IGNORE':
            return {'RUNNING_MODAL'}
        if action == 'PROGRESS':
            context.window_manager.progress_update(int(job.fraction * 100))
            self._status(context)
            return {'RUNNING_MODAL'}
        # FINISH
        self._stop(context)
        if job.cancelled or self._cancelling:
            self.report({'INFO'}, "Weathering cancelled; nothing was changed")
            return {'CANCELLED'}
        if isinstance(job.error, (WeatheringError, MemoryError)):
            self.report({'ERROR'}, OUT_OF_MEMORY if isinstance(job.error, MemoryError) else str(job.error))
            return {'CANCELLED'}
        if job.error is not None:
            raise job.error
        try:
            written = write_results(context, job, self)
        except WeatheringError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        return self._finished(written)

    def cancel(self, context):
        # Blender calls this when the window closes or another file loads mid-job.
        self._job.cancel()
        self._job.wait()
        self._stop(context)

    def _finished(self, written):
        names = ", ".join(obj.name for obj in written)
        self.report({'INFO'}, f"Weathered {len(written)} object(s): {names}")
        return {'FINISHED'}

    def _status(self, context):
        job = self._job
        if self._cancelling:
            text = "Weathering: cancelling…"
        else:
            text = f"Weathering {int(job.fraction * 100)}% — {job.message}   (Esc to cancel)"
        if context.workspace is not None:
            context.workspace.status_text_set(text)
        _redraw_panels(context)

    def _stop(self, context):
        global _RUNNING
        if _RUNNING is self._job:
            _RUNNING = None
        _redraw_panels(context)
        wm = context.window_manager
        if getattr(self, "_timer", None) is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)

    def draw(self, _context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        for name in ("resolution", "radius", "iterations", "seed", "material_source"):
            layout.prop(self, name)
        for name in MATERIAL_FIELDS[self.material_source]:
            layout.prop(self, name)
        for name in ("smoothing", "drop_fragments", "target_faces", "keep_original"):
            layout.prop(self, name)


# The job the interactive operator is running, for the panel's progress bar and the poll; None when idle.
_RUNNING: Optional[WeatherJob] = None


def running_job() -> Optional[WeatherJob]:
    return _RUNNING


def _redraw_panels(context):
    screen = context.screen
    for area in (screen.areas if screen is not None else ()):
        if area.type == 'VIEW_3D':
            area.tag_redraw()


def _printer():
    """Progress lines for background runs: one per stage, not one per callback."""
    last = {"message": None}

    def show(fraction: float, message: str) -> None:
        if message != last["message"]:
            last["message"] = message
            print(f"Stone Weathering: {fraction * 100:5.1f}% {message}", flush=True)

    return show


classes = (OBJECT_OT_weather_stone,)
