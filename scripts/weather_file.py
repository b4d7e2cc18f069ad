"""Weather a mesh file into a new file, from a checkout: the extension's own command line.

    python scripts/weather_file.py INPUT OUTPUT [options]                       (the bpy module)
    blender --background --python scripts/weather_file.py -- INPUT OUTPUT [options]

The same command as ``blender -c stone_weathering INPUT OUTPUT [options]`` on an installed extension
(``operators/command_line.py``); this wrapper loads the checkout as the extension first. ``--help`` lists
the options; exit codes: 0 done, 2 usage or paths, 3 unreadable or empty input, 4 weathering failed,
5 output not written.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

import blender_setup  # noqa: E402  (needs the folder on sys.path)


def main() -> None:
    argv = blender_setup.script_argv(sys.argv)
    try:
        import bpy
    except ImportError:
        print("weather_file.py: error: needs Blender: run it with the bpy module's Python or "
              "`blender --background --python scripts/weather_file.py -- ...`", file=sys.stderr)
        sys.exit(2)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    code = blender_setup.extension_module().operators.command_line.run(argv, prog="weather_file.py")
    sys.stdout.flush()
    sys.stderr.flush()
    if not bpy.app.binary_path:
        # The bpy module (4.2) can crash while tearing down after a glTF export; the work is done and
        # flushed, so leave without the teardown and keep the exit code honest.
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    main()
