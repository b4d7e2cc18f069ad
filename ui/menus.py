"""The preset menu and the Object menu entry."""
from __future__ import annotations

import bpy

from ..operators.bake import OBJECT_OT_weather_stone_bake
from ..operators.presets import PRESET_MENU, PRESET_SUBDIR
from ..operators.weather_stone import OBJECT_OT_weather_stone


class STONE_WEATHERING_MT_presets(bpy.types.Menu):
    """Weathering presets: sandstone, granite, marble, limestone, brick wall, sea cliff, desert tafoni and your own"""

    bl_idname = PRESET_MENU
    bl_label = "Weathering Presets"
    preset_subdir = PRESET_SUBDIR
    preset_operator = "script.execute_preset"
    preset_add_operator = "stone_weathering.preset_add"
    draw = bpy.types.Menu.draw_preset


def draw_object_menu(self, _context):
    self.layout.separator()
    self.layout.operator(OBJECT_OT_weather_stone.bl_idname, icon='MOD_REMESH')
    self.layout.operator(OBJECT_OT_weather_stone_bake.bl_idname, icon='RENDER_STILL')


classes = (STONE_WEATHERING_MT_presets,)


def register():
    bpy.types.VIEW3D_MT_object.append(draw_object_menu)


def unregister():
    bpy.types.VIEW3D_MT_object.remove(draw_object_menu)
