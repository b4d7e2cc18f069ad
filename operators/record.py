"""Reuse what made a result: copy its recorded settings back to the panel."""
from __future__ import annotations

import bpy

from . import checks
from .properties import SETTING_NAMES, copy_settings


class STONE_WEATHERING_OT_use_recorded_settings(bpy.types.Operator):
    """Load the settings that made the active weathered object into the Weathering panel"""

    bl_idname = "stone_weathering.use_recorded_settings"
    bl_label = "Use These Settings"
    bl_options = {'REGISTER', 'UNDO', 'INTERNAL'}

    @classmethod
    def poll(cls, context):
        return checks.active_result(cls, context, "The active object was not made by Weather Stone")

    def execute(self, context):
        copy_settings(context.active_object.stone_weathering, context.scene.stone_weathering, SETTING_NAMES)
        context.scene.stone_weathering.active_mineral_index = 0
        return {'FINISHED'}


classes = (STONE_WEATHERING_OT_use_recorded_settings,)
