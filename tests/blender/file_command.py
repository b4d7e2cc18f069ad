"""The file command as a pipeline runs it: scripts/weather_file.py in a child of this interpreter, with
Blender (this venv's bpy module) or without it (bpy made unimportable: the trimesh path)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "weather_file.py"
FAST = ["--resolution", "28", "--radius", "1.5", "--smoothing", "0.5"]

# A child in which `import bpy` fails, as on a worker without Blender, even in a venv that has the bpy module.
WITHOUT_BPY = ("import runpy, sys; sys.modules['bpy'] = None; sys.argv = sys.argv[1:]; "
               "runpy.run_path(sys.argv[0], run_name='__main__')")


def run(*args, timeout=300, script=SCRIPT):
    """(exit code, stdout, stderr) of ``weather_file.py ARGS`` with this venv's bpy module."""
    return _child([sys.executable, str(script), *map(str, args)], timeout)


def run_without_bpy(*args, timeout=300, script=SCRIPT):
    """(exit code, stdout, stderr) of ``weather_file.py ARGS`` where bpy cannot be imported."""
    return _child([sys.executable, "-c", WITHOUT_BPY, str(script), *map(str, args)], timeout)


def _child(cmd, timeout):
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=str(ROOT), env=env)
    return proc.returncode, proc.stdout, proc.stderr
