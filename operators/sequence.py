"""The aging sequence: iterations 1 … N of one job as objects that show one at a time along the timeline.

The job weathers once with ``keep_steps`` (``core.job.run``), so step k is exactly what a run with
``iterations=k`` makes; each step becomes an object with its own record (iterations = k), in a collection
``<name>_aging``, visible in the viewport and in renders only on its own frame (keyframed
``hide_viewport`` / ``hide_render``), so scrubbing the timeline ages the stone. The original stays.
"""
from __future__ import annotations

from types import SimpleNamespace

import bpy

from .properties import settings_holder
from .results import write_results
from .scene import beside


def step_frames(scene, count: int) -> list:
    """The frame each step shows on: one after another from the scene's start."""
    return [scene.frame_start + k for k in range(count)]


def write_sequence(context, job, props, notes: list | None = None) -> list:
    """Write every step of each finished result; returns the step objects (each input's in order).

    props: the operator (or any WeatherProperties holder) whose settings made the job.
    """
    scene = context.scene
    written = []
    for item, result in zip(job.inputs, job.results):
        original = bpy.data.objects.get(item.name)
        if original is None or result is None:
            continue
        steps = [*result.steps, result]
        collection = bpy.data.collections.new(f"{item.name}_aging")
        beside(context, original).children.link(collection)
        frames = step_frames(scene, len(steps))
        objects = []
        for k, step in enumerate(steps, start=1):
            holder = settings_holder(props, iterations=k, keep_original=True, live=False)
            (obj,) = write_results(context, SimpleNamespace(inputs=[item], results=[step]), holder, notes)
            obj.name = f"{item.name}_aging_{k}"
            obj.data.name = obj.name
            for users in list(obj.users_collection):
                users.objects.unlink(obj)
            collection.objects.link(obj)
            objects.append(obj)
        for obj, frame in zip(objects, frames):
            _show_only_on(obj, frame, frames)
        if frames[-1] > scene.frame_end:
            scene.frame_end = frames[-1]
        written += objects
    for obj in context.selected_objects:
        obj.select_set(False)
    for obj in written:
        # A hidden object cannot be selected; the visible step becomes the active one.
        if not obj.hide_viewport:
            obj.select_set(True)
            context.view_layer.objects.active = obj
    return written


def _show_only_on(obj, frame: int, frames: list) -> None:
    """Keyframe obj visible on `frame` and hidden on the neighbouring steps' frames (boolean keys hold
    their value, so it stays hidden on every other step's frame); the first step shows before the
    sequence and the last after it."""
    for key in sorted({f for f in (frame - 1, frame, frame + 1) if frames[0] <= f <= frames[-1]}):
        hidden = key != frame
        obj.hide_viewport = hidden
        obj.hide_render = hidden
        obj.keyframe_insert("hide_viewport", frame=key)
        obj.keyframe_insert("hide_render", frame=key)
    current = bpy.context.scene.frame_current
    shown = frame == min(max(current, frames[0]), frames[-1])
    obj.hide_viewport = obj.hide_render = not shown
