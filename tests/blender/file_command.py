"""The file command as a pipeline runs it: scripts/weather_file.py in a child of this interpreter."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "weather_file.py"
FAST = ["--resolution", "28", "--radius", "1.5", "--smoothing", "0.5"]


def run(*args, timeout=300):
    """(exit code, stdout, stderr) of ``weather_file.py ARGS`` with this venv's bpy module."""
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    proc = subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=str(ROOT), env=env)
    return proc.returncode, proc.stdout, proc.stderr
