"""scripts/weather_batch.py: a manifest of small assets, one failing, on worker processes and on a 2-worker
Dask LocalCluster; re-running skips what is finished; the exit status tells whether any asset failed."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

trimesh = pytest.importorskip("trimesh")  # development requirements: the file command's reader and writer

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = ROOT / "scripts"
BATCH = SCRIPTS / "weather_batch.py"


def _scripts():
    if str(SCRIPTS) not in sys.path:
        sys.path.insert(0, str(SCRIPTS))
    import weather_batch
    import weather_file

    return weather_batch, weather_file


@pytest.fixture
def manifest(tmp_path):
    """Three assets; the third names a file that does not exist."""
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    sphere.export(tmp_path / "sphere.stl")
    box = trimesh.creation.box((1.0, 0.6, 0.4))
    box.export(tmp_path / "box.obj")
    (tmp_path / "out").mkdir()
    path = tmp_path / "manifest.csv"
    path.write_text("input,output,preset,seed,resolution,radius,smoothing\n"
                    "sphere.stl,out/sphere.ply,granite,1,20,1.5,0.5\n"
                    "box.obj,out/box.glb,,2,16,1,\n"
                    "missing.ply,out/missing.ply,,,16,,\n")
    return path


def _batch(*args, timeout=300):
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    proc = subprocess.run([sys.executable, str(BATCH), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=str(ROOT), env=env)
    return proc.returncode, proc.stdout, proc.stderr


def test_failing_asset_rerun_and_exit_status(manifest):
    out = manifest.parent / "out"
    code, stdout, stderr = _batch(manifest, "--workers", "2")
    assert code == 1, stdout + stderr
    assert (out / "sphere.ply").is_file() and (out / "box.glb").is_file() and not (out / "missing.ply").exists()
    assert trimesh.load(out / "sphere.ply", process=False).is_watertight
    lines = stdout.splitlines()
    assert lines[0].split() == ["asset", "status", "time", "s", "faces", "volume", "kept"]
    rows = {line.split()[0]: line.split() for line in lines[2:5]}
    assert rows["out/sphere.ply"][1] == "done" and rows["out/box.glb"][1] == "done"
    assert rows["out/missing.ply"][1] == "FAILED"
    assert rows["out/sphere.ply"][-1] == "%" and 0 < float(rows["out/sphere.ply"][-2]) <= 100
    assert any("out/missing.ply: input" in line and "no such file" in line for line in lines)
    assert "2 weathered, 0 skipped (finished), 1 failed" in stdout

    # A second run skips the two finished assets and still reports the failing one.
    stamp = (out / "sphere.ply").stat().st_mtime_ns
    code, stdout, stderr = _batch(manifest, "--workers", "2", "--quiet")
    assert code == 1 and "0 weathered, 2 skipped (finished), 1 failed" in stdout, stdout + stderr
    assert (out / "sphere.ply").stat().st_mtime_ns == stamp
    # An input newer than its output makes that asset unfinished; with the failing row gone, exit 0.
    text = manifest.read_text().splitlines()
    manifest.write_text("\n".join(text[:3]) + "\n")
    later = (out / "box.glb").stat().st_mtime + 10
    os.utime(manifest.parent / "box.obj", (later, later))
    code, stdout, stderr = _batch(manifest, "--workers", "1", "--quiet")
    assert code == 0 and "1 weathered, 1 skipped (finished), 0 failed" in stdout, stdout + stderr


def test_manifest_errors_are_usage(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("input,output,colour\nsphere.stl,o.ply,red\n")
    code, _, stderr = _batch(bad, timeout=60)
    assert code == 2 and "unknown column(s) colour" in stderr and len(stderr.strip().splitlines()) == 1
    bad.write_text("source,output\nsphere.stl,o.ply\n")
    code, _, stderr = _batch(bad, timeout=60)
    assert code == 2 and "no input column" in stderr
    code, _, stderr = _batch(tmp_path / "none.csv", timeout=60)
    assert code == 2 and "cannot be read" in stderr


def test_row_options_become_the_file_commands(tmp_path):
    weather_batch, _ = _scripts()
    row = {"_line": 2, "input": "a.stl", "output": "o/a.ply", "normal": "0 1 0", "sequence": "true",
           "permute": "no", "mineral": "a:0:0.5:1; b:0.5:1:2", "correlation-length": "3"}
    argv = weather_batch.asset_argv(row, tmp_path)
    assert argv[:2] == [str(tmp_path / "a.stl"), str(tmp_path / "o/a.ply")]
    assert argv[2:] == ["--normal", "0", "1", "0", "--sequence", "--no-permute", "--mineral", "a:0:0.5:1",
                        "--mineral", "b:0.5:1:2", "--correlation-length", "3", "--quiet"]
    # --sequence is finished when every step's file is there (here the iterations come from the options).
    (tmp_path / "a.stl").write_text("x")
    argv = weather_batch.asset_argv({"_line": 2, "input": "a.stl", "output": "a.ply", "iterations": "2",
                                     "sequence": "yes"}, tmp_path)
    assert [p.name for p in weather_batch.expected_outputs(argv)] == ["a_1.ply", "a_2.ply"]
    (tmp_path / "a_1.ply").write_text("x")
    assert not weather_batch.finished(argv)
    (tmp_path / "a_2.ply").write_text("x")
    assert weather_batch.finished(argv)


def test_dask_local_cluster_gives_the_in_process_mesh(manifest):
    """Two Dask worker processes weather the assets, the sphere in tiles of 8 voxels spread over them
    (driven from the batch: --tiles-from 20) and the box as one task; each mesh is the one this process
    makes itself, densely: the same vertices (within float32 rounding) and faces. The file command's own
    --scheduler gives the same."""
    distributed = pytest.importorskip("distributed")
    weather_batch, weather_file = _scripts()
    lines = manifest.read_text().splitlines()
    manifest.write_text("\n".join([lines[0] + ",tile_size", lines[1] + ",8", lines[2] + ",", lines[3] + ","]) + "\n")
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                  dashboard_address=":0") as cluster:
        code, assets = weather_batch.run_batch(manifest, scheduler=cluster.scheduler_address, quiet=True,
                                               tiles_from=20)
        sphere = assets[0]["argv"]
        by_cli = manifest.parent / "out" / "cli.ply"
        argv = [sphere[0], str(by_cli), *sphere[2:], "--scheduler", cluster.scheduler_address]
        assert weather_file.command(argv, say=lambda *_: None)[0] == 0
    assert code == 1
    status = {a["name"]: a["status"] for a in assets}
    assert status == {"out/sphere.ply": "done", "out/box.glb": "done", "out/missing.ply": "FAILED"}
    for written in (assets[0]["argv"][1], assets[1]["argv"][1], by_cli):
        asset = assets[1] if str(written).endswith(".glb") else assets[0]
        here = Path(written).with_name("here" + Path(written).suffix)
        argv = [a for a in asset["argv"] if a not in ("--tile-size", "8")]  # dense, in this process
        assert weather_file.command([argv[0], str(here), *argv[2:]], say=lambda *_: None)[0] == 0
        a = trimesh.load(str(written), force="mesh", process=False)
        b = trimesh.load(str(here), force="mesh", process=False)
        assert len(a.vertices) == len(b.vertices)
        gap, index = cKDTree(b.vertices).query(a.vertices)
        assert gap.max() < 1e-6 and len(set(index.tolist())) == len(index)
        np.testing.assert_array_equal(_rows(index[a.faces]), _rows(b.faces))


def test_big_assets_hand_their_tiles_to_the_batch_executor(manifest, monkeypatch):
    """An asset at --tiles-from or more is driven from the batch and its tiles given the batch's executor;
    the others are one task each on it."""
    from concurrent.futures import ThreadPoolExecutor

    weather_batch, weather_file = _scripts()
    _, engine, _ = weather_file.core_modules()
    plain = engine.weather_mesh
    given = {}

    def weather_mesh(vertices, triangles, settings, progress=None, executor=None, memory_budget=None):
        given[settings.resolution] = executor
        return plain(vertices, triangles, settings, progress, memory_budget=memory_budget)

    monkeypatch.setattr(engine, "weather_mesh", weather_mesh)
    with ThreadPoolExecutor(max_workers=2) as pool:
        code, assets = weather_batch.run_batch(manifest, executor=pool, quiet=True, tiles_from=20)
    assert code == 1 and [a["status"] for a in assets] == ["done", "done", "FAILED"]
    assert given == {20: pool, 16: None}


def test_torus_tiles_on_a_two_worker_local_cluster():
    """The issue's case: a torus at resolution 96, radius 3, 2 iterations, in tiles of 24 on a 2-worker Dask
    LocalCluster (Client.get_executor) gives the dense job's mesh: the same vertices within float32
    rounding, the same faces (up to order)."""
    import dataclasses

    from core.job.run import weather_mesh
    from core.settings import WeatherSettings

    distributed = pytest.importorskip("distributed")
    torus = trimesh.creation.torus(major_radius=1.0, minor_radius=0.4)
    v, t = np.asarray(torus.vertices), np.asarray(torus.faces)
    settings = WeatherSettings(resolution=96, radius=3, iterations=2)
    dense = weather_mesh(v, t, settings)
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                  dashboard_address=":0") as cluster, distributed.Client(cluster) as client:
        executor = client.get_executor(pure=False)
        tiled = weather_mesh(v, t, dataclasses.replace(settings, tile_size=24), executor=executor)
    assert len(tiled.vertices) == len(dense.vertices) and len(tiled.faces) == len(dense.faces)
    gap, index = cKDTree(dense.vertices).query(tiled.vertices)
    assert gap.max() < 1e-6 and len(set(index.tolist())) == len(index)
    np.testing.assert_array_equal(_rows(index[tiled.faces]), _rows(dense.faces))


def _rows(faces):
    """Faces as a set: each one's corners sorted, then the faces in lexicographic order."""
    corners = np.sort(np.asarray(faces), axis=1)
    return corners[np.lexsort(corners.T[::-1])]


def test_a_dead_worker_fails_only_its_asset(manifest):
    """A process pool whose worker dies breaks for every asset queued on it: those run again one by one in
    pools of their own, and only the asset whose worker dies again fails. (Here a thread pool stands in,
    raising BrokenProcessPool for the sphere as a dead worker's pool does.)"""
    from concurrent.futures import ThreadPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    weather_batch, _ = _scripts()
    made = []

    class Dying(ThreadPoolExecutor):
        def submit(self, fn, argv, *rest):
            def run():
                if argv[0].endswith("sphere.stl"):
                    raise BrokenProcessPool("a child process terminated abruptly")
                return fn(argv, *rest)
            return super().submit(run)

    def new_executor(workers):
        pool = Dying(max_workers=workers or 2)
        made.append(workers)
        return pool, "a dying pool", pool.shutdown

    code, assets = weather_batch.run_batch(manifest, quiet=True, new_executor=new_executor)
    assert code == 1
    status = {a["name"]: (a["status"], a["reason"]) for a in assets}
    assert status["out/box.glb"] == ("done", "")
    assert status["out/sphere.ply"] == ("FAILED", weather_batch.DIED)
    assert status["out/missing.ply"][0] == "FAILED" and "no such file" in status["out/missing.ply"][1]
    assert made == [None, 1]  # the batch's pool, then one of its own for the sphere


def test_every_option_is_a_column(tmp_path):
    """The manifest's columns are the file command's options, the directable ones included, each cell turned
    into the option as the command line would give it."""
    weather_batch, _ = _scripts()
    row = {"_line": 2, "input": "a.ply", "output": "b.ply", "mode": "cavernous", "steps": "5",
           "exposure_direction": "1 0 0", "exposure-strength": "0.5", "accessibility": "yes", "interpolate": "no",
           "material": "strata", "hollows": "moss", "tile_size": "16", "mineral": "a:0:0.5:1; b:0.5:1:2",
           "sequence": "false"}
    argv = weather_batch.asset_argv(row, tmp_path)
    assert argv[2:] == ["--mode", "cavernous", "--steps", "5", "--exposure-direction", "1", "0", "0",
                        "--exposure-strength", "0.5", "--accessibility", "--no-interpolate", "--material-source", "strata",
                        "--hollows", "moss", "--tile-size", "16", "--mineral", "a:0:0.5:1", "--mineral", "b:0.5:1:2",
                        "--no-sequence", "--quiet"]
    manifest = tmp_path / "m.csv"
    manifest.write_text("input,output," + ",".join(k for k in row if k not in ("_line", "input", "output"))
                        + "\na.ply,b.ply," + ",".join("x" for _ in range(len(row) - 3)) + "\n", encoding="utf-8")
    assert len(weather_batch.read_manifest(manifest)) == 1  # every column known
