"""Weathering presets: Blender's Python preset files, one per kind of stone.

A preset records the stone's character (material, minerals, erosion) but not job or scene specifics such
as resolution, seed, the image folder or whether to keep the original, so picking "granite" never makes a
job eight times bigger or points it at someone else's folder. Which settings a preset sets is core.schema's
(``Setting.preset``).
"""
from __future__ import annotations

import os
import struct

import bpy
from bl_operators.presets import AddPresetBase

from ..core import schema
from .properties import plain_value

PRESET_SUBDIR = "stone_weathering"
PRESET_MENU = "STONE_WEATHERING_MT_presets"
# Blender looks for "<path>/presets/<subdir>"; the shipped presets live next to the package's __init__.
PRESET_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Besides the job's specifics also what belongs to one object or scene (its mask, the lamp the weather comes
# from) and the output's look.
NOT_IN_PRESETS = {name for name in schema.WEATHER_NAMES if not schema.setting(name).preset}
PRESET_NAMES = schema.preset_names()


def _literal(value) -> str:
    """Python source for a setting's value; floats as the shortest text that gives back the same
    single-precision value Blender stores, so a saved preset reads 0.08 rather than 0.07999999821186066."""
    if isinstance(value, tuple):
        return "(" + ", ".join(_literal(v) for v in value) + ("," if len(value) == 1 else "") + ")"
    if isinstance(value, float):
        single = struct.pack("<f", value)
        for digits in range(1, 18):
            text = repr(float(f"{value:.{digits}g}"))
            if struct.pack("<f", float(text)) == single:
                return text
    return repr(value)


def preset_text(settings) -> str:
    """The preset file that recreates `settings` (a holder of WeatherProperties) on the active scene."""
    lines = [
        "import bpy",
        "settings = bpy.context.scene.stone_weathering",
        "",
    ]
    lines += [f"settings.{name} = {_literal(plain_value(getattr(settings, name)))}" for name in PRESET_NAMES]
    lines += ["", "settings.minerals.clear()"]
    for mineral in settings.minerals:
        lines.append("mineral = settings.minerals.add()")
        lines += [f"mineral.{f} = {_literal(plain_value(getattr(mineral, f)))}" for f in schema.MINERAL_FIELDS]
    lines += ["settings.active_mineral_index = 0", ""]
    return "\n".join(lines)


class STONE_WEATHERING_OT_preset_add(AddPresetBase, bpy.types.Operator):
    """Save the current weathering settings as a preset, or remove a saved one"""

    bl_idname = "stone_weathering.preset_add"
    bl_label = "Add Weathering Preset"
    preset_menu = PRESET_MENU
    preset_subdir = PRESET_SUBDIR

    def add(self, context, filepath):
        with open(filepath, "w", encoding="utf-8") as file:
            file.write(preset_text(context.scene.stone_weathering))


classes = (STONE_WEATHERING_OT_preset_add,)


def register():
    bpy.utils.register_preset_path(PRESET_ROOT)


def unregister():
    bpy.utils.unregister_preset_path(PRESET_ROOT)
