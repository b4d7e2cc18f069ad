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
    --scheduler gives the same. The scheduler's task stream shows where the work ran: the box and the
    missing file as one task each, the sphere's tiles on both workers."""
    distributed = pytest.importorskip("distributed")
    weather_batch, weather_file = _scripts()
    lines = manifest.read_text().splitlines()
    manifest.write_text("\n".join([lines[0] + ",tile_size", lines[1] + ",8", lines[2] + ",", lines[3] + ","]) + "\n")
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                  dashboard_address=":0") as cluster, distributed.Client(cluster) as client:
        with distributed.get_task_stream(client=client) as batch_tasks:
            code, assets = weather_batch.run_batch(manifest, scheduler=cluster.scheduler_address, quiet=True,
                                                   tiles_from=20)
        sphere = assets[0]["argv"]
        by_cli = manifest.parent / "out" / "cli.ply"
        argv = [sphere[0], str(by_cli), *sphere[2:], "--scheduler", cluster.scheduler_address]
        with distributed.get_task_stream(client=client) as cli_tasks:
            assert weather_file.command(argv, say=lambda *_: None)[0] == 0
        workers = set(client.scheduler_info()["workers"])
    assert code == 1
    status = {a["name"]: a["status"] for a in assets}
    assert status == {"out/sphere.ply": "done", "out/box.glb": "done", "out/missing.ply": "FAILED"}
    ran = finished_tasks(batch_tasks.data)
    assert set(ran) == {"run_asset", "run_tile"}, ran
    assert sum(ran["run_asset"].values()) == 2  # the box and the missing file; the sphere's driver runs here
    assert set(ran["run_tile"]) == workers and sum(ran["run_tile"].values()) > 2, ran
    ran = finished_tasks(cli_tasks.data)
    assert set(ran) == {"run_tile"} and set(ran["run_tile"]) == workers, ran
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


def finished_tasks(records) -> dict:
    """{task name (the function's): {worker address: tasks that finished there}} of a Dask task stream."""
    from collections import Counter

    from dask.utils import key_split

    out = {}
    for record in records:
        if record["status"] == "OK":
            out.setdefault(key_split(record["key"]), Counter())[record["worker"]] += 1
    return out


def test_big_assets_hand_their_tiles_to_the_batch_executor(manifest):
    """An asset at --tiles-from or more is driven from the batch and its tiles given the batch's executor;
    the others are one task each on it. The executor is a thread pool that records what it is given."""
    from concurrent.futures import ThreadPoolExecutor

    weather_batch, _ = _scripts()
    lines = manifest.read_text().splitlines()
    manifest.write_text("\n".join([lines[0] + ",tile_size", lines[1] + ",8", lines[2] + ",", lines[3] + ","]) + "\n")
    given = []

    class Recording(ThreadPoolExecutor):
        def submit(self, fn, /, *args, **kwargs):
            given.append((fn.__name__, args[0][0] if fn.__name__ == "run_asset" else None))
            return super().submit(fn, *args, **kwargs)

    with Recording(max_workers=2) as pool:
        code, assets = weather_batch.run_batch(manifest, executor=pool, quiet=True, tiles_from=20)
    assert code == 1 and [a["status"] for a in assets] == ["done", "done", "FAILED"]
    assets_given = sorted(Path(src).name for name, src in given if name == "run_asset")
    assert assets_given == ["box.obj", "missing.ply"]  # the sphere (20 across) is not one task
    assert sum(name == "run_tile" for name, _ in given) > 2, given  # its tiles are
    assert {name for name, _ in given} == {"run_asset", "run_tile"}


def test_torus_tiles_on_a_two_worker_local_cluster():
    """The issue's case: a torus at resolution 96, radius 3, 2 iterations, in tiles of 24 on a 2-worker Dask
    LocalCluster (Client.get_executor) gives the dense job's mesh: the same vertices within float32
    rounding, the same faces (up to order); the tiles ran on the workers."""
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
        with distributed.get_task_stream(client=client) as stream:
            tiled = weather_mesh(v, t, dataclasses.replace(settings, tile_size=24), executor=executor)
        workers = set(client.scheduler_info()["workers"])
    # every tile (and every tile meshed again) a task on the cluster, and both workers had some
    ran = finished_tasks(stream.data)
    info = tiled.stats["tiles"]
    assert set(ran) == {"run_tile"} and set(ran["run_tile"]) == workers, ran
    assert sum(ran["run_tile"].values()) == info["processed"] + info["remeshed"] > 8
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
    pools of their own, and only the asset whose worker dies again fails. Real worker processes (spawned,
    as the batch's own pool) killed with SIGKILL, as the out-of-memory killer does: the batch's pool once
    every asset is on it, and the sphere's own pool on each of its runs."""
    import multiprocessing
    import signal
    from concurrent.futures import ProcessPoolExecutor

    weather_batch, _ = _scripts()
    made, killed = [], []

    class Killed(ProcessPoolExecutor):
        """A real pool whose worker is killed once the asset that kills it is on it (the batch's pool: once
        all three are)."""

        def __init__(self, workers, deadly):
            super().__init__(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
            self.deadly, self.queued = deadly, 0

        def submit(self, fn, argv, *rest):
            future = super().submit(fn, argv, *rest)
            self.queued += 1
            if self.deadly(argv, self.queued):
                pid = next(iter(self._processes))  # started by submit: the pool's first worker
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
            return future

    def new_executor(workers):
        made.append(workers)
        if workers is None:  # the batch's pool: it dies with every asset queued on it
            pool = Killed(2, lambda argv, queued: queued == 3)
        else:  # a pool for one asset: its worker dies only under the sphere
            pool = Killed(workers, lambda argv, queued: argv[0].endswith("sphere.stl"))
        return pool, "a pool whose worker is killed", lambda: pool.shutdown(wait=True, cancel_futures=True)

    code, assets = weather_batch.run_batch(manifest, quiet=True, new_executor=new_executor)
    assert code == 1
    status = {a["name"]: (a["status"], a["reason"]) for a in assets}
    assert status["out/box.glb"] == ("done", "")
    assert status["out/sphere.ply"] == ("FAILED", weather_batch.DIED)
    assert status["out/missing.ply"][0] == "FAILED" and "no such file" in status["out/missing.ply"][1]
    out = manifest.parent / "out"
    assert trimesh.load(out / "box.glb", force="mesh").is_watertight and not (out / "sphere.ply").exists()
    # the batch's pool, then one of its own for each asset it took with it (the sphere's worker killed)
    assert made == [None, 1, 1, 1] and len(killed) == 2
    for pid in killed:  # reaped by the pools' shutdown: not left as zombies
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


def test_bad_command_lines_are_one_line(manifest):
    """Issue 19, item 16: the batch's own options are refused in one line, exit 2, before any asset runs,
    as the file command's are (argparse printed its three-line usage for --workers 0)."""
    for args, message in ((["--workers", "0"], "--workers must be a whole number ≥ 1, got 0"),
                          (["--workers", "two"], "argument --workers: invalid int value"),
                          (["--workers", "1", "--scheduler", "tcp://127.0.0.1:1"], "not both")):
        code, stdout, stderr = _batch(manifest, *args, timeout=60)
        assert code == 2 and stderr.startswith("weather_batch.py: error: ") and message in stderr, (args, stderr)
        assert len(stderr.strip().splitlines()) == 1 and not stdout, (args, stderr)
    assert not any((manifest.parent / "out").iterdir())


def test_an_empty_cell_names_its_row(tmp_path):
    """Issue 19, item 16: a row with an empty input or output cell (a spreadsheet's blank row `,,`) says so
    and names its line; it used to be read as the manifest's folder (`input .: unknown extension`)."""
    weather_batch, _ = _scripts()
    trimesh.creation.icosphere(subdivisions=1).export(tmp_path / "s.stl")
    manifest = tmp_path / "m.csv"
    manifest.write_text("input,output,resolution\n,,\ns.stl,,16\n,o.ply,16\n")
    code, assets = weather_batch.run_batch(manifest, quiet=True, executor=_no_executor())
    assert code == 1 and [a["status"] for a in assets] == ["FAILED"] * 3
    assert [a["reason"] for a in assets] == [
        "line 2: the input and output cells are empty; every row needs an input and an output file",
        "line 3: the output cell is empty; every row needs an input and an output file",
        "line 4: the input cell is empty; every row needs an input and an output file"]
    code, stdout, _ = _batch(manifest, "--quiet", timeout=60)
    assert code == 1 and "line 2: the input and output cells are empty" in stdout and "unknown extension" not in stdout


def _no_executor():
    """An executor that no asset may reach: the rows above are refused before any work."""
    from concurrent.futures import Executor

    class Refuse(Executor):
        def submit(self, *args, **kwargs):
            raise AssertionError("an asset was submitted")

    return Refuse()


@pytest.mark.parametrize("rows, message", [
    (["s.stl,out/a.ply,16", "t.stl,out/./a.ply,16"], "lines 2 and 3 write the same file out/a.ply"),
    (["s.stl,out/a.ply,16", "s.stl,s.stl,16"], "line 3 writes its own input s.stl"),
    (["s.stl,out/a.ply,16", "out/a.ply,out/b.ply,16"], "line 2 writes out/a.ply, which line 3 reads"),
    (["s.stl,out/a.ply,16", "t.stl,out/b.ply,16,32"], "line 3 has cells beyond the header's 3 columns"),
], ids=["same output", "output is input", "output is another input", "cells beyond the header"])
def test_clashing_rows_refuse_the_manifest(tmp_path, rows, message):
    """Issue 19, item 17: a manifest whose rows clash is refused whole, exit 2 in one line naming the rows,
    before any asset runs (two rows writing one file exited 0 with one file; an output equal to its input
    was "skipped (finished)"; a cell beyond the header was dropped without a word)."""
    weather_batch, _ = _scripts()
    for name in ("s.stl", "t.stl"):
        trimesh.creation.icosphere(subdivisions=1).export(tmp_path / name)
    before = (tmp_path / "s.stl").read_bytes()
    (tmp_path / "out").mkdir()
    manifest = tmp_path / "m.csv"
    manifest.write_text("\n".join(["input,output,resolution", *rows]) + "\n")
    with pytest.raises(weather_batch.ManifestError, match=message):
        weather_batch.run_batch(manifest, quiet=True, executor=_no_executor())
    code, stdout, stderr = _batch(manifest, "--workers", "1", timeout=60)
    assert code == 2 and not stdout, stdout + stderr
    assert stderr.startswith(f"weather_batch.py: error: manifest {manifest}: ") and message in stderr, stderr
    assert len(stderr.strip().splitlines()) == 1, stderr
    assert not any((tmp_path / "out").iterdir()) and (tmp_path / "s.stl").read_bytes() == before


def test_sequence_steps_count_as_outputs(tmp_path):
    """Issue 19, item 17: a sequence writes OUTPUT_1 … OUTPUT_N (N from the options or the preset): another
    row's output, or the row's own input, among them is a clash too. Empty cells beyond the header (a
    trailing comma) carry nothing and are accepted."""
    weather_batch, _ = _scripts()
    manifest = tmp_path / "m.csv"
    manifest.write_text("input,output,resolution,sequence,iterations\n"
                        "s.stl,q.ply,16,true,3\nt.stl,q_2.ply,16,,,\n")
    with pytest.raises(weather_batch.ManifestError, match="lines 2 and 3 write the same file q_2.ply"):
        weather_batch.run_batch(manifest, quiet=True, executor=_no_executor())
    manifest.write_text("input,output,preset,sequence\nq_3.ply,q.ply,limestone,yes\n")
    options = _scripts()[1].core_modules()[0]
    # The preset, not the options, sets how many steps there are.
    assert options.read_preset(options.find_preset("limestone"))["iterations"] == 3
    with pytest.raises(weather_batch.ManifestError, match="line 2 writes its own input q_3.ply"):
        weather_batch.run_batch(manifest, quiet=True, executor=_no_executor())
    manifest.write_text("input,output,resolution,sequence,iterations\n"
                        "s.stl,q.ply,16,true,3\nt.stl,q_4.ply,16,,,\n")
    code, assets = weather_batch.run_batch(manifest, quiet=True, executor=_no_executor_but_fails())
    assert [a["status"] for a in assets] == ["FAILED", "FAILED"]  # no clash: both reach the executor


def _no_executor_but_fails():
    """An executor whose every asset fails at once: for manifests that must get as far as running."""
    from concurrent.futures import Executor, Future

    class Fails(Executor):
        def submit(self, fn, *args, **kwargs):
            future = Future()
            future.set_result({"code": 4, "error": "not run here", "seconds": 0.0, "faces": 0,
                               "voxels_before": 0, "voxels_after": 0, "outputs": []})
            return future

    return Fails()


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
