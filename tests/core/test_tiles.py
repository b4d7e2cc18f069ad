"""Tiled weathering against the dense pipeline, its reference: the same voxels, the same vertices after
welding (same lattice edges, coordinates within 1e-6), the same faces and attributes."""
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import trimesh
from skimage.measure import marching_cubes

from core.volume import shapes, voxelise
from core.volume.meshing import lattice_edge_keys
from core.errors import Cancelled, WeatheringError
from core.settings import WeatherSettings
import core.job.plan
import core.job.run
from core.job.plan import (SPARSE_TILES, cube_bounds, estimate_tiled, halo_widths, is_closed, sparse_plan,
                           tile_counts)
from core.job.run import weather_mesh
from core.job.tiled.driver import weather_tiled, workers_for
from core.job.tiled.task import TileTask, run_tile


def edge_keys(vertices, grid):
    """The lattice edge each vertex lies on (lower corner and axis) as one integer."""
    return lattice_edge_keys(grid.voxel_index(vertices), grid.shape)


def assert_same_mesh(dense, tiled, mesh):
    assert tiled.stats["voxels_before"] == dense.stats["voxels_before"]
    assert tiled.stats["voxels_after"] == dense.stats["voxels_after"]
    assert len(tiled.vertices) == len(dense.vertices)
    assert len(tiled.faces) == len(dense.faces)
    _, grid = voxelise.index_triangles(mesh.vertices, mesh.faces, voxel_size=dense.stats["voxel_size"])
    kd, kt = edge_keys(dense.vertices, grid), edge_keys(tiled.vertices, grid)
    od, ot = np.argsort(kd), np.argsort(kt)
    np.testing.assert_array_equal(kd[od], kt[ot])
    np.testing.assert_allclose(tiled.vertices[ot], dense.vertices[od], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(tiled.mineral_index[ot], dense.mineral_index[od])
    np.testing.assert_array_equal(tiled.colours[ot], dense.colours[od])
    np.testing.assert_allclose(tiled.depth[ot], dense.depth[od], rtol=0, atol=1e-6)

    def canonical(result, order):
        rank = np.empty(len(order), np.int64)
        rank[order] = np.arange(len(order))
        f = rank[result.faces]
        # a face as its corners from the smallest on, winding kept
        f = np.take_along_axis(f, (np.argmin(f, axis=1)[:, None] + np.arange(3)) % 3, axis=1)
        return f[np.lexsort(f.T[::-1])]

    np.testing.assert_array_equal(canonical(tiled, ot), canonical(dense, od))


def compare(mesh, settings, tile_size, **kw):
    dense = weather_mesh(mesh.vertices, mesh.faces, settings)
    tiled = weather_tiled(mesh.vertices, mesh.faces, settings, tile_size=tile_size, **kw)
    assert_same_mesh(dense, tiled, mesh)
    return dense, tiled


def torus():
    return trimesh.creation.torus(1.0, 0.4, major_sections=48, minor_sections=24)


def bell_mesh(n=48):
    verts, faces, _, _ = marching_cubes(np.pad(shapes.bell(n), 2).astype(np.float32), 0.5)
    # two units across: the dense mesh's own float32 vertices are good to 1e-6 there
    return trimesh.Trimesh(verts * (2.0 / n), faces[:, ::-1], process=False)


def dumbbell():
    """A big ball and a small one joined by a thin rod: the rod wears away, the small ball falls."""
    big = trimesh.creation.icosphere(3, 1.0)
    small = trimesh.creation.icosphere(2, 0.42)
    small.apply_translation((1.75, 0, 0))
    rod = trimesh.creation.cylinder(0.07, 1.0, sections=12)
    rod.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0)))
    rod.apply_translation((1.05, 0, 0))
    return trimesh.util.concatenate([big, small, rod])


def test_the_issue_torus_in_tiles_of_24_is_the_dense_mesh():
    from dataclasses import replace

    settings = WeatherSettings(resolution=96, radius=3, iterations=2)
    mesh = torus()
    dense = weather_mesh(mesh.vertices, mesh.faces, settings)  # tile_size=0: dense at this size
    assert "tiles" not in dense.stats
    tiled = weather_mesh(mesh.vertices, mesh.faces, replace(settings, tile_size=24))
    assert_same_mesh(dense, tiled, mesh)
    assert tiled.stats["tiles"]["processed"] > 8
    # watertight: every edge in exactly two faces, once each way
    assert trimesh.Trimesh(tiled.vertices, tiled.faces, process=False).is_watertight


@pytest.mark.parametrize("radius, iterations, tile", [(2, 1, 16), (4, 3, 20), (0, 1, 16)])
def test_a_sphere_with_other_radii_iterations_and_tiles(radius, iterations, tile):
    settings = WeatherSettings(resolution=48, radius=radius, iterations=iterations, seed=3)
    compare(trimesh.creation.icosphere(3, 1.0), settings, tile)


def test_tiles_smaller_than_the_halo():
    settings = WeatherSettings(resolution=32, radius=1.5, iterations=1, smoothing=0.5)
    _, tiled = compare(trimesh.creation.icosphere(3, 1.0), settings, 10)
    assert tiled.stats["tiles"]["halo"] > 10


@pytest.mark.parametrize("shape, tile, halo", [((263, 100, 40), 256, 25), ((300, 530, 513), 256, 25),
                                               ((50, 7, 1), 8, 20), ((64, 65, 96), 32, 0)])
def test_the_cubes_cover_the_grid_once_and_no_last_one_is_a_sliver(shape, tile, halo):
    counts = tile_counts(shape, tile, halo)
    seen = np.zeros(shape, np.int32)
    for index in np.ndindex(*counts):
        lo, hi = cube_bounds(index, tile, counts, shape)
        last = np.asarray(index) == counts - 1
        width = hi - lo
        assert np.all(width[~last] == tile)
        # no sliver: a last cube is as wide as a tile or a halo, whichever is less (or the whole axis), and
        # at most a halo less one voxel wider than a tile
        assert np.all(width[last] >= np.minimum(min(tile, halo), np.asarray(shape)[last]))
        assert np.all(width[last] < tile + max(halo, 1))
        seen[tuple(slice(a, b) for a, b in zip(lo, hi))] += 1
    assert np.all(seen == 1)
    if halo == 0:  # nothing to join
        assert tuple(counts) == tuple(-(-np.asarray(shape) // tile))


def test_a_sliver_at_the_grid_end_joins_the_tile_before():
    # tiles of the grid's width less 3 voxels: a sliver of 3 would cost a whole box; it joins the first tile
    mesh = trimesh.creation.icosphere(3, 1.0)
    settings = WeatherSettings(resolution=40, radius=2, iterations=1, seed=2)
    dense = weather_mesh(mesh.vertices, mesh.faces, settings)
    tile = int(max(dense.stats["grid_shape"])) - 3
    _, tiled = compare(mesh, settings, tile)
    assert tiled.stats["tiles"]["count"] == 1


def fine_cube():
    cube = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    for _ in range(4):
        cube = cube.subdivide()
    return cube


def test_all_stone_tiles_deep_inside_are_skipped():
    settings = WeatherSettings(resolution=96, radius=2, iterations=1)
    _, tiled = compare(fine_cube(), settings, 24)
    info = tiled.stats["tiles"]
    assert info["stone"] >= 1  # classified from their corners, never run, no mesh
    assert info["processed"] == info["count"] - info["stone"]


def test_all_air_tiles_between_two_stones_are_skipped():
    a = trimesh.creation.icosphere(3, 1.0)
    b = trimesh.creation.icosphere(3, 1.0)
    b.apply_translation((8.0, 0, 0))
    settings = WeatherSettings(resolution=128, radius=2, iterations=1, drop_fragments=0.3)
    _, tiled = compare(trimesh.util.concatenate([a, b]), settings, 16)
    info = tiled.stats["tiles"]
    assert info["processed"] + info["stone"] < info["count"]


def test_a_shape_that_fits_in_one_tile():
    settings = WeatherSettings(resolution=40, radius=2, iterations=2, seed=1)
    _, tiled = compare(trimesh.creation.icosphere(2, 1.0), settings, 64)
    assert tiled.stats["tiles"]["count"] == 1


def test_the_bell_with_its_handle_and_grains():
    settings = WeatherSettings(resolution=48, radius=2.5, iterations=2, seed=5)
    compare(bell_mesh(), settings, 20)


@pytest.mark.parametrize("kind", ["image_stack", "bricks", "strata"])
def test_every_material_is_keyed_on_the_world_lattice(kind):
    from core.settings import MaterialSource

    rng = np.random.default_rng(0)
    source = (MaterialSource(kind=kind, images=[rng.random((16, 16)) for _ in range(5)], permute=True)
              if kind == "image_stack" else MaterialSource(kind=kind, scale=0.1))
    settings = WeatherSettings(resolution=32, radius=2, iterations=2, material=source, seed=7)
    compare(trimesh.creation.icosphere(3, 1.0), settings, 16)


def test_a_fragment_that_falls_is_dropped_across_tiles():
    settings = WeatherSettings(resolution=64, radius=3, iterations=1, drop_fragments=0.2)
    dense, tiled = compare(dumbbell(), settings, 16)
    # the small ball broke off and fell: fewer voxels than with fragments kept
    kept = weather_mesh(*_mesh(dumbbell()), WeatherSettings(resolution=64, radius=3, iterations=1,
                                                            drop_fragments=0.0))
    assert dense.stats["voxels_after"] < kept.stats["voxels_after"]
    assert tiled.stats["tiles"]["remeshed"] > 0



@pytest.mark.parametrize("case", ["torus", "fragments"])
def test_tiles_on_the_band_engine_give_the_dense_mesh(case):
    """Each tile weathers on the band engine (issue 21's tiles over the band) and the welded mesh is still the
    dense job's: two iterations on the torus, and a fragment that falls across tiles (links and remeshing).
    (test_band checks a tile's depths read from the wide distance where its narrow one was clipped.)"""
    mesh, settings, tile = {
        "torus": (torus(), WeatherSettings(resolution=96, radius=3, iterations=2), 24),
        "fragments": (dumbbell(), WeatherSettings(resolution=64, radius=3, iterations=1, drop_fragments=0.2), 16),
    }[case]
    dense, tiled = compare(mesh, settings, tile, engine="band")
    assert dense.stats["engine"] == "dense"
    assert tiled.stats["engine"] == "band" and tiled.stats["tiles"]["band"] == tiled.stats["tiles"]["processed"]
    if case == "fragments":
        assert tiled.stats["tiles"]["remeshed"] > 0

def _mesh(m):
    return m.vertices, m.faces


def test_any_executor_and_progress_per_tile():
    settings = WeatherSettings(resolution=40, radius=2, iterations=1)
    mesh = trimesh.creation.icosphere(2, 1.0)
    seen = []
    with ThreadPoolExecutor(max_workers=1) as pool:
        tiled = weather_tiled(mesh.vertices, mesh.faces, settings, tile_size=16, executor=pool,
                              progress=lambda f, m: seen.append((f, m)))
    assert_same_mesh(weather_mesh(mesh.vertices, mesh.faces, settings), tiled, mesh)
    assert sum("tile" in m for _, m in seen) == tiled.stats["tiles"]["processed"]
    assert [f for f, _ in seen] == sorted(f for f, _ in seen)



def test_a_cancel_cancels_the_tiles_not_yet_started_on_the_callers_executor():
    """Cancelled from the progress callback after the first tile: the tiles still queued on the caller's
    executor are cancelled and never run, nothing more is submitted, and the call returns at once.

    The executor is the caller's (weather_tiled does not shut it down, so only its own cancel stops the
    queue): two threads, and every tile after the first waits at its start until the test lets it go,
    so when the callback raises, two tiles are running and the others of the window wait in the queue."""
    import threading
    import time

    settings = WeatherSettings(resolution=40, radius=2, iterations=1)
    mesh = trimesh.creation.icosphere(2, 1.0)
    go = threading.Event()
    started, submitted = [], []

    class Gated(ThreadPoolExecutor):
        def submit(self, fn, /, *args, **kwargs):
            def run():
                started.append(args[0].index)
                if len(started) > 1:
                    go.wait(60)
                return fn(*args, **kwargs)

            future = super().submit(run)
            submitted.append(future)
            return future

    def cancel(fraction, message):
        if message.startswith("tile"):
            raise Cancelled()

    pool = Gated(max_workers=2)
    try:
        clock = time.perf_counter()
        with pytest.raises(Cancelled):
            weather_tiled(mesh.vertices, mesh.faces, settings, tile_size=16, executor=pool, progress=cancel)
        seconds = time.perf_counter() - clock
    finally:
        go.set()
        pool.shutdown(wait=True)
    queued = [f for f in submitted if f.cancelled()]
    # the window is two tiles per worker: one finished, two held at their start, at least one queued
    assert len(submitted) == 2 * workers_for(pool) == 4
    assert len(queued) >= 1 and len(started) == len(submitted) - len(queued) <= 3
    assert seconds < 10, seconds  # it did not wait for the held tiles (a loose bound, not a timing race)


def test_the_tile_function_runs_in_another_process():
    from concurrent.futures import ProcessPoolExecutor
    import multiprocessing

    settings = WeatherSettings(resolution=32, radius=2, iterations=1)
    mesh = trimesh.creation.icosphere(2, 1.0)
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
        tiled = weather_tiled(mesh.vertices, mesh.faces, settings, tile_size=24, executor=pool)
    assert_same_mesh(weather_mesh(mesh.vertices, mesh.faces, settings), tiled, mesh)


def lattice_corners(keys, shape):
    """The lower corner of each vertex's lattice edge, from edge_keys / TileResult.keys."""
    c = np.asarray(keys) // 3
    return np.stack([c // (shape[1] * shape[2]), (c // shape[2]) % shape[1], c % shape[2]], axis=1)


def tile_alone_is_dense(mesh, settings, dense, lo, hi, halo) -> bool:
    """Whether one tile, cube lo..hi, run alone (run_tile on the TileTask weather_tiled would make, its
    box grown by `halo`) gives the dense job's vertices, minerals and depths on the lattice edges whose
    lower corner lies in its cube (the cube's own; a tile also makes the edges on its upper faces)."""
    h = dense.stats["voxel_size"]
    p, grid = voxelise.index_triangles(mesh.vertices, mesh.faces, voxel_size=h)
    shape = np.asarray(grid.shape)
    lo, hi = np.asarray(lo), np.asarray(hi)
    box_lo, box_hi = np.maximum(lo - halo, 0), np.minimum(hi + halo, shape)
    near = voxelise.triangles_near(p, box_lo, box_hi)
    lower, upper = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    job = TileTask(tuple(int(x) for x in lo // 8), tuple(int(x) for x in lo), tuple(int(x) for x in hi),
                        tuple(int(x) for x in box_lo), tuple(int(x) for x in box_hi), grid, p[near], settings,
                        (tuple(map(float, lower)), tuple(map(float, upper))), halo_widths(settings, h), False)
    got = run_tile(job)

    def own(keys):
        corner = lattice_corners(keys, shape)
        return np.all((corner >= lo) & (corner < hi), axis=1)

    kd = edge_keys(dense.vertices, grid)
    want = own(kd)
    assert want.sum() > 20, "the cube must hold surface for the comparison to mean anything"
    if got.keys is None:
        return False
    mine = own(got.keys)
    if not np.array_equal(np.sort(kd[want]), np.sort(got.keys[mine])):
        return False
    od, ot = np.argsort(kd[want]), np.argsort(got.keys[mine])
    return bool(np.abs(dense.vertices[want][od] - got.vertices[mine][ot]).max() <= 1e-6
                and np.array_equal(dense.mineral_index[want][od], got.mineral[mine][ot])
                and np.abs(dense.depth[want][od] - got.depth[mine][ot]).max() <= 1e-6)


@pytest.mark.parametrize("radius, iterations, smoothing", [(1.5, 1, 0.5), (2, 3, 0.5), (3, 2, 1.0)])
def test_the_halo_holds_what_a_tile_needs(radius, iterations, smoothing):
    """The halo against what a tile needs, found by trying: a tile of 8 where a sphere's surface crosses it
    (its box stays inside the grid on every side but +x, beyond the surface) is run alone with halos
    from 0 up until its part of the mesh is the dense job's. That halo is the independent figure:
    the tile needs one (with a voxel less it differs from the dense mesh), and halo_widths' is at least
    it, and gives the dense mesh too.

    halo_widths bounds each reach for every shape and random field, so on this sphere it is 3-4 times what
    the tile needs (19 for 6, 28 for 7, 29 for 8 when this was written); the whole tiled jobs against the
    dense ones are the tests above."""
    mesh = trimesh.creation.icosphere(4, 1.0)
    settings = WeatherSettings(resolution=64, radius=radius, iterations=iterations, smoothing=smoothing,
                               drop_fragments=0.0, seed=1)
    dense = weather_mesh(mesh.vertices, mesh.faces, settings)
    assert dense.stats["grid_shape"] == (71, 71, 71)
    lo, hi = (60, 30, 30), (68, 38, 38)
    halo = halo_widths(settings, dense.stats["voxel_size"])["halo"]
    needed = next((k for k in range(halo + 1) if tile_alone_is_dense(mesh, settings, dense, lo, hi, k)), None)
    assert needed is not None, f"even halo_widths' halo of {halo} does not give the dense mesh"
    print(f"halo {halo}, needed {needed}")
    assert needed > 0  # the case needs a halo: with needed - 1 the tile's mesh is not the dense one
    assert tile_alone_is_dense(mesh, settings, dense, lo, hi, halo)


def test_an_open_mesh_runs_every_tile_and_still_matches():
    mesh = trimesh.creation.icosphere(3, 1.0)
    open_mesh = trimesh.Trimesh(mesh.vertices, mesh.faces[5:], process=False)  # a few faces missing
    assert is_closed(voxelise.index_triangles(mesh.vertices, mesh.faces, voxel_size=0.05)[0])
    assert not is_closed(voxelise.index_triangles(open_mesh.vertices, open_mesh.faces, voxel_size=0.05)[0])
    settings = WeatherSettings(resolution=40, radius=2, iterations=1)
    _, tiled = compare(open_mesh, settings, 12)
    assert tiled.stats["tiles"]["processed"] == tiled.stats["tiles"]["count"]


def test_what_tiles_cannot_do_is_refused_with_a_reason():
    mesh = trimesh.creation.icosphere(1, 1.0)
    with pytest.raises(WeatheringError, match="sequence"):
        weather_tiled(mesh.vertices, mesh.faces, WeatherSettings(resolution=16, keep_steps=True,
                                                                  iterations=2), tile_size=8)
    with pytest.raises(WeatheringError, match="tile size"):
        weather_tiled(mesh.vertices, mesh.faces, WeatherSettings(resolution=16), tile_size=2000)


def test_the_estimate_is_bounded_by_the_tile_not_the_grid():
    from core.volume.grid import Grid

    settings = WeatherSettings(resolution=1024, radius=4, iterations=1)
    grid = Grid((0.0, 0.0, 0.0), 1.0 / 1024, (1031, 1031, 1031))
    est = estimate_tiled(grid, settings, budget=4 * 2**30, workers=2)
    assert est.peak_bytes < 4 * 2**30
    assert (est.tile_size + 2 * est.halo) ** 3 <= voxelise.MAX_VOXELS
    small = estimate_tiled(grid, settings, tile_size=64, budget=4 * 2**30, workers=2)
    assert small.tile_bytes < est.tile_bytes


@pytest.mark.parametrize("budget_gib", [1, 4, 19, 20, 22, 64])
def test_the_automatic_tile_is_the_largest_that_fits_or_nearly_the_least_memory(budget_gib):
    # A 4096 stone under a budget its mesh alone nearly fills: the smallest tiles would save a few hundred MB
    # and take hours (ten thousands of tiles whose halos are most of their work); the largest tile whose
    # peak is within NEAR_PEAK of the least is taken instead. Where some fit, the largest of those.
    from core.job import plan
    from core.volume.grid import Grid

    settings = WeatherSettings(resolution=4096, radius=6, iterations=1)
    grid = Grid((0.0, 0.0, 0.0), 1.0 / 4096, (4100, 4000, 4110))
    budget = budget_gib * 2**30
    each = [estimate_tiled(grid, settings, tile_size=t, budget=budget, workers=2) for t in plan.AUTO_TILES]
    fits = [e for e in each if e.peak_bytes <= budget]
    least = min(e.peak_bytes for e in each)
    want = fits[0] if fits else next(e for e in each if e.peak_bytes <= least * plan.NEAR_PEAK)
    got = estimate_tiled(grid, settings, budget=budget, workers=2)
    assert got == want
    if not fits:
        assert got.tile_size >= 128 and got.seconds < 0.5 * each[-1].seconds


def test_a_sub_box_voxelises_like_the_whole_grid():
    mesh = torus()
    occ, grid, sdf = voxelise.solid(mesh.vertices, mesh.faces, voxel_size=2.8 / 50)
    sdf = sdf()
    p, same = voxelise.index_triangles(mesh.vertices, mesh.faces, voxel_size=2.8 / 50)
    assert same == grid
    lo, hi = np.array([3, 10, 2]), np.array([40, 41, 20])
    near = voxelise.triangles_near(p, lo, hi)
    assert near.sum() < len(p)
    got, distance = voxelise.solid_box(p[near], grid.shape, lo, hi)
    box = tuple(slice(a, b) for a, b in zip(lo, hi))
    np.testing.assert_array_equal(got, occ[box])
    r = voxelise.SDF_REACH
    inner = tuple(slice(r, b - a - r) for a, b in zip(lo, hi))
    np.testing.assert_array_equal(distance()[inner], sdf[box][inner])
    lines = [np.arange(0, n, 5) for n in grid.shape]
    np.testing.assert_array_equal(voxelise.occupancy_at(p, grid.shape, lines), occ[np.ix_(*lines)])


def test_weather_mesh_runs_in_tiles_when_asked_or_when_the_dense_job_does_not_fit():
    from dataclasses import replace

    from core.job.run import estimate
    from core.job.units import face_bounds

    mesh = torus()
    settings = WeatherSettings(resolution=48, radius=2, iterations=1)
    dense = weather_mesh(mesh.vertices, mesh.faces, settings)
    asked = weather_mesh(mesh.vertices, mesh.faces, replace(settings, tile_size=16))
    assert asked.stats["tiles"]["size"] == 16
    assert_same_mesh(dense, asked, mesh)
    lower, upper = face_bounds(mesh.vertices, mesh.faces)
    grid = voxelise.grid_for(lower, upper, dense.stats["voxel_size"], 0)
    # automatic: a budget the dense grid does not fit sends the job to tiles that do (a grid big enough for
    # its tiles to need less than it)
    big = replace(settings, resolution=192)
    big_grid = voxelise.grid_for(lower, upper, (upper - lower).max() / 192, 0)
    whole = estimate(lower, upper, big, budget=2**40).peak_bytes
    budget = (whole + estimate_tiled(big_grid, big, budget=whole - 1).peak_bytes) // 2
    assert estimate_tiled(big_grid, big, budget=budget).peak_bytes <= budget < whole
    auto = weather_mesh(mesh.vertices, mesh.faces, big, memory_budget=budget)
    assert "tiles" in auto.stats
    assert_same_mesh(weather_mesh(mesh.vertices, mesh.faces, big), auto, mesh)
    # the estimate is of the job's own grid; the memory dense and tiled jobs really use (under a budget too)
    # is measured against their estimates in test_memory_estimate.py
    assert estimate(lower, upper, settings).grid_shape == dense.stats["grid_shape"]
    # a budget below the fixed part neither fits, and the small grid's tiles would need more than it: the
    # job (and its estimate) stays dense (issue 19, item 13: the smaller plan is quoted, and runs)
    budget = 40 * 2**20
    assert estimate_tiled(grid, settings, budget=budget).peak_bytes > estimate(
        lower, upper, settings, budget=2**40).peak_bytes > budget
    assert "tiles" not in weather_mesh(mesh.vertices, mesh.faces, settings, memory_budget=budget).stats
    assert estimate(lower, upper, settings, budget=budget) == estimate(lower, upper, settings, budget=2**40)
    # what tiles cannot do keeps the automatic job dense, and is refused with an explicit tile size
    directed = replace(settings, exposure_strength=0.5)
    assert "tiles" not in weather_mesh(mesh.vertices, mesh.faces, directed, memory_budget=budget).stats
    with pytest.raises(WeatheringError, match="exposure"):
        weather_mesh(mesh.vertices, mesh.faces, replace(directed, tile_size=16))
    with pytest.raises(WeatheringError, match="mask"):
        weather_mesh(mesh.vertices, mesh.faces, replace(settings, tile_size=16),
                     point_mask=np.ones(len(mesh.vertices)))
    with pytest.raises(WeatheringError, match="tile size"):
        weather_mesh(mesh.vertices, mesh.faces, replace(settings, tile_size=3))


def test_a_stone_worn_away_whole_is_told_the_same_in_tiles():
    slab = trimesh.creation.box(extents=(1.0, 1.0, 0.03))
    settings = WeatherSettings(resolution=64, radius=3, iterations=1)
    with pytest.raises(WeatheringError) as dense:
        weather_mesh(slab.vertices, slab.faces, settings)
    with pytest.raises(WeatheringError) as tiled:
        weather_tiled(slab.vertices, slab.faces, settings, tile_size=24)
    assert str(tiled.value) == str(dense.value)


def test_the_automatic_mode_tiles_stones_scattered_over_a_big_grid(monkeypatch):
    # two stones at opposite corners of their grid: the tiles near their faces are a small share of it,
    # so the automatic mode runs in tiles and gives the dense mesh; one compact stone, an open mesh and a
    # painted mask stay dense (the size threshold is lowered so a small grid can show it)
    monkeypatch.setattr(core.job.plan, "SPARSE_FROM", 0)
    a = trimesh.creation.icosphere(3, 0.1)
    b = a.copy()
    b.apply_translation((1.0, 1.0, 1.0))
    pair = trimesh.util.concatenate([a, b])
    settings = WeatherSettings(resolution=128, radius=2, iterations=1)
    auto = weather_mesh(pair.vertices, pair.faces, settings)
    info = auto.stats["tiles"]
    assert info["size"] in SPARSE_TILES and info["processed"] <= info["count"] // 2
    h = auto.stats["voxel_size"]
    sphere = trimesh.creation.icosphere(3, 1.0)
    assert sparse_plan(sphere.vertices, sphere.faces, 2.0 / 128, settings) is None
    open_pair = trimesh.Trimesh(pair.vertices, pair.faces[3:], process=False)
    assert sparse_plan(open_pair.vertices, open_pair.faces, h, settings) is None
    masked = weather_mesh(pair.vertices, pair.faces, settings, point_mask=np.ones(len(pair.vertices)))
    assert "tiles" not in masked.stats
    monkeypatch.setattr(core.job.run, "sparse_plan", lambda *args, **kw: None)
    dense = weather_mesh(pair.vertices, pair.faces, settings)
    assert "tiles" not in dense.stats
    assert_same_mesh(dense, auto, pair)
