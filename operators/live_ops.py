"""The live results' operators: Weather Full (the full Resolution, with Esc and progress) and Live Wait.

``object.weather_stone_full`` makes the active live result's mesh at its full Resolution: from the
interface in a child process polled by a modal timer (Esc kills it and the result keeps the mesh it had),
from a script or in the background at once. ``object.weather_stone_live_wait`` is ``operators.live.wait``
for scripts: every pending live update done and waited for (timers do not run in ``--background``).
"""
from __future__ import annotations

import bpy

from ..core.errors import WeatheringError
from . import checks, live
from .progress import JobModal, begin_modal, end_modal, show_status, work_progress


class OBJECT_OT_weather_stone_full(JobModal, bpy.types.Operator):
    """Weather the active live result at its full Resolution now (a render does it too); Esc cancels"""

    bl_idname = "object.weather_stone_full"
    bl_label = "Weather Full"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        if not live.is_live(obj):
            cls.poll_message_set("The active object is no live result (made with Live on)")
            return False
        return (checks.idle(cls, _running, "A full-resolution run is going; wait for it or press Esc")
                and checks.object_mode(cls, context, "weather at the full resolution"))

    def _prepare(self, context):
        obj = context.active_object
        self._name = obj.name
        return obj, live.full_run(context, obj)

    def execute(self, context):
        try:
            obj, run = self._prepare(context)
            if run is None:
                self.report({'INFO'}, f"'{obj.name}' already is at its full resolution")
                return {'FINISHED'}
            live.hold(obj, True)
            try:
                with work_progress(context) as show:
                    run.job.on_progress = show
                    run.job.run()
                live.apply(obj, run)
            finally:
                live.hold(obj, False)
        except WeatheringError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        return self._finished(obj)

    def invoke(self, context, _event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            obj, run = self._prepare(context)
        except WeatheringError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        if run is None:
            self.report({'INFO'}, f"'{obj.name}' already is at its full resolution")
            return {'FINISHED'}
        global _running
        self._run, self._cancelling = run, False
        _running = run.job
        live.hold(obj, True)
        run.job.start()
        self._timer = begin_modal(context, self)
        self._status(context)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        job = self._run.job
        running = self.job_event(context, event, job)
        if running is not None:
            return running
        obj = self._stop(context)
        if obj is None:
            self.report({'ERROR'}, f"'{self._name}' was deleted while it was weathered")
            return {'CANCELLED'}
        if job.cancelled or self._cancelling:
            self.report({'INFO'}, "Weather Full cancelled; the result keeps the mesh it had")
            return {'CANCELLED'}
        if job.error is not None:
            if isinstance(job.error, (WeatheringError, MemoryError)):
                self.report({'ERROR'}, str(job.error))
                return {'CANCELLED'}
            raise job.error
        try:
            live.apply(obj, self._run)
        except WeatheringError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        return self._finished(obj)

    def cancel(self, context):
        self._run.job.cancel()
        self._run.job.wait()
        self._stop(context)

    def _finished(self, obj):
        self.report({'INFO'}, f"'{obj.name}' weathered at its full resolution ({obj.stone_weathering.resolution})")
        return {'FINISHED'}

    def _status(self, context):
        job = self._run.job
        text = ("Weather Full: cancelling…" if self._cancelling
                else f"Weather Full {int(job.fraction * 100)}% — {job.message}   (Esc to cancel)")
        show_status(context, text)

    def _stop(self, context):
        global _running
        if _running is self._run.job:
            _running = None
        end_modal(context, getattr(self, "_timer", None))
        self._timer = None
        obj = bpy.data.objects.get(self._name)
        if obj is not None:
            live.hold(obj, False)
        return obj


class OBJECT_OT_weather_stone_live_wait(bpy.types.Operator):
    """Do every pending live update now and wait for it (for scripts: timers do not run in the background)"""

    bl_idname = "object.weather_stone_live_wait"
    bl_label = "Wait for Live Updates"
    bl_options = {'INTERNAL'}

    timeout: bpy.props.FloatProperty(name="Timeout", description="Seconds to wait at most", default=600.0,
                                     min=0.0)

    def execute(self, _context):
        try:
            count = live.wait(self.timeout)
        except WeatheringError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        self.report({'INFO'}, f"{count} live result mesh(es) updated")
        return {'FINISHED'}


# Weather Full's job while it runs (the panel's bar, the poll).
_running = None


def running_full():
    """The job Weather Full runs, or None."""
    return _running


classes = (OBJECT_OT_weather_stone_full, OBJECT_OT_weather_stone_live_wait)
