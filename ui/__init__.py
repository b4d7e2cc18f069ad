"""Drawing only: the settings, the sidebar panel, the mineral list, the preset menu and the Object menu entry."""
from . import lists, menus, panel, settings

classes = lists.classes + menus.classes + panel.classes


def register():
    settings.register()
    menus.register()


def unregister():
    menus.unregister()
    settings.unregister()
