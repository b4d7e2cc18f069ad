"""core.job.process: a job in a child process gives what the same job gives in this process, and stops at once."""
from __future__ import annotations

import dataclasses
import os
import signal
import time
from types import SimpleNamespace

import numpy as np
import pytest

from core.job.process import WeatherJob, python_executable
from core.job.run import estimate, weather_mesh
from core.job.units import face_bounds
from core.settings import DEFAULT_MINERALS, MaterialSource, MineralSpec, WeatherSettings, settings_from_dict
from core.errors import WeatheringError


def box_mesh(lower, upper):
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    t = np.array([tri for a, b, c, d in quads for tri in ((a, b, c), (a, c, d))])
    return v, t


def item(name, lower=(-1, -1, -1), upper=(1, 1, 1)):
    v, t = box_mesh(lower, upper)
    return SimpleNamespace(name=name, vertices=v, triangles=t)


SMALL = WeatherSettings(resolution=24, radius=1.5, iterations=2, smoothing=0.5)


def test_a_child_process_job_gives_exactly_the_in_process_result():
    inputs = [item("a"), item("b", (0, 0, 0), (1, 2, 1))]
    seen = []
    job = WeatherJob(inputs, SMALL, on_progress=lambda f, m: seen.append((f, m)))
    assert python_executable() is not None
    job.start()
    assert job.wait(timeout=120) and job.error is None and not job.cancelled
    for got, src in zip(job.results, inputs):
        want = weather_mesh(src.vertices, src.triangles, SMALL)
        np.testing.assert_array_equal(got.vertices, want.vertices)
        np.testing.assert_array_equal(got.faces, want.faces)
        np.testing.assert_array_equal(got.mineral_index, want.mineral_index)
        np.testing.assert_array_equal(got.depth, want.depth)
        assert got.mineral_names == want.mineral_names
    fractions = [f for f, _ in seen]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    assert any(m.startswith("b: ") for _, m in seen)


def gone(pid: int) -> bool:
    """Whether no process has this PID any more (killed and reaped: not even a zombie)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_cancel_stops_a_long_job_at_once_and_leaves_no_process():
    """Cancel while the child weathers a job that runs for many seconds: the child is killed (SIGKILL, the
    signal cancel sends, not an exit of its own) and reaped within a few seconds, and nothing of the job
    comes back. Each of these is what the process did, not the flag cancel() sets."""
    big = dataclasses.replace(SMALL, resolution=400, iterations=4)
    started = []
    job = WeatherJob([item("big")], big, on_progress=lambda f, m: started.append(time.perf_counter()))
    job.start()
    deadline = time.perf_counter() + 60
    while not started and time.perf_counter() < deadline:  # the child is working
        time.sleep(0.01)
    assert started, "the child never reported progress"
    time.sleep(0.5)
    assert not job.done
    process = job._process
    assert process.poll() is None and not gone(process.pid)
    t0 = time.perf_counter()
    job.cancel()
    assert job.wait(timeout=5), "the job's thread still waits for its child 5 s after cancel"
    print(f"cancel stopped the child after {1000 * (time.perf_counter() - t0):.1f} ms")
    if os.name == "posix":
        assert process.returncode == -signal.SIGKILL
    assert gone(process.pid)
    assert job.done and job.cancelled and job.results == [None] and job.error is None


def test_cancel_before_start_does_no_work():
    job = WeatherJob([item("a")], SMALL)
    job.cancel()
    job.start()
    assert job.wait(timeout=30)
    assert job.cancelled and job.results == [None]
    assert job._process is None  # no child was even started


def test_a_refusal_in_the_child_comes_back_as_the_same_error():
    broken = SimpleNamespace(name="flat", vertices=np.zeros((3, 3)), triangles=np.array([[0, 1, 2]]))
    job = WeatherJob([item("a"), broken], SMALL)
    job.start()
    assert job.wait(timeout=120)
    assert isinstance(job.error, WeatheringError)
    with pytest.raises(WeatheringError) as direct:
        weather_mesh(broken.vertices, broken.triangles, SMALL)
    # the same message, saying which input it is about
    assert str(job.error) == f"'flat': {direct.value}"
    assert job.results[0] is not None and job.results[1] is None


def test_a_child_killed_from_outside_is_reported_as_out_of_memory():
    big = dataclasses.replace(SMALL, resolution=300, iterations=4)
    job = WeatherJob([item("big")], big, on_progress=lambda f, m: job._process.kill())
    job.start()
    assert job.wait(timeout=60)
    assert not job.cancelled and isinstance(job.error, MemoryError)


def test_settings_survive_the_trip_to_the_child():
    images = [np.linspace(0, 1, 12).reshape(3, 4), np.ones((3, 4))]
    settings = WeatherSettings(
        resolution=40, radius=2.5, iterations=3, seed=7, correlation_length=3.0, smoothing=0.25,
        drop_fragments=0.0, minerals=DEFAULT_MINERALS[:1] + (
            MineralSpec("soft", 0.45, 1.0, 1.4, 0.1, (0.1, 0.2, 0.3)),),
        material=MaterialSource(kind="image_stack", images=images, permute=True, normal=(1, 0, 0)))
    back = settings_from_dict(dataclasses.asdict(settings))
    assert dataclasses.replace(back, material=None) == dataclasses.replace(settings, material=None)
    assert dataclasses.replace(back.material, images=None) == dataclasses.replace(settings.material, images=None)
    for a, b in zip(back.material.images, images):
        np.testing.assert_array_equal(a, b)
    plain = WeatherSettings()
    assert settings_from_dict(dataclasses.asdict(plain)) == plain


@pytest.mark.parametrize("where", ["child", "here"])
def test_an_inputs_own_voxel_size_and_hint_are_used_in_either_process(where):
    tiny = SimpleNamespace(**vars(item("tiny", (0, 0, 0), (0.01, 0.01, 0.01))), voxel_size=0.01 / 16, hint="")
    flat = SimpleNamespace(name="flat", vertices=np.zeros((3, 3)), triangles=np.array([[0, 1, 2]]),
                           hint="weather it on its own")
    shared = dataclasses.replace(SMALL, radius=0.0, voxel_size=0.5)
    job = WeatherJob([tiny], shared)
    job.start() if where == "child" else job._run_here()
    assert job.wait(timeout=120) and job.error is None
    want = weather_mesh(tiny.vertices, tiny.triangles, dataclasses.replace(shared, voxel_size=0.01 / 16))
    np.testing.assert_array_equal(job.results[0].vertices, want.vertices)
    assert job.results[0].stats["voxel_size"] == pytest.approx(0.01 / 16)
    job = WeatherJob([flat], shared)
    job.start() if where == "child" else job._run_here()
    assert job.wait(timeout=120)
    assert str(job.error).startswith("'flat': ") and str(job.error).endswith("; weather it on its own")


def test_a_job_on_a_cluster_runs_its_tiles_there_and_gives_the_dense_stone():
    """The add-on preference "Cluster Address": the child process sends a tiled job's tiles to the Dask
    scheduler's workers; the stone is the dense job's."""
    from scipy.spatial import cKDTree

    distributed = pytest.importorskip("distributed")
    src = item("a")
    settings = dataclasses.replace(SMALL, resolution=40, tile_size=16)
    dense = weather_mesh(src.vertices, src.triangles, dataclasses.replace(settings, tile_size=0))
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                  dashboard_address=":0") as cluster:
        job = WeatherJob([src], settings, cluster=cluster.scheduler_address)
        job.start()
        assert job.wait(timeout=300) and job.error is None, job.error
        with distributed.Client(cluster) as client:
            # the scheduler saw the tiles: tasks named after the tile function
            ran = client.run_on_scheduler(lambda dask_scheduler: sorted(dask_scheduler.task_prefixes))
    (got,) = job.results
    assert len(got.vertices) == len(dense.vertices) and len(got.faces) == len(dense.faces)
    gap, twin = cKDTree(dense.vertices).query(got.vertices)
    assert gap.max() < 1e-6 and len(np.unique(twin)) == len(twin)
    assert any("tile" in prefix for prefix in ran), ran


@pytest.mark.parametrize("address, message", [
    ("tcp://127.0.0.1:1", "cannot connect to the cluster at tcp://127.0.0.1:1"),
])
def test_a_cluster_that_is_not_there_is_a_clear_refusal(address, message):
    # in tiles: a dense job runs here and never connects (tests/core/test_cluster.py)
    job = WeatherJob([item("a")], dataclasses.replace(SMALL, tile_size=16), cluster=address)
    with pytest.raises(WeatheringError, match=message):
        job.run()


def test_the_memory_budget_reaches_the_job_and_tiles_it():
    src = item("a")
    settings = dataclasses.replace(SMALL, resolution=128)
    lower, upper = face_bounds(src.vertices, src.triangles)
    dense = estimate(lower, upper, settings, budget=2**40)
    budget = dense.peak_bytes - 1
    assert estimate(lower, upper, settings, budget=budget).peak_bytes <= budget
    seen = []
    job = WeatherJob([src], settings, on_progress=lambda f, m: seen.append(m), memory_budget=budget)
    job.run()
    assert any("tile" in m for m in seen)
    want = weather_mesh(src.vertices, src.triangles, settings, memory_budget=2**40)
    assert len(job.results[0].vertices) == len(want.vertices)


def test_a_spare_child_gives_the_same_result_serves_the_next_job_and_is_killed_by_cancel():
    """keep_warm(1) starts a child ahead (its imports and warm-up job done before a request): the next job
    takes that very process and gives exactly the in-process result; having answered, the child waits for
    the next job (a live preview's next change starts at once) and gives it its exact result too; a cancel
    kills it like any child; keep_warm(0) leaves no spare running."""
    from core.job import process as job_process

    job_process.keep_warm(1)
    try:
        (spare,) = [c.process for c in job_process._spares]  # noqa: SLF001 — which process the job must take
        for name, settings in (("a", SMALL), ("b", dataclasses.replace(SMALL, seed=5, radius=2.5))):
            job = WeatherJob([item(name)], settings)
            job.start()
            assert job.wait(timeout=120) and job.error is None
            want = weather_mesh(item(name).vertices, item(name).triangles, settings)
            np.testing.assert_array_equal(job.results[0].vertices, want.vertices)
            np.testing.assert_array_equal(job.results[0].faces, want.faces)
            # The same process served it, and is the spare again (no new interpreter was started).
            assert [c.process for c in job_process._spares] == [spare] and spare.poll() is None  # noqa: SLF001
        # A failed job's child is not handed on: the next starts afresh.
        failed = WeatherJob([item("c")], dataclasses.replace(SMALL, radius=40.0, iterations=8))
        failed.start()
        assert failed.wait(timeout=120) and failed.error is not None
        assert gone(spare.pid)
        (again,) = [c.process for c in job_process._spares]  # noqa: SLF001
        assert again is not spare
        big = WeatherJob([item("big")], dataclasses.replace(SMALL, resolution=400, iterations=4))
        big.start()
        time.sleep(1.0)
        big.cancel()
        assert big.wait(timeout=5) and big.cancelled and big._process is again  # noqa: SLF001
        assert gone(again.pid)
    finally:
        spares = [c.process for c in job_process._spares]  # noqa: SLF001
        job_process.keep_warm(0)
    for left in spares:
        left.wait(timeout=5)
        assert gone(left.pid)
