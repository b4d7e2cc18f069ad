"""Every example in README.md and docs/ marked ``<!-- runnable -->`` runs as written, at a small resolution.

Each block runs in a scratch folder that holds what the examples name: ``scene.blend`` (Blender's factory
scene: the Cube, selected and active), ``statue.stl``, ``statue.obj``, ``wall.obj``, ``in.stl``. The
extension is installed there as a user would have it, in ``user_default`` (``BLENDER_USER_RESOURCES`` points
into the scratch folder; the checkout is linked in as ``extensions/user_default/stone_weathering``), so
``bl_ext.user_default.stone_weathering`` is what the examples enable. What the bpy module stands in for:

- a ``python`` block runs with this interpreter (the bpy module), after enabling the extension as a
  user's preferences would;
- in a ``sh`` block, ``python``/``python3``/``python3.11``/``.venv-*/bin/python`` is this interpreter;
  ``blender -c stone_weathering ARGS`` is ``scripts/weather_file.py ARGS`` (the same command, one parser);
  ``blender --background --python SCRIPT -- ARGS`` is ``SCRIPT ARGS``; ``blender --background FILE
  --python-expr CODE`` opens FILE and runs CODE.

``--resolution N`` and ``resolution=N`` become 24 (the grids, not the meaning, are what take time here); a
bake's ``size=N`` and ``samples=N`` (in a ``weather_stone_bake(...)`` call) and ``--bake N`` become 64 and 2.
Every command must exit 0, and every mesh or .blend file it names that was not there before must exist
after (with ``--sequence``, its ``_1`` … ``_N``).
"""
from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from tests import doc_blocks as docs

ROOT = docs.ROOT
SMALL = "24"
BAKE_SIZE, BAKE_SAMPLES = "64", "2"
OUTPUTS = (".obj", ".ply", ".stl", ".glb", ".gltf", ".blend")
ENABLE = ("import bpy\n"
          "bpy.ops.preferences.addon_enable(module='bl_ext.user_default.stone_weathering')\n")

RUNNABLE = [b for p in docs.doc_files() for b in docs.blocks(p) if b.runnable]


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    trimesh = pytest.importorskip("trimesh")
    folder = tmp_path_factory.mktemp("doc_examples")
    user = folder / "user"
    (user / "extensions" / "user_default").mkdir(parents=True)
    os.symlink(ROOT, user / "extensions" / "user_default" / "stone_weathering", target_is_directory=True)
    # PWD as a shell's `cd` sets it: Blender 4.2 resolves a relative path against $PWD, not the process's
    # working directory, so without it `save_as_mainfile(filepath='scene.blend')` lands in pytest's folder.
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(user), PWD=str(folder))
    stone = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    stone.export(folder / "statue.stl")
    stone.export(folder / "statue.obj")
    stone.export(folder / "in.stl")
    trimesh.creation.box(extents=(2.0, 0.4, 1.2)).export(folder / "wall.obj")
    made = subprocess.run([sys.executable, "-c", "import bpy; bpy.ops.wm.save_as_mainfile(filepath='scene.blend')"],
                          cwd=folder, env=env, capture_output=True, text=True, timeout=300)
    assert made.returncode == 0 and (folder / "scene.blend").is_file(), made.stdout[-2000:] + made.stderr[-2000:]
    return folder, env


def _small_bake(call: re.Match) -> str:
    text = re.sub(r"\bsize=\d+", f"size={BAKE_SIZE}", call.group(0))
    return re.sub(r"\bsamples=\d+", f"samples={BAKE_SAMPLES}", text)


def _small(text: str) -> str:
    text = re.sub(r"(--resolution[ =])\d+", rf"\g<1>{SMALL}", text)
    text = re.sub(r"(--bake[ =])\d+", rf"\g<1>{BAKE_SIZE}", text)
    text = re.sub(r"\bweather_stone_bake\([^)]*\)", _small_bake, text)
    return re.sub(r"\bresolution=\d+", f"resolution={SMALL}", text)


def _script(token: str) -> str:
    return str(ROOT / token) if token.startswith(("scripts/", "benchmarks/")) else token


def command(line: str) -> list[str]:
    """The argv that runs one documented shell command here (see the module's docstring)."""
    tokens = shlex.split(_small(line), comments=True)
    program, rest = tokens[0], tokens[1:]
    if re.fullmatch(r"(.*/)?python(3(\.\d+)?)?", program):
        return [sys.executable, *map(_script, rest)]
    if program == "blender":
        if rest[:2] in (["-c", "stone_weathering"], ["--command", "stone_weathering"]):
            return [sys.executable, str(ROOT / "scripts" / "weather_file.py"), *rest[2:]]
        if "--python" in rest and "--" in rest:
            script = rest[rest.index("--python") + 1]
            return [sys.executable, _script(script), *rest[rest.index("--") + 1:]]
        if "--python-expr" in rest:
            blend = next((t for t in rest if t.endswith(".blend")), None)
            code = rest[rest.index("--python-expr") + 1]
            opening = f"bpy.ops.wm.open_mainfile(filepath={blend!r})\n" if blend else ""
            return [sys.executable, "-c", ENABLE + opening + code]
    raise AssertionError(f"a runnable example uses a command this test cannot run: {line!r}")


def _expected_outputs(argv: list[str], folder: Path) -> list[Path]:
    names = [a for a in argv[2:] if a.endswith(OUTPUTS) and not (folder / a).exists()]
    if "-c" in argv[:2]:
        names = re.findall(r"filepath=['\"]([^'\"]+\.blend)['\"]", argv[2])
        names = [n for n in names if not (folder / n).exists()]
    if "--sequence" in argv:
        iterations = int(argv[argv.index("--iterations") + 1]) if "--iterations" in argv else 1
        names = [f"{Path(n).stem}_{k}{Path(n).suffix}" for n in names for k in range(1, iterations + 1)]
    return [folder / n for n in names]


def _run(argv, folder, env, where):
    expected = _expected_outputs(argv, folder)
    done = subprocess.run(argv, cwd=folder, env=env, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, f"{where}: {shlex.join(argv)[:300]}\nexit {done.returncode}\n{done.stderr[-3000:]}"
    missing = [str(p.name) for p in expected if not p.exists()]
    assert not missing, f"{where}: {missing} not written"


@pytest.mark.parametrize("block", RUNNABLE, ids=[b.where() for b in RUNNABLE])
def test_runnable_example(block, scratch):
    folder, env = scratch
    if block.lang in ("python", "py"):
        _run([sys.executable, "-c", ENABLE + _small(block.text)], folder, env, block.where())
    elif block.lang in ("sh", "bash", "shell"):
        for k, line in enumerate(docs.shell_lines(block.text)):
            _run(command(line), folder, env, f"{block.where()}+{k + 1}")
    else:
        raise AssertionError(f"{block.where()}: a runnable block must be sh or python, not {block.lang!r}")


def test_examples_are_marked():
    """The marker is read: README.md and docs/headless.md have runnable examples of both kinds."""
    assert {b.lang for b in RUNNABLE} >= {"sh", "python"}
    assert {b.path.name for b in RUNNABLE} >= {"README.md", "headless.md"}
