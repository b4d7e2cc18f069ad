"""Drawing the weathering settings, for the sidebar and the operator's redo panel (draw only).

Which settings there are and the section of the panel each belongs to is core.schema's (``Setting.section``,
``Setting.shown_for``: a mode's settings only for that mode, a material's only for that material); this
module only lays them out. The redo panel is the operator's, and operators/ cannot import ui/ (dependencies
point ui → operators), so ``register`` hands ``draw_settings`` to the operator
(``operators.weather_stone.set_redo_drawing``): the two panels draw with one function and cannot drift apart.
"""
from __future__ import annotations

from ..core import schema
from ..operators import weather_stone

# The fields each material kind uses and the settings each mode uses, in the schema's order.
MATERIAL_FIELDS = {kind: schema.showing("material_source", kind) for kind in schema.setting("material_source").ids}
MODE_SETTINGS = {mode: schema.showing("mode", mode) for mode in schema.setting("mode").ids}
# The order the sections draw their settings in (tests/blender/test_ui.py checks each is its schema section).
JOB_SETTINGS = ("resolution", "live", "mode")
OUTPUT_SETTINGS = ("keep_original", "materials", "sequence", "smoothing", "drop_fragments", "target_faces",
                   "accessibility", "wetness", "hollows")


def draw_settings(layout, holder, *, after_job=None, minerals=None):
    """Draw a WeatherProperties holder's settings (draw only). `after_job(layout)` and `minerals(layout)`
    add what only the sidebar has: the estimate under the job settings and the mineral table."""
    layout.use_property_split = True
    layout.use_property_decorate = False
    col = layout.column()
    for name in (*JOB_SETTINGS, *MODE_SETTINGS[holder.mode], "seed"):
        col.prop(holder, name)
        if name == "live" and holder.live:
            col.prop(holder, "preview_resolution")
    if after_job is not None:
        after_job(layout)

    header, body = layout.panel("stone_weathering_direct", default_closed=True)
    header.label(text=schema.SECTIONS["where"])
    if body:
        row = body.row(align=True)
        row.prop(holder, "mask", icon='GROUP_VERTEX')
        row.prop(holder, "invert_mask", text="", icon='ARROW_LEFTRIGHT')
        body.prop(holder, "exposure_strength")
        sub = body.column()
        sub.active = holder.exposure_strength > 0
        sub.prop(holder, "exposure_object", icon='LIGHT_SUN')
        row = sub.row()
        row.active = not holder.exposure_object
        row.prop(holder, "exposure_direction")
        body.prop(holder, "runoff")

    header, body = layout.panel("stone_weathering_material", default_closed=False)
    header.label(text=schema.SECTIONS["material"])
    if body:
        body.prop(holder, "material_source")
        for name in MATERIAL_FIELDS[holder.material_source]:
            body.prop(holder, name)
        body.prop(holder, "joint_sets")
        if holder.joint_sets:
            for name in ("joint_strike", "joint_spacing", "joint_width", "joint_jitter", "joint_value"):
                body.prop(holder, name)
        # the bedding shapes the morphological operator's SE (the tafoni modes refuse an anisotropy)
        col = body.column()
        col.active = holder.mode == 'MORPHOLOGICAL'
        col.prop(holder, "anisotropy")
        sub = col.column()
        sub.active = holder.anisotropy != 1.0
        sub.prop(holder, "bedding_source")
        if holder.bedding_source == 'DIRECTION':
            sub.prop(holder, "bedding_object", icon='EMPTY_AXIS')
            row = sub.row()
            row.active = not holder.bedding_object
            row.prop(holder, "bedding")

    if minerals is not None:
        header, body = layout.panel("stone_weathering_minerals", default_closed=False)
        header.label(text=schema.SECTIONS["minerals"])
        if body:
            minerals(body)

    header, body = layout.panel("stone_weathering_output", default_closed=True)
    header.label(text=schema.SECTIONS["output"])
    if body:
        for name in OUTPUT_SETTINGS:
            body.prop(holder, name)
        body.prop(holder, "auto_correlation")
        sub = body.row()
        sub.active = not holder.auto_correlation
        sub.prop(holder, "correlation_length")


def register():
    """Let the operator's redo panel draw with draw_settings."""
    weather_stone.set_redo_drawing(draw_settings)


def unregister():
    weather_stone.set_redo_drawing(None)
