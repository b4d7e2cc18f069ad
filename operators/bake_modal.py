"""The bake's modal runner (``ModalBake``): a ``BakeRun`` driven one map per Blender bake job, each Blender's
own (``bpy.ops.object.bake('INVOKE_DEFAULT')``: status-bar progress, Esc stops it), polled from a timer."""
from __future__ import annotations

import bpy

from ..core.errors import WeatheringError
from .bake_run import MAPS, BakeRun


def _launch(options: dict) -> None:
    """One map as Blender's own bake job (status-bar progress, Esc stops it); refused as a WeatheringError."""
    try:
        outcome = bpy.ops.object.bake('INVOKE_DEFAULT', **options)
    except RuntimeError as e:
        text = str(e).replace("Error: ", "").strip().splitlines()
        raise WeatheringError(f"Blender's bake of the {options['type'].lower()} pass failed: "
                              f"{text[0] if text else e}") from None
    # RUNNING_MODAL: the job runs; FINISHED: Blender baked at once (no window to run a job in).
    if not outcome & {'RUNNING_MODAL', 'FINISHED'}:
        raise WeatheringError("Blender would not start the bake (is another bake running?); nothing was changed")


def _bake_job_running() -> bool:
    return bpy.app.is_job_running('OBJECT_BAKE')


class ModalBake:
    """The operator's UI path without the operator: a BakeRun driven one map per Blender bake job.

    ``step()`` is called on every timer event: while a map's job runs it waits; when the job has ended it
    saves the map and starts the next one (``launch``), or after the last calls ``BakeRun.finish``. A job
    the artist stopped (Esc is Blender's own bake's: it stops the job; the status bar's cancel button
    too), seen through ``bpy.app.handlers.object_bake_cancel``, or ``cancel()`` (Esc or right-click that
    reached the operator between two maps) aborts the run once no job runs. Returns 'RUNNING', 'FINISHED'
    or 'CANCELLED'; raises WeatheringError (the run aborted) when a bake fails.
    """

    def __init__(self, run: BakeRun, launch=_launch, job_running=_bake_job_running):
        self.run, self.launch, self.job_running = run, launch, job_running
        self.index = 0          # maps saved
        self.baking = None      # the map whose job was started and has not been saved
        self.stopped = False    # Blender said the job was cancelled
        self.cancelling = False
        self.done = None        # what finish() returned

    @property
    def fraction(self) -> float:
        return self.index / len(MAPS)

    @property
    def key(self) -> str:
        """The map being baked (or next)."""
        return self.baking or MAPS[min(self.index, len(MAPS) - 1)]

    @property
    def number(self) -> int:
        """Which of the maps that is, from 1."""
        return min(self.index + 1, len(MAPS))

    @property
    def message(self) -> str:
        if self.cancelling or self.stopped:
            return "cancelling…"
        return f"{self.key} map ({self.number} of {len(MAPS)}) onto '{self.run.name}'"

    def on_cancel(self, *_args) -> None:
        """bpy.app.handlers.object_bake_cancel: Blender's job was stopped before it finished its map."""
        if self.baking is not None:
            self.stopped = True

    def cancel(self) -> None:
        self.cancelling = True

    def step(self) -> str:
        try:
            return self._step()
        except Exception:
            self.run.abort()
            raise

    def _step(self) -> str:
        if self.baking is not None:
            if self.job_running():
                return 'RUNNING'
            key, self.baking = self.baking, None
            if self.stopped or self.cancelling:
                self.run.abort()
                return 'CANCELLED'
            self.run.save_map(key, check=True)
            self.index += 1
        if self.cancelling:
            self.run.abort()
            return 'CANCELLED'
        if self.index == len(MAPS):
            self.done = self.run.finish()
            return 'FINISHED'
        key = MAPS[self.index]
        options = self.run.start_map(key)
        self.stopped = False
        self.baking = key
        self.launch(options)
        return 'RUNNING'
