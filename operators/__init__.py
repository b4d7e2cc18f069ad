"""Blender operators: thin adapters that read Blender data, call core.job.run and write results."""
import bpy

from . import bake, command_line, live, live_ops, minerals, preferences, presets, properties, record, weather_stone

# Property groups first: the operators' annotations refer to them.
classes = (properties.classes + preferences.classes + minerals.classes + presets.classes + record.classes
           + weather_stone.classes + live_ops.classes + bake.classes)


_command = None


def register():
    global _command
    properties.register()
    presets.register()
    live.register()
    # `blender -c stone_weathering IN OUT …`: the file command for an installed extension.
    _command = bpy.utils.register_cli_command(command_line.COMMAND, command_line.execute)


def unregister():
    global _command
    bpy.utils.unregister_cli_command(_command)
    _command = None
    live.unregister()
    presets.unregister()
    properties.unregister()
