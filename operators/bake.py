"""``bpy.ops.object.weather_stone_bake``: a weathered result baked onto a copy of its source.

Game and film pipelines want the original low-poly mesh with maps, not a million marching-cubes triangles.
This bakes the active weathered result (the high-poly) with Cycles, selected-to-active, onto
``<source>_baked``, a copy of its source (the record on the result names it), through the source's active
UV map: a tangent-space normal map (16-bit PNG), ambient occlusion, the mineral colour and the weathering
depth as grey (16-bit, 1 = the deepest point, whose depth in world units the material and the report
give). The copy gets a material wired to the maps; the source and the result are left as they were.

Rays start outside the low-poly by the largest weathering depth plus a margin (cage extrusion) and reach
as far again (max ray distance), so the deepest pit is found from wherever the original surface was.

A bake whose rays find nothing is not a success: Blender would write its clear colours (a flat normal map,
zero depth) and say nothing. So before baking the two meshes must meet (``check_reach``: at least half of
the points sampled on each lie within the cage extrusion of the other), and after baking the maps must
hold something for at least half of the texels sampled over the UV islands; otherwise the run is
refused and leaves nothing behind.

Two ways to run the same steps (``BakeRun``): ``execute`` (scripts, ``blender --background``, the file
command's ``--bake``) bakes the four maps one after another in this process and returns when they are
written. ``invoke`` (the menu, the panel's button) is modal: each map is Blender's own bake job
(``bpy.ops.object.bake('INVOKE_DEFAULT')``), which shows its progress in the status bar and stops on Esc;
a timer polls ``bpy.app.is_job_running('OBJECT_BAKE')``, saves the map and starts the next. Esc (or the
job stopped from the status bar) leaves the scene as it was before the operator: no copy, no images or
materials of the run, the high-poly's materials, the selection and the active object restored.

Files are named after the baked object, ``<name>_<key>.png`` (``Cube_baked_normal.png``), so each baked
object has maps of its own: a second bake of the same source makes ``Cube_baked.001`` with
``Cube_baked.001_normal.png`` …, and a name whose maps in that folder an image of the file still reads
(another baked object's, also one renamed since) is passed over. Each map is written under a hidden name
beside its own, ``.<name>_<key>.stone-weathering-partial.png``, and the four are renamed only when all
have been baked, so a cancelled or failed run deletes its partial files and leaves the folder as it found
it, maps of an earlier run included (a folder it had to make is removed again when empty).

This module is the operator and the script API (``bake()``, ``bake_results()``); the steps are
``operators.bake_run``'s, what is refused ``operators.bake_checks``', the modal runner ``operators.bake_modal``'s.
"""
from __future__ import annotations

import contextlib
import os

import bpy
from bpy.props import BoolProperty, IntProperty, StringProperty

from ..core.errors import WeatheringError
from ..core.job.process import NAVIGATION_EVENTS
from . import checks
from .bake_checks import MAX_SIZE, MIN_SIZE
from .bake_modal import ModalBake
from .bake_run import MAPS, BakeRun
from .progress import begin_modal, end_modal, progress_printer, show_status, work_progress


def bake(context, result, *, size: int = 2048, directory: str = "//textures/", samples: int = 16,
         margin: int = 16, smart_uv: bool = False, progress=None) -> dict:
    """Bake `result` onto a copy of its source, now, in this process; returns {"object", "paths",
    "cage_extrusion", "max_ray_distance", "max_depth", "uv_map"}. Raises WeatheringError before changing
    anything when it cannot bake, and leaves the scene and the folder as they were when a bake fails.
    progress(fraction, message) hears about each map."""
    report = progress or (lambda fraction, message: None)
    run = BakeRun(context, result, size=size, directory=directory, samples=samples, margin=margin,
                  smart_uv=smart_uv)
    run.begin()
    try:
        for n, key in enumerate(MAPS):
            report(n / len(MAPS), f"baking {key}")
            options = run.start_map(key)
            try:
                outcome = bpy.ops.object.bake(**options)
            except RuntimeError as e:
                text = str(e).replace("Error: ", "").strip().splitlines()
                raise WeatheringError(f"Blender's bake of the {key} map failed: {text[0] if text else e}") from None
            if 'FINISHED' not in outcome:
                raise WeatheringError(f"Blender's bake of the {key} map gave up ({', '.join(outcome)})")
            run.save_map(key)
            report((n + 1) / len(MAPS), f"baked {key}")
    except Exception:
        run.abort()
        raise
    done = run.finish()
    report(1.0, f"wrote {len(done['paths'])} maps into {run.folder}")
    return done


# The bake the interactive operator is running, for the panel's progress bar and the polls; None when idle.
_RUNNING = None


def running_bake():
    """The ModalBake the operator is running (``fraction``, ``message``), or None."""
    return _RUNNING


class OBJECT_OT_weather_stone_bake(bpy.types.Operator):
    """Bake the active weathered result onto a copy of its source: normal, occlusion, colour and depth maps"""

    bl_idname = "object.weather_stone_bake"
    bl_label = "Bake onto Original"
    bl_options = {'REGISTER', 'UNDO'}

    # No hard limits: Blender would clamp a script's out-of-range Size without a word; check_size refuses it.
    size: IntProperty(name="Size", description=f"Width and height of each map in pixels ({MIN_SIZE} to {MAX_SIZE})",
                      default=2048, soft_min=MIN_SIZE, soft_max=8192)
    directory: StringProperty(
        name="Folder",
        description="Where the maps are written, named after the baked object: <name>_normal.png, "
                    "_occlusion.png, _colour.png and _depth.png; // is the .blend's folder (the current working directory for a file never saved)",
        default="//textures/", subtype='DIR_PATH')
    samples: IntProperty(name="Samples", description="Cycles samples per texel (the occlusion map's noise)",
                         default=16, min=1, soft_max=256)
    margin: IntProperty(name="Margin", description="Pixels each UV island's colours spread beyond it, so "
                                                   "filtering at seams does not pick up the background",
                        default=16, min=0, soft_max=64)
    smart_uv: BoolProperty(name="Smart UV Project",
                           description="Unwrap the baked copy with Smart UV Project when the source has no UV map "
                                       "(the source keeps none)", default=False)

    @classmethod
    def poll(cls, context):
        return (checks.idle(cls, running_bake(),
                            "A bake onto the original is running; wait for it or press Esc to cancel it")
                and checks.no_bake_job(cls, "Blender is baking; wait for that bake to finish")
                and checks.object_mode(cls, context, "bake")
                and checks.active_result(cls, context,
                                         "Make a weathered result the active object to bake it onto its original"))

    def _options(self) -> dict:
        return dict(size=self.size, directory=self.directory, samples=self.samples, margin=self.margin,
                    smart_uv=self.smart_uv)

    def execute(self, context):
        try:
            with work_progress(context, "Stone Weathering bake") as show:
                done = bake(context, context.active_object, progress=show, **self._options())
        except WeatheringError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        self.report({'INFO'}, summary(done))
        return {'FINISHED'}

    def invoke(self, context, _event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            run = BakeRun(context, context.active_object, **self._options())
            run.begin()
        except WeatheringError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        global _RUNNING
        self._bake = _RUNNING = ModalBake(run)
        bpy.app.handlers.object_bake_cancel.append(self._bake.on_cancel)
        # Our handler goes first, so each map's bake, started from modal(), sits above it and gets Esc.
        self._timer = begin_modal(context, self)
        self._status(context)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        modal_bake = self._bake
        if event.type in {'ESC', 'RIGHTMOUSE'} and event.value == 'PRESS':
            modal_bake.cancel()
        elif event.type != 'TIMER':
            # The scene must not change under the bake; the view may.
            return {'PASS_THROUGH'} if event.type in NAVIGATION_EVENTS else {'RUNNING_MODAL'}
        try:
            state = modal_bake.step()
        except WeatheringError as e:
            self._stop(context)
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        except Exception:
            self._stop(context)
            raise
        if state == 'RUNNING':
            context.window_manager.progress_update(int(modal_bake.fraction * 100))
            self._status(context)
            return {'RUNNING_MODAL'}
        self._stop(context)
        if state == 'CANCELLED':
            self.report({'INFO'}, "Bake cancelled; nothing was changed")
            return {'CANCELLED'}
        self.report({'INFO'}, summary(modal_bake.done))
        return {'FINISHED'}

    def cancel(self, context):
        # Blender calls this when the window closes or another file loads mid-bake (its jobs stopped).
        with contextlib.suppress(ReferenceError):  # a new file: the run's data went with the old one
            self._bake.run.abort()
        self._stop(context)

    def _status(self, context):
        modal_bake = self._bake
        text = f"Baking {modal_bake.message}   (Esc to cancel)"
        if modal_bake.cancelling or modal_bake.stopped:
            text = "Baking: cancelling…"
        show_status(context, text)

    def _stop(self, context):
        global _RUNNING
        if _RUNNING is self._bake:
            _RUNNING = None
        with contextlib.suppress(ValueError):
            bpy.app.handlers.object_bake_cancel.remove(self._bake.on_cancel)
        end_modal(context, getattr(self, "_timer", None))
        self._timer = None

    def draw(self, _context):
        layout = self.layout
        layout.use_property_split = True
        for name in ("size", "directory", "samples", "margin", "smart_uv"):
            layout.prop(self, name)


def summary(done: dict) -> str:
    folder = os.path.dirname(next(iter(done["paths"].values())))
    return (f"Baked {len(done['paths'])} maps onto '{done['object'].name}' (UV map '{done['uv_map']}', cage "
            f"{done['cage_extrusion']:.3g}, rays {done['max_ray_distance']:.3g}, deepest {done['max_depth']:.3g}) "
            f"into {folder}")


classes = (OBJECT_OT_weather_stone_bake,)


def bake_results(context, results, size: int, directory: str, quiet: bool = False, **options) -> list:
    """bake() for each of `results` (the file command's); returns what each bake returned."""
    return [bake(context, obj, size=size, directory=directory,
                 progress=None if quiet else progress_printer("Stone Weathering bake"), **options)
            for obj in results]
