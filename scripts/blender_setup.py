"""Load this checkout into the bpy module the way Blender loads an installed extension.

Used by the Blender tests, the main job and the file command. A local extensions repository is
registered whose only entry links to the checkout, then the add-on is enabled as
``bl_ext.<repo>.stone_weathering`` — the same package path, relative imports and ``__package__``
that an extension installed from the built zip gets.

Blender installs the wheels the manifest lists from the entry's ``wheels/`` folder, which a fresh clone
lacks (``scripts/build_extension.py`` fills it). Where it lacks some and an installed Stone Weathering
extension (from the zip) holds them, the entry borrows that copy's wheel files, so a real Blender with
the extension installed runs the checkout without a build (docs/packaging.md).
"""
from __future__ import annotations

import importlib
import os
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EXTENSION_ID = "stone_weathering"
REPO_MODULE = "stone_weathering_dev"
MODULE = f"bl_ext.{REPO_MODULE}.{EXTENSION_ID}"
# What core imports from the wheels (edt and cc3d are optional speed-ups with a scipy fallback).
REQUIRED_IMPORTS = ("scipy.ndimage", "skimage.measure")


def manifest_wheels(source: Path = ROOT) -> list[str]:
    """The manifest's wheel paths, relative to the package (``./wheels/<file>.whl``)."""
    import tomllib

    with open(source / "blender_manifest.toml", "rb") as f:
        return list(tomllib.load(f).get("wheels", []))


def installed_copies(source: Path = ROOT) -> list[Path]:
    """The folders of Stone Weathering extensions installed in Blender's enabled repositories (not `source`)."""
    import bpy

    found = []
    for repo in bpy.context.preferences.extensions.repos:
        if repo.module == REPO_MODULE or not repo.enabled or not repo.directory:
            continue
        folder = Path(repo.directory) / EXTENSION_ID
        if (folder / "blender_manifest.toml").is_file() and folder.resolve() != source.resolve():
            found.append(folder)
    return found


def link_package(source: Path, target: Path) -> dict:
    """Make `target` the repository's entry for `source`; returns {wheel: installed copy's file} borrowed.

    A symlink to `source` when it holds every wheel its manifest lists, or no installed copy holds the
    missing ones; else a folder of links to `source`'s entries whose ``wheels/`` links each wheel to
    `source`'s file or to an installed copy's (same file name, so the same pin and build)."""
    wheels = manifest_wheels(source)
    missing = [w for w in wheels if not (source / w).is_file()]
    borrowed = {}
    if missing:
        copies = installed_copies(source)
        for wheel in missing:
            held = next((c / wheel for c in copies if (c / wheel).is_file()), None)
            if held is not None:
                borrowed[wheel] = held
    if not borrowed:
        os.symlink(source, target, target_is_directory=True)
        return borrowed
    target.mkdir()
    for entry in source.iterdir():
        if entry.name != "wheels":
            (target / entry.name).symlink_to(entry, target_is_directory=entry.is_dir())
    for wheel in wheels:
        held = source / wheel if (source / wheel).is_file() else borrowed.get(wheel)
        if held is not None:
            (target / wheel).parent.mkdir(parents=True, exist_ok=True)
            (target / wheel).symlink_to(held)
    return borrowed


def missing_import() -> str | None:
    """'<module> (<why>)' for the first module core needs that this Python cannot import, else None."""
    for name in REQUIRED_IMPORTS:
        try:
            importlib.import_module(name)
        except ImportError as exc:  # a missing wheel, or one built for another Python
            return f"{name.partition('.')[0]} ({exc})"
    return None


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
        link_package(Path(source), Path(directory) / EXTENSION_ID)
        repo = repos.new(name=REPO_MODULE, module=REPO_MODULE, custom_directory=directory, source='USER')
    result = bpy.ops.preferences.addon_enable(module=MODULE)
    if result != {'FINISHED'} or MODULE not in prefs.addons:
        raise RuntimeError(f"could not enable {MODULE} from {source}")
    return MODULE


def extension_module():
    """The enabled extension package itself (for its `core`, `operators`, ...)."""
    return importlib.import_module(enable_extension())


def script_argv(argv: list[str]) -> list[str]:
    """A script's own arguments: those after ``--`` when Blender runs it (``blender --python S -- ...``),
    none when Blender was given only its own, and all but the script's name under the bpy module."""
    if "--" in argv:
        return argv[argv.index("--") + 1:]
    if any(a in argv for a in ("--python", "-P", "--background", "-b")):
        return []
    return argv[1:]
