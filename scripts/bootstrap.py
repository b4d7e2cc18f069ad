"""The scripts' one bootstrap: this checkout's root (core, command, ...) and scripts/ (the scripts' shared
modules) on sys.path, whatever started the script. Every script imports it before anything of the checkout.

``python scripts/NAME.py`` has put scripts/ on sys.path already. Blender (``blender --python
scripts/NAME.py``) puts no folder there, so the scripts Blender runs add their own folder in the line before
``import bootstrap``; that line is the only path handling a script carries.
"""
import sys
from pathlib import Path

SCRIPTS = Path(__file__).resolve().parent
ROOT = SCRIPTS.parent

for folder in (str(SCRIPTS), str(ROOT)):
    if folder not in sys.path:
        sys.path.insert(0, folder)
