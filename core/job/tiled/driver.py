"""The tiled job's driver: plan the tiles, run them on an executor, drop fragments across them, remesh the
tiles that lost some, weld the pieces into the dense job's ``WeatheredMesh``."""
from __future__ import annotations

import time
from concurrent.futures import FIRST_COMPLETED, Executor, ThreadPoolExecutor, wait
from typing import Optional

import numpy as np

from ...errors import WeatheringError
from ...settings import ProgressFn, WeatherSettings, check_settings
from ..memory import default_budget
from ..plan import (PROCESS, STONE, SparsePlan, check_tileable, classify_tiles, cube_bounds, cube_voxels,
                    estimate_tiled, halo_widths, is_closed, tile_counts)
from ..result import WeatheredMesh
from ..units import face_bounds, voxel_size_for
from ..worn_away import worn_away_message
from .fragments import affected_tiles, dropped_labels, final_voxels
from .task import TileTask, run_tile
from .weld import weld


def weather_tiled(vertices, triangles, settings: WeatherSettings, progress: Optional[ProgressFn] = None, *,
                  executor: Optional[Executor] = None, tile_size: int = 0, budget: Optional[int] = None,
                  skip: bool = True, plan: Optional[SparsePlan] = None,
                  engine: Optional[str] = None) -> WeatheredMesh:
    """``weather_mesh`` in tiles: the same WeatheredMesh (vertices after welding within float32
    rounding of the dense ones, the same faces and attributes). tile_size 0 picks one for the budget
    (bytes; default the memory available); ``skip=False`` runs every tile (what skipping gains, for the
    benchmark); ``plan``: ``sparse_plan``'s, whose tile size and closed, indexed triangles it takes;
    ``engine``: each tile's weathering engine, as ``weather_dense``'s (None: automatic, per tile box)."""
    from ...volume import voxelise
    from ...volume.meshing import mineral_colours

    check_settings(settings)
    check_tileable(settings)
    report = progress or (lambda fraction, message: None)
    clock = time.perf_counter()
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles)
    lower, upper = face_bounds(v, t)
    h = voxel_size_for(lower, upper, settings)
    budget = default_budget() if budget is None else int(budget)
    widths = halo_widths(settings, h)
    halo = widths["halo"]
    report(0.0, "voxelising")
    if plan is not None:
        tile_size, (p, grid) = plan.tile_size, plan.indexed
    else:
        p, grid = voxelise.index_triangles(v, t, voxel_size=h)
    own = executor is None
    workers = workers_for(executor)
    est = estimate_tiled(grid, settings, tile_size=int(tile_size), budget=budget, workers=workers)
    tile = est.tile_size
    if (tile + 2 * halo) ** 3 > voxelise.MAX_VOXELS:
        raise WeatheringError(f"a tile of {tile} voxels with its halo of {halo} would have more than "
                              f"{voxelise.MAX_VOXELS:,} voxels; lower the tile size")
    if est.mesh_bytes > budget:
        raise WeatheringError(
            f"the weathered mesh would have about {est.mesh_vertices:,} vertices and need about "
            f"{est.mesh_bytes / 2**30:.1f} GiB, more than the {budget / 2**30:.1f} GiB available; lower the "
            "resolution")
    shape = np.asarray(grid.shape, np.int64)
    counts = tile_counts(shape, tile, halo)
    # Skipping reads a face-free box's occupancy off its corners, which holds where the winding number is
    # the same all through such a box: a closed, consistently wound surface. Anything else runs every tile.
    if skip and (plan is not None or is_closed(p)):
        kinds = classify_tiles(p, grid, tile, halo, counts)
    else:
        kinds = np.full(tuple(counts), PROCESS, np.int8)
    labels = widths["iterations"] > 0 and float(settings.drop_fragments) > 0
    image_box = (tuple(float(x) for x in lower), tuple(float(x) for x in upper))
    bounds = (np.ceil(p.min(axis=1)), np.floor(p.max(axis=1)))

    def task_for(index, phase="weather", **extra):
        lo, hi = cube_bounds(index, tile, counts, shape)
        box_lo = np.maximum(lo - halo, 0)
        box_hi = np.minimum(hi + halo, shape)
        # every face a ray through the box meets, however far along the ray: the votes count them all
        sel = voxelise.triangles_near(p, box_lo, box_hi, bounds)
        return TileTask(tuple(index), tuple(int(x) for x in lo), tuple(int(x) for x in hi),
                       tuple(int(x) for x in box_lo), tuple(int(x) for x in box_hi), grid,
                       p[sel], settings, image_box, widths, labels, phase, engine=engine, **extra)

    todo = [tuple(int(i) for i in idx) for idx in np.argwhere(kinds == PROCESS)]
    pool = ThreadPoolExecutor(max_workers=workers) if own else executor
    results = {}
    try:
        window = 2 * workers
        run_all(pool, (task_for(i) for i in todo), results, report, (0.02, 0.85), "tile", len(todo), window)
        dropped = dropped_labels(results, kinds, grid, tile, settings) if labels else {}
        redo = affected_tiles(dropped, kinds, tile, widths["mesh"], counts)
        if redo:
            final = final_voxels(results, kinds, grid, tile, dropped)
            def remesh(index):
                lo, hi = cube_bounds(index, tile, counts, shape)
                f_lo = np.maximum(lo - widths["mesh"], 0)
                f_hi = np.minimum(hi + widths["mesh"], shape)
                return task_for(index, "mesh", final=np.packbits(final(f_lo, f_hi)),
                               final_lo=tuple(int(x) for x in f_lo), final_hi=tuple(int(x) for x in f_hi))

            meshed = {}
            run_all(pool, (remesh(i) for i in redo), meshed, report, (0.85, 0.95), "remeshing tile", len(redo),
                     window)
            for index, r in meshed.items():
                results[index].keys, results[index].vertices, results[index].faces = r.keys, r.vertices, r.faces
                results[index].mineral, results[index].depth = r.mineral, r.depth
                results[index].voxels_after = r.voxels_after
    finally:
        if own:
            pool.shutdown(wait=True, cancel_futures=True)

    stone_tiles = [tuple(int(i) for i in idx) for idx in np.argwhere(kinds == STONE)]
    stone_voxels = sum(cube_voxels(i, tile, counts, shape) for i in stone_tiles)
    before = stone_voxels + sum(r.voxels_before for r in results.values())
    after = stone_voxels + sum(r.voxels_after for r in results.values())
    if after == 0:
        deepest = min((r.sdf_min for r in results.values()), default=0.0)
        reach = max((r.distance_max for r in results.values()), default=0.0)
        if stone_tiles:
            deepest, reach = -3.0, max(reach, float(halo + 1) ** 2)
        raise WeatheringError(worn_away_message(settings, np.array([deepest]), np.array([reach])))
    report(0.95, "welding")
    # the cubes' bits and links served the fragments only; at 4096 across they are gigabytes the weld needs
    for r in results.values():
        r.core, r.fragments = None, {}
    verts, faces, mineral, depth = weld([results[i] for i in sorted(results)])
    if len(faces) == 0:
        raise WeatheringError("nothing is left to mesh: what is left is thinner than a voxel everywhere and "
                              "the smoothing blurs it away; lower the smoothing (or the radius and iterations "
                              "that wore it thin), or raise the resolution")
    colours = mineral_colours(mineral, [m.colour for m in settings.minerals])
    report(1.0, "done")
    stats = {
        "grid_shape": grid.shape,
        "voxel_size": h,
        "voxels_before": int(before),
        "voxels_after": int(after),
        "timings": {"tiles": time.perf_counter() - clock},
        "tiles": {"size": tile, "halo": halo, "count": int(np.prod(counts)), "processed": len(todo),
                  "stone": len(stone_tiles), "remeshed": len(redo),
                  "seconds": float(sum(r.seconds for r in results.values()))},
    }
    engines = [r.engine for r in results.values()]
    if engines:  # the one most tiles ran (automatic may give a narrow last tile the dense one)
        stats["engine"] = max(("band", "dense"), key=engines.count)
        stats["tiles"]["band"] = engines.count("band")
    return WeatheredMesh(verts, faces, mineral, colours, depth, tuple(m.name for m in settings.minerals), stats)


def workers_for(executor) -> int:
    """How many tiles run at once on the executor (this process's threads when there is none)."""
    if executor is None:
        from ...parallel import THREADS
        return THREADS
    return max(1, int(getattr(executor, "_max_workers", 0) or 2))


def run_all(pool, tasks, results, report, span, what, total, window):
    """Run the tile tasks (an iterable, built as they are submitted: at most `window` wait at once, so the
    triangles shipped to the tiles are not all held at once), collect results as they finish, report per
    tile; a Cancelled from the callback cancels what has not started and propagates."""
    tasks = iter(tasks)
    pending = set()
    done = 0
    try:
        while True:
            while len(pending) < window:
                task = next(tasks, None)
                if task is None:
                    break
                pending.add(pool.submit(run_tile, task))
            if not pending:
                break
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                r = future.result()
                results[r.index] = r
                done += 1
                report(span[0] + (span[1] - span[0]) * done / max(1, total), f"{what} {done}/{total}")
    except BaseException:
        for future in pending:
            future.cancel()
        raise
