"""The mineral table as a UIList."""
from __future__ import annotations

import blf
import bpy


def short_number(value: float, leading_zero: bool = True) -> str:
    """Two decimals at most, no trailing zeros: 0.45, 0.8, 1 (".45" without the leading zero)."""
    text = f"{value:.2f}".rstrip("0").rstrip(".")
    if not leading_zero and text.startswith("0."):
        text = text[1:]
    return text or "0"


# Text metrics at UI scale 1 (widget text is 11 points; a UI unit is 20 px), and the margins around a label.
TEXT_POINTS = 11
UNIT_PX = 20.0
LABEL_MARGIN_PX = 12.0


def mineral_summary(mineral) -> str:
    """Interval and radius in a few characters, to fit a list row of the default-width sidebar."""
    lower = short_number(mineral.lower, leading_zero=False)
    upper = short_number(mineral.upper, leading_zero=False)
    return f"{lower}–{upper} ×{short_number(mineral.radius_scale)}"


def summary_units(minerals) -> float:
    """UI units the widest summary in the table needs; both scale with the UI, so one width fits any
    scale, and every row's numbers line up."""
    blf.size(0, TEXT_POINTS)
    widest = max((blf.dimensions(0, mineral_summary(m))[0] for m in minerals), default=0.0)
    return (widest + LABEL_MARGIN_PX) / UNIT_PX


class STONE_WEATHERING_UL_minerals(bpy.types.UIList):
    """Minerals, their value intervals and erosion radii"""

    bl_idname = "STONE_WEATHERING_UL_minerals"

    def draw_item(self, _context, layout, data, item, _icon, _active_data, _active_propname, _index=0):
        if self.layout_type in {'DEFAULT', 'COMPACT'}:
            row = layout.row(align=True)
            swatch = row.row(align=True)
            swatch.ui_units_x = 1.0
            swatch.prop(item, "colour", text="")
            row.prop(item, "name", text="", emboss=False)
            # A fixed width for the numbers, so a row short of space shortens the name (shown in full
            # below the list) rather than the interval.
            numbers = row.row()
            numbers.alignment = 'RIGHT'
            numbers.ui_units_x = summary_units(data.minerals)
            numbers.label(text=mineral_summary(item))
        else:
            layout.alignment = 'CENTER'
            layout.prop(item, "colour", text="")


classes = (STONE_WEATHERING_UL_minerals,)
