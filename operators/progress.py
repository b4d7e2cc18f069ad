"""Progress as the artist sees it: the window manager's progress, the status bar's text, the panel's bars
redrawn, and in the background one printed line a stage."""
import contextlib

import bpy

from ..core.job.process import modal_action


def redraw_panels(context) -> None:
    """Redraw the 3D views, whose sidebar shows the running job's or bake's bar."""
    screen = context.screen
    for area in (screen.areas if screen is not None else ()):
        if area.type == 'VIEW_3D':
            area.tag_redraw()


def progress_printer(prefix: str = "Stone Weathering"):
    """Progress lines for background runs: one per stage, not one per callback."""
    last = {"message": None}

    def show(fraction: float, message: str) -> None:
        if message != last["message"]:
            last["message"] = message
            print(f"{prefix}: {fraction * 100:5.1f}% {message}", flush=True)

    return show


@contextlib.contextmanager
def work_progress(context, prefix: str = "Stone Weathering"):
    """A progress(fraction, message) callback for work done now, in this call: printed lines in the
    background, the window manager's progress in the interface (ended however the work ends)."""
    if bpy.app.background:
        yield progress_printer(prefix)
        return
    wm = context.window_manager
    wm.progress_begin(0, 100)
    try:
        yield lambda fraction, _message: wm.progress_update(fraction * 100)
    finally:
        wm.progress_end()


def show_status(context, text) -> None:
    """`text` in the status bar (None gives it back to Blender), and the panel's bar redrawn."""
    if context.workspace is not None:
        context.workspace.status_text_set(text)
    redraw_panels(context)


def begin_modal(context, operator):
    """A modal operator's progress set out (``end_modal`` puts it away): its modal handler, the window
    manager's progress and a 0.1 s timer, which it returns."""
    wm = context.window_manager
    timer = wm.event_timer_add(0.1, window=context.window)
    wm.modal_handler_add(operator)
    wm.progress_begin(0, 100)
    return timer


def end_modal(context, timer) -> None:
    """A modal operator's progress put away: the panels redrawn, its `timer` (if any) removed, the window
    manager's progress ended and the status bar given back."""
    redraw_panels(context)
    wm = context.window_manager
    if timer is not None:
        wm.event_timer_remove(timer)
    wm.progress_end()
    if context.workspace is not None:
        context.workspace.status_text_set(None)


class JobModal:
    """The modal loop of an operator that runs a ``WeatherJob``: Esc cancels it, the timer moves the bar.
    The operator keeps ``_cancelling`` and gives ``_status(context)``."""

    def job_event(self, context, event, job):
        """What `modal` returns for this event while the job runs; None once it has ended (finished,
        failed, or cancelled and stopped), when the operator stops and reports."""
        action = modal_action(job, event.type, event.value, self._cancelling)
        if action == 'CANCEL':
            # A child process is killed at once; work in this process stops at its next progress report,
            # and the UI stays alive until it has.
            job.cancel()
            self._cancelling = True
            if not job.done:
                self._status(context)
                return {'RUNNING_MODAL'}
            return None
        if action == 'PASS':
            return {'PASS_THROUGH'}
        if action == 'IGNORE':
            return {'RUNNING_MODAL'}
        if action == 'PROGRESS':
            context.window_manager.progress_update(int(job.fraction * 100))
            self._status(context)
            return {'RUNNING_MODAL'}
        return None
