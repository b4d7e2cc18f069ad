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


# The same child with a probe on its process pools: every task submitted to a ProcessPoolExecutor (its
# function, the pool's worker PIDs, whether it finished there without an error) is written as JSON to the
# file named by STONE_WEATHERING_TASKS when the command exits. A ProcessPoolExecutor runs a task in one of
# its workers only, so a finished task there is work a worker did.
COUNTING_POOL_TASKS = r"""
import json, os, runpy, sys
from concurrent.futures import process
if sys.argv[1] == "--without-bpy":
    sys.modules["bpy"] = None
    del sys.argv[1]
tasks = []
submit = process.ProcessPoolExecutor.submit

def counted(self, fn, /, *args, **kwargs):
    future = submit(self, fn, *args, **kwargs)
    task = {"function": f"{fn.__module__}.{fn.__qualname__}", "workers": sorted(self._processes),
            "finished": False}
    tasks.append(task)
    future.add_done_callback(lambda f: task.update(finished=not f.cancelled() and f.exception() is None))
    return future

process.ProcessPoolExecutor.submit = counted
sys.argv = sys.argv[1:]
try:
    runpy.run_path(sys.argv[0], run_name="__main__")
finally:
    with open(os.environ["STONE_WEATHERING_TASKS"], "w", encoding="utf-8") as out:
        json.dump({"pid": os.getpid(), "tasks": tasks}, out)
"""


def write_inputs(folder: Path) -> dict:
    """The test inputs of the file command in `folder`: one file per format holding a sphere and a box as one
    mesh (``stone.<ext>``), a GLB with them as two separate meshes (``two``), and the one mesh's bounds."""
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    box.apply_translation((2.5, 0.0, 0.0))
    one = trimesh.util.concatenate([sphere, box])
    paths = {}
    for ext in ("obj", "ply", "stl", "glb", "gltf"):
        paths[ext] = folder / f"stone.{ext}"
        one.export(paths[ext])
    # Two separate meshes in one file: both must be weathered and written.
    two = trimesh.Scene()
    two.add_geometry(sphere, node_name="sphere", geom_name="sphere")
    two.add_geometry(box, node_name="box", geom_name="box")
    paths["two"] = folder / "two.glb"
    two.export(paths["two"])
    paths["bounds"] = one.bounds
    return paths



def write_bad_files(folder: Path) -> Path:
    """Files the file command must refuse, in `folder`: not a mesh, empty, random bytes in three formats,
    an STL header without facets."""
    import numpy as np

    rng = np.random.default_rng(0)
    files = {
        "garbage.obj": b"this is not a mesh\n",
        "empty.ply": b"",
        "noise.ply": rng.bytes(400),
        "noise.stl": rng.bytes(400),
        "noise.glb": rng.bytes(400),
        "header_only.stl": b"solid nothing\nendsolid nothing\n",
    }
    for name, data in files.items():
        (folder / name).write_bytes(data)
    return folder

def run(*args, timeout=300, script=SCRIPT):
    """(exit code, stdout, stderr) of ``weather_file.py ARGS`` with this venv's bpy module."""
    return _child([sys.executable, str(script), *map(str, args)], timeout)


def run_without_bpy(*args, timeout=300, script=SCRIPT):
    """(exit code, stdout, stderr) of ``weather_file.py ARGS`` where bpy cannot be imported."""
    return _child([sys.executable, "-c", WITHOUT_BPY, str(script), *map(str, args)], timeout)


def run_counting_pool_tasks(*args, tasks: Path, without_bpy: bool, timeout=300, script=SCRIPT):
    """(exit code, stdout, stderr, {"pid": the command's, "tasks": [...]}) of ``weather_file.py ARGS`` with
    the probe on its process pools (COUNTING_POOL_TASKS), writing to `tasks`."""
    import json

    cmd = [sys.executable, "-c", COUNTING_POOL_TASKS, *(["--without-bpy"] if without_bpy else []), str(script),
           *map(str, args)]
    code, stdout, stderr = _child(cmd, timeout, STONE_WEATHERING_TASKS=str(tasks))
    return code, stdout, stderr, json.loads(tasks.read_text(encoding="utf-8"))


def _child(cmd, timeout, **extra):
    env = dict(os.environ, **extra)
    env.pop("PYTHONPATH", None)
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=str(ROOT), env=env)
    return proc.returncode, proc.stdout, proc.stderr


def fresh_clone(folder: Path) -> Path:
    """The checkout's files as a fresh clone has them, in `folder`: tracked and new files, nothing
    gitignored (no wheels/, dist/, venvs); without git, a copy leaving those out."""
    import shutil

    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                            capture_output=True)
    if listed.returncode != 0:
        shutil.copytree(ROOT, folder, symlinks=True, ignore=shutil.ignore_patterns(
            ".git", ".venv*", "wheels", "dist", "build", "out", "__pycache__", "*.pyc", ".pytest_cache"))
        return folder
    for name in filter(None, listed.stdout.decode().split("\0")):
        src = ROOT / name
        if src.is_file() and not src.is_symlink():
            (folder / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, folder / name)
    return folder


# A child that sees only the standard library, bpy and numpy (`-I -S`, then one folder of links to this
# interpreter's two), as a real Blender sees its own Python: this venv's scipy and scikit-image are gone.
ISOLATED = ("import runpy, sys; sys.path.insert(0, sys.argv[1]); sys.argv = sys.argv[2:]; "
            "runpy.run_path(sys.argv[0], run_name='__main__')")


def _blenders_own_packages() -> set[str]:
    """The distributions a real Blender brings with its Python: bpy's and what it requires (numpy, and on
    5.x cattrs, requests ... which its own add-ons import at start-up), not the project's scipy or skimage."""
    import re
    from importlib import metadata

    names, todo = {"bpy"}, ["bpy"]
    while todo:
        for requirement in metadata.distribution(todo.pop()).requires or ():
            if "extra ==" in requirement:
                continue
            name = re.split(r"[\s;<>=!~\[(]", requirement, maxsplit=1)[0].lower()
            if name not in names:
                try:
                    metadata.distribution(name)
                except metadata.PackageNotFoundError:  # not installed here, so not importable either
                    continue
                names.add(name)
                todo.append(name)
    return names


def run_isolated(script: Path, *args, user: Path, timeout=300):
    """(exit code, stdout, stderr) of `script ARGS` in a child that cannot import this venv's packages but
    the ones a real Blender brings (bpy, numpy and bpy's own requirements), with Blender's user folder
    (extensions, their wheels) at `user`."""
    from importlib import metadata

    allowed = user.parent / "isolated_path"
    if not allowed.exists():
        allowed.mkdir(parents=True)
        for dist in map(metadata.distribution, sorted(_blenders_own_packages())):
            # each top-level package or module the distribution installs, and manylinux's *.libs folders
            tops = {Path(str(f)).parts[0] for f in dist.files or ()
                    if not Path(str(f)).parts[0].endswith((".dist-info", ".data")) and Path(str(f)).parts[0] != ".."}
            for top in sorted(tops):
                source = Path(dist.locate_file(top))
                if source.exists() and not (allowed / top).exists():
                    (allowed / top).symlink_to(source, target_is_directory=source.is_dir())
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "BLENDER_"))}
    env.update(HOME=str(user.parent / "home"), BLENDER_USER_RESOURCES=str(user))
    proc = subprocess.run([sys.executable, "-I", "-S", "-c", ISOLATED, str(allowed), str(script), *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=str(user.parent), env=env)
    return proc.returncode, proc.stdout, proc.stderr


def assert_tiles_ran_on_the_workers(ran: dict, workers: int) -> None:
    """What COUNTING_POOL_TASKS saw: the tile function, a task per tile (more than one), each finished in
    the pool, whose workers (at most `workers`) are processes other than the command's."""
    tasks = ran["tasks"]
    assert len(tasks) > 1, ran
    assert {t["function"] for t in tasks} == {"core.job.tiled.task.run_tile"}, ran
    assert all(t["finished"] for t in tasks), ran
    pids = {pid for t in tasks for pid in t["workers"]}
    assert 1 <= len(pids) <= workers and ran["pid"] not in pids, ran
