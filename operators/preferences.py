"""The add-on's preferences (this machine's memory limit and cluster), keyed by the add-on's package."""
import bpy

from ..core import schema
from .properties import annotations

# AddonPreferences must be keyed by the add-on's own package, which is one level above this module.
ADDON_PACKAGE = __package__.rpartition(".")[0]


class STONE_WEATHERING_preferences(bpy.types.AddonPreferences):
    """Edit ▸ Preferences ▸ Add-ons ▸ Stone Weathering."""

    bl_idname = ADDON_PACKAGE
    __annotations__ = annotations(schema.PREFERENCES)

    def draw(self, _context):
        for setting in schema.PREFERENCES:
            self.layout.prop(self, setting.name)


def preferences(context=None):
    """The add-on's preferences, or None when it is not enabled."""
    context = context or bpy.context
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    return addon.preferences if addon else None


classes = (STONE_WEATHERING_preferences,)
