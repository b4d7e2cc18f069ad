"""Mesh in, weathered mesh out: the one plain function the Blender operator and the file command call
(``weather_mesh``), and its figures before it runs (``estimate``).

It decides dense or tiled (``plan``) and hands the job to ``dense.weather_dense`` or
``tiled.driver.weather_tiled``; both give the same ``WeatheredMesh``.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from ..settings import ProgressFn, WeatherSettings, check_settings
from ..weathering.directing import check_point_mask
from .costs import Estimate, dense_estimate
from .dense import weather_dense
from .plan import sparse_plan, tiled_plan, weathering_engine
from .result import WeatheredMesh
from .tiled.driver import weather_tiled
from .units import face_bounds, voxel_size_for


def estimate(lower, upper, settings: WeatherSettings, *, budget: Optional[int] = None,
             directed: bool = False) -> Estimate:
    """Grid size, peak memory and time of a job from the mesh bounds alone, before anything is allocated:
    of the plan ``weather_mesh`` runs with this memory budget in bytes (default the memory available), the
    tiled figures when it runs in tiles (``plan.tiled_plan``). directed: a painted mask is given (it runs
    dense)."""
    check_settings(settings)
    from ..volume.voxelise import grid_for

    h = voxel_size_for(lower, upper, settings)
    grid = grid_for(lower, upper, h, 0)
    dense = dense_estimate(grid, h, settings, weathering_engine(grid.shape, settings, directed=directed))
    tiled = tiled_plan(grid, settings, budget, directed=directed, dense=dense)
    return dense if tiled is None else Estimate(grid.shape, h, tiled.peak_bytes, tiled.seconds)


def weather_mesh(vertices, triangles, settings: WeatherSettings, progress: Optional[ProgressFn] = None, *,
                 point_mask=None, executor=None, memory_budget: Optional[int] = None,
                 engine: Optional[str] = None) -> WeatheredMesh:
    """Voxelise a world-space triangle mesh, weather it, mesh it back with mineral colours and depth.

    In tiles (core.job.tiled) when ``settings.tile_size`` says so, or with 0 when the dense job would not
    fit ``memory_budget`` (bytes; default the memory available) and the tiles need less (``plan.tiled_plan``,
    which ``estimate`` reports): the same result. executor: any
    ``concurrent.futures.Executor`` the tiles run on (default: threads in this process).

    point_mask: (V,) numbers from 0 to 1, one per vertex (a painted vertex group), saying where the stone
    may weather: each surface voxel takes the value at its nearest point of the mesh; None weathers
    everywhere. With ``settings.invert_mask`` it is read as 1 − mask.

    engine: the weathering engine of a dense job, 'dense' (the reference), 'band' (issue 21's narrow band:
    the same result) or None, automatic (``plan.weathering_engine``), in tiles each tile's on its grown box.
    """
    from ..volume.voxelise import grid_for

    check_settings(settings)
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles)
    lower, upper = face_bounds(v, t)
    mask = check_point_mask(point_mask, len(v), settings.invert_mask)
    h = voxel_size_for(lower, upper, settings)
    if tiled_plan(grid_for(lower, upper, h, 0), settings, memory_budget, directed=mask is not None) is not None:
        return weather_tiled(v, t, settings, progress, executor=executor, tile_size=int(settings.tile_size),
                             budget=memory_budget, engine=engine)
    # Automatic, and dense (it fits, or tiles would need more): still tiles where the stone fills little of
    # its grid.
    plan = sparse_plan(v, t, h, settings) if mask is None and not int(settings.tile_size) else None
    if plan is not None:
        return weather_tiled(v, t, settings, progress, executor=executor, budget=memory_budget, plan=plan,
                             engine=engine)
    return weather_dense(v, t, settings, progress, bounds=(lower, upper), voxel_size=h, point_mask=mask,
                         engine=engine)
