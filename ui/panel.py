"""3D Viewport ▸ Sidebar ▸ Weathering. Draws the scene settings; never changes data."""
from __future__ import annotations

import bpy

from ..core.errors import WeatheringError
from ..core.job import memory
from ..operators.bake import running_bake
from ..operators.inputs import active_estimate, selected_meshes
from ..operators.live import is_live
from ..operators.live import state as live_state
from ..operators.live import status as live_status
from ..operators.live_ops import OBJECT_OT_weather_stone_full, running_full
from ..operators.presets import PRESET_MENU
from ..operators.weather_stone import OBJECT_OT_weather_stone, running_job
from .lists import STONE_WEATHERING_UL_minerals
from .settings import draw_settings


class VIEW3D_PT_stone_weathering(bpy.types.Panel):
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Weathering"
    bl_label = "Stone Weathering"

    def draw(self, context):
        settings = context.scene.stone_weathering
        layout = self.layout
        obj = context.active_object
        if is_live(obj):
            # Like a modifier's panel: a live result's own settings, which it follows.
            draw_live(layout, obj)
            draw_settings(layout, obj.stone_weathering, minerals=lambda l: draw_minerals(l, obj.stone_weathering,
                                                                                         editable=False))
            layout.separator()
            draw_progress(layout)
            layout.operator(OBJECT_OT_weather_stone_full.bl_idname, icon='RENDER_RESULT')
            draw_record(layout, obj)
            return
        row = layout.row(align=True)
        row.menu(PRESET_MENU, text=getattr(bpy.types, PRESET_MENU).bl_label)
        row.operator("stone_weathering.preset_add", text="", icon='ADD')
        row.operator("stone_weathering.preset_add", text="", icon='REMOVE').remove_active = True

        draw_settings(layout, settings, after_job=lambda l: draw_estimate(l, context),
                      minerals=lambda l: draw_minerals(l, settings))

        layout.separator()
        draw_progress(layout)
        count = len(selected_meshes(context))
        label = "Weather Stone" if count < 2 else f"Weather {count} Stones"
        layout.operator(OBJECT_OT_weather_stone.bl_idname, text=label, icon='MOD_REMESH')

        draw_record(layout, context.active_object)


def draw_live(layout, obj):
    """Which source the live result follows and what it is doing."""
    record = obj.stone_weathering
    box = layout.box()
    source = record.live_source.name if record.live_source is not None else record.source
    box.label(text=f"Live: '{obj.name}' follows '{source}'", icon='LINKED')
    text = live_status(obj)
    row = box.row()
    row.alert = bool(live_state(obj) and live_state(obj).error)
    row.label(text=text, icon='ERROR' if row.alert else 'INFO')


def draw_progress(layout):
    """A bar for the weathering job and one for the bake while they run; their buttons are greyed out by
    their polls meanwhile."""
    full = running_full()
    if full is not None:
        layout.progress(factor=full.fraction, type='BAR', text=f"Weather Full {int(full.fraction * 100)}% (Esc cancels)")
    job = running_job()
    if job is not None:
        layout.progress(factor=job.fraction, type='BAR', text=f"Weathering {int(job.fraction * 100)}% (Esc cancels)")
    bake = running_bake()
    if bake is not None:
        # The bake's own progress within a map is Blender's, in the status bar; this counts the maps.
        text = "Baking: cancelling…" if bake.cancelling or bake.stopped else f"Baking {bake.key} {bake.number}/4 (Esc cancels)"
        layout.progress(factor=bake.fraction, type='BAR', text=text)


def draw_estimate(layout, context):
    box = layout.box()
    col = box.column(align=True)
    try:
        found = active_estimate(context)
    except WeatheringError as e:
        col.alert = True
        col.label(text=str(e), icon='ERROR')
        return
    if found is None:
        col.label(text="Select a mesh to see the estimate", icon='INFO')
        return
    estimate, budget = found
    col.label(text="Grid " + " × ".join(str(n) for n in estimate.grid_shape), icon='MESH_GRID')
    col.label(text=f"Memory ≈ {memory.format_bytes(estimate.peak_bytes)}", icon='MEMORY')
    col.label(text=f"Time ≈ {memory.format_seconds(estimate.seconds)}", icon='TIME')
    if budget is not None and estimate.peak_bytes > budget:
        row = col.row()
        row.alert = True
        row.label(text=f"Too big: {memory.format_bytes(budget)} available", icon='ERROR')


def draw_minerals(layout, settings, editable=True):
    """The mineral table; `editable` adds the scene table's add, remove and reset buttons (a live result's
    rows are edited in place)."""
    row = layout.row()
    row.template_list(STONE_WEATHERING_UL_minerals.bl_idname, "", settings, "minerals",
                      settings, "active_mineral_index", rows=3)
    if editable:
        col = row.column(align=True)
        col.operator("stone_weathering.mineral_add", text="", icon='ADD')
        col.operator("stone_weathering.mineral_remove", text="", icon='REMOVE')
        col.separator()
        col.operator("stone_weathering.minerals_reset", text="", icon='FILE_REFRESH')
    if not settings.minerals:
        layout.label(text="Empty table: the default minerals will be used", icon='INFO')
        return
    index = settings.active_mineral_index
    if 0 <= index < len(settings.minerals):
        mineral = settings.minerals[index]
        col = layout.column()
        col.prop(mineral, "name")
        sub = col.column(align=True)
        sub.prop(mineral, "lower")
        sub.prop(mineral, "upper")
        col.prop(mineral, "radius_scale")
        col.prop(mineral, "spread_scale")
        col.prop(mineral, "colour")


def draw_record(layout, obj):
    """What made the active result, as saved in the .blend."""
    if obj is None or not obj.stone_weathering.source:
        return
    record = obj.stone_weathering
    header, body = layout.panel("stone_weathering_record", default_closed=True)
    header.label(text=f"Made from {record.source}", icon='INFO')
    if body:
        col = body.column()
        col.enabled = False
        for name in ("resolution", "radius", "iterations", "seed", "material_source", "smoothing",
                     "drop_fragments", "target_faces"):
            col.prop(record, name)
        col.label(text=", ".join(m.name for m in record.minerals))
        body.operator("stone_weathering.use_recorded_settings", icon='IMPORT')
        body.operator("object.weather_stone_bake", icon='RENDER_STILL')


classes = (VIEW3D_PT_stone_weathering,)
