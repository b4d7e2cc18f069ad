"""Blender tests: the real bpy module, the extension enabled the way Blender loads an installed one.

Without bpy (plain core runs) these tests are not collected, so the core suite keeps running anywhere.
"""
from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import pytest

from tests.strict import STRICT

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

# Presets the tests save must not land in the developer's own Blender configuration.
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="stone_weathering_user_"))

try:
    import bpy
except ImportError:
    if STRICT:
        raise  # a Blender venv whose bpy does not import must fail the run, not pass on core alone
    collect_ignore_glob = ["test_*.py"]
    bpy = None

if bpy is not None:
    from scripts import blender_setup


@pytest.fixture(scope="session")
def ext():
    """The enabled extension package (bl_ext.<repo>.stone_weathering)."""
    return blender_setup.extension_module()


@pytest.fixture(autouse=True)
def scene(ext, monkeypatch):
    """A fresh factory scene for every test: the default cube selected and active, nothing else."""
    monkeypatch.delenv("STONE_WEATHERING_MEMORY_LIMIT", raising=False)
    bpy.ops.wm.read_homefile(app_template="")
    blender_setup.enable_extension()
    prefs = bpy.context.preferences.addons[blender_setup.MODULE].preferences
    prefs.memory_limit = 0.0
    yield bpy.context.scene


@pytest.fixture
def settings(scene):
    """Scene settings made small and quick so a full job takes well under a second."""
    s = scene.stone_weathering
    s.resolution = 24
    s.radius = 1.5
    s.smoothing = 0.5
    # The default cube has a material of its own, which a result keeps by default (Materials: Source);
    # these tests look at the operator's own mineral material.
    s.materials = 'MINERALS'
    return s


def select_only(*objects):
    for obj in bpy.context.view_layer.objects:
        obj.select_set(False)
    for obj in objects:
        obj.select_set(True)
    if objects:
        bpy.context.view_layer.objects.active = objects[0]


def object_state(obj):
    """Everything a user would notice changing on an object: transform, mesh, modifiers, materials."""
    import numpy as np

    mesh = obj.data
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    return {
        "matrix": tuple(tuple(row) for row in obj.matrix_world),
        "mesh": mesh.name,
        "vertices": co.tobytes(),
        "polygons": len(mesh.polygons),
        "modifiers": tuple((m.name, m.type) for m in obj.modifiers),
        "materials": tuple(m.name if m else None for m in mesh.materials),
    }


def scene_state():
    """Names of every object, mesh, material and image, and each mesh object's state."""
    return {
        "objects": sorted(o.name for o in bpy.data.objects),
        "meshes": sorted(m.name for m in bpy.data.meshes),
        "materials": sorted(m.name for m in bpy.data.materials),
        "images": sorted(i.name for i in bpy.data.images),
        "states": {o.name: object_state(o) for o in bpy.data.objects if o.type == 'MESH'},
        "selected": sorted(o.name for o in bpy.context.selected_objects),
        "active": bpy.context.view_layer.objects.active.name if bpy.context.view_layer.objects.active else None,
    }


@pytest.fixture
def select():
    return select_only


@pytest.fixture
def state():
    return scene_state
