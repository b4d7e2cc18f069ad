"""Load this checkout into the bpy module the way Blender loads an installed extension.

Used by the Blender tests, the main job and the file command. A local extensions repository is
registered whose only entry links to the checkout, then the add-on is enabled as
``bl_ext.<repo>.stone_weathering`` — the same package path, relative imports and ``__package__``
that an extension installed from the built zip gets.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EXTENSION_ID = "stone_weathering"
REPO_MODULE = "stone_weathering_dev"
MODULE = f"bl_ext.{REPO_MODULE}.{EXTENSION_ID}"


def enable_extension(source: Path = ROOT) -> str:
    """Enable the extension from `source` (a checkout) and return its module name. Idempotent."""
    import bpy

    prefs = bpy.context.preferences
    if MODULE in prefs.addons:
        return MODULE
    repos = prefs.extensions.repos
    repo = next((r for r in repos if r.module == REPO_MODULE), None)
    if repo is None:
        directory = tempfile.mkdtemp(prefix="stone_weathering_repo_")
        os.symlink(source, os.path.join(directory, EXTENSION_ID), target_is_directory=True)
        repo = repos.new(name=REPO_MODULE, module=REPO_MODULE, custom_directory=directory, source='USER')
    result = bpy.ops.preferences.addon_enable(module=MODULE)
    if result != {'FINISHED'} or MODULE not in prefs.addons:
        raise RuntimeError(f"could not enable {MODULE} from {source}")
    return MODULE


def extension_module():
    """The enabled extension package itself (for its `core`, `operators`, ...)."""
    import importlib

    return importlib.import_module(enable_extension())


def ext(name: str):
    """A module of the enabled extension, e.g. ``core.volume.shapes``, imported under the package path Blender
    gives an installed extension (so a script runs the code users run)."""
    import importlib

    return importlib.import_module(f"{enable_extension()}.{name}")


def script_argv(argv: list[str]) -> list[str]:
    """A script's own arguments: those after ``--`` when Blender runs it (``blender --python S -- ...``),
    none when Blender was given only its own, and all but the script's name under the bpy module."""
    if "--" in argv:
        return argv[argv.index("--") + 1:]
    if any(a in argv for a in ("--python", "-P", "--background", "-b")):
        return []
    return argv[1:]
