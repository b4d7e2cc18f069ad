"""The scripts' one bootstrap: this checkout's root (core, command, ...) and scripts/ (the scripts' shared
modules) on sys.path, whatever started the script. Every script imports it before anything of the checkout.

``python scripts/NAME.py`` has put scripts/ on sys.path already; Blender (``blender --python
scripts/NAME.py``) puts no folder there, and neither does loading a script by its path. So a script's first
lines are always these two, its only path handling:

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # Blender's --python puts no folder on sys.path
    import bootstrap  # noqa: E402  (first: the checkout's root and scripts/ on sys.path)
"""
import sys
from pathlib import Path

SCRIPTS = Path(__file__).resolve().parent
ROOT = SCRIPTS.parent

for folder in (str(SCRIPTS), str(ROOT)):
    if folder not in sys.path:
        sys.path.insert(0, folder)
