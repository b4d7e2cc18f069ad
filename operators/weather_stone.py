"""``bpy.ops.object.weather_stone``: selected meshes in, weathered meshes out.

A thin adapter: operators.inputs reads the meshes, core.job.process runs ``core.weather_mesh`` (in a
child process when the artist started it from the interface), operators.results writes what came back.
All Blender data is read on the main thread before any work starts and all results are written on the
main thread after every object has finished, so a cancelled or failed job leaves the scene exactly as it
was.
"""
from typing import Optional

import bpy

from ..core.errors import WeatheringError
from ..core.job.process import WeatherJob
from . import checks
from .inputs import prepare_job
from .progress import JobModal, begin_modal, end_modal, show_status, work_progress
from .properties import OperatorProperties, copy_settings, settings_holder
from .results import write_results
from .sequence import write_sequence
from .transfer import carry_over_results, read_sources

# The estimate refuses jobs that cannot fit, but other programs may take memory while one runs.
OUT_OF_MEMORY = "Ran out of memory while weathering; nothing was changed. Lower the resolution or close other programs"


def weather_objects(context, objects, *, notes: Optional[list] = None, **overrides) -> list:
    """Weather `objects` now, in this process, with the scene's Weathering settings and `overrides`
    (operator property names) on top; returns the objects that hold the results.

    The plain function scripts call (the file command, the main job). Raises WeatheringError; unlike the
    operator it pushes no undo step and leaves the scene's settings as they were. notes: a list that gets
    a line for each thing done other than asked (what the operator's report adds). With ``sequence=True``
    every step 1 … iterations is an object (operators.sequence), returned in that order.
    """
    props = settings_holder(context.scene.stone_weathering, **overrides)
    job = prepare_job(context, props, objects=objects)
    surfaces = read_sources(context, job.inputs)
    job.run()
    return write_all(context, job, props, surfaces, notes)


def write_all(context, job, props, surfaces, notes: Optional[list] = None, info: Optional[list] = None) -> list:
    """The finished job into the scene: the results (or every step of them), then what each takes from its
    source (UV maps, materials, attributes). info: gets the lines saying what was carried over."""
    notes = [] if notes is None else notes
    sequence = props.sequence
    if sequence and not props.keep_original:
        notes.append("The aging sequence adds its steps beside the original; Keep Original off was ignored")
    if sequence and props.live:
        notes.append("The aging sequence's steps are not live (each is one iteration of one pass); Live was ignored")
    materials = set(bpy.data.materials)
    written = (write_sequence if sequence else write_results)(context, job, props, notes)
    lines = carry_over_results(written, surfaces, job.inputs, props.materials)
    # Every result is written with StoneWeathering, then Materials: Source gives those whose source has
    # materials the source's own: one made here that no result kept would only be left over in the file.
    for material in set(bpy.data.materials) - materials:
        if material.users == 0:
            bpy.data.materials.remove(material)
    if info is not None:
        info.extend(lines)
    return written



class OBJECT_OT_weather_stone(OperatorProperties, JobModal, bpy.types.Operator):
    """Weather the selected stones: erode them with the minerals' structuring elements and remesh"""

    bl_idname = "object.weather_stone"
    bl_label = "Weather Stone"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return (checks.idle(cls, running_job(), "A weathering job is running; wait for it or press Esc to cancel it")
                and checks.no_bake_job(cls, "A bake is running; wait for it or press Esc to cancel it")
                and checks.object_mode(cls, context, "weather stones")
                and checks.selected_mesh(cls, context))

    def prepare(self, context, on_progress=None) -> WeatherJob:
        # What the caller left unset comes from the panel's settings, so a bare call does what the panel shows.
        copy_settings(context.scene.stone_weathering, self, only_unset=True)
        job = prepare_job(context, self, on_progress)
        # The source's surface data is read now, as the meshes are: the scene may change while a job runs.
        self._surfaces = read_sources(context, job.inputs)
        return job

    def execute(self, context):
        try:
            with work_progress(context) as show:
                job = self.prepare(context, on_progress=show)
                job.run()
                notes, info = [], []
                written = write_all(context, job, self, self._surfaces, notes, info)
        except WeatheringError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        except MemoryError:
            self.report({'ERROR'}, OUT_OF_MEMORY)
            return {'CANCELLED'}
        return self._finished(written, notes, info)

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
        self._timer = begin_modal(context, self)
        self._status(context)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        job = self._job
        running = self.job_event(context, event, job)
        if running is not None:
            return running
        self._stop(context)
        if job.cancelled or self._cancelling:
            self.report({'INFO'}, "Weathering cancelled; nothing was changed")
            return {'CANCELLED'}
        if isinstance(job.error, (WeatheringError, MemoryError)):
            self.report({'ERROR'}, OUT_OF_MEMORY if isinstance(job.error, MemoryError) else str(job.error))
            return {'CANCELLED'}
        if job.error is not None:
            raise job.error
        notes, info = [], []
        try:
            written = write_all(context, job, self, self._surfaces, notes, info)
        except WeatheringError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        return self._finished(written, notes, info)

    def cancel(self, context):
        # Blender calls this when the window closes or another file loads mid-job.
        self._job.cancel()
        self._job.wait()
        self._stop(context)

    def _finished(self, written, notes=(), info=()):
        names = ", ".join(obj.name for obj in written)
        # One report, so the status bar shows what was done other than asked along with the result; what
        # came from the source is said too, but is no warning.
        self.report({'WARNING'} if notes else {'INFO'},
                    "; ".join([f"Weathered {len(written)} object(s): {names}", *notes, *info]))
        return {'FINISHED'}

    def _status(self, context):
        job = self._job
        if self._cancelling:
            text = "Weathering: cancelling…"
        else:
            text = f"Weathering {int(job.fraction * 100)}% — {job.message}   (Esc to cancel)"
        show_status(context, text)

    def _stop(self, context):
        global _RUNNING
        if _RUNNING is self._job:
            _RUNNING = None
        end_modal(context, getattr(self, "_timer", None))
        self._timer = None

    def draw(self, _context):
        if _draw_redo is not None:
            _draw_redo(self.layout, self)


# What draws the settings in the redo panel: ui.settings.draw_settings, the sidebar's drawing, handed in by
# ui.register (dependencies point ui → operators, so the operator cannot import it).
_draw_redo = None


def set_redo_drawing(draw) -> None:
    """The function `draw(layout, operator)` that draws the redo panel's settings (None: nothing)."""
    global _draw_redo
    _draw_redo = draw


# The job the interactive operator is running, for the panel's progress bar and the poll; None when idle.
_RUNNING: Optional[WeatherJob] = None


def running_job() -> Optional[WeatherJob]:
    """The job the interactive operator is running (``fraction``, ``message``), or None."""
    return _RUNNING


classes = (OBJECT_OT_weather_stone,)
