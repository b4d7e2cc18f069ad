"""Mesh in, weathered mesh out: the one plain function the Blender operator and the file command call
(``weather_mesh``), and its figures before it runs (``estimate``).

It decides dense or tiled (``plan``) and hands the job to ``dense.weather_dense`` or
``tiled.driver.weather_tiled``; both give the same ``WeatheredMesh``.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from ..errors import WeatheringError
from ..settings import ProgressFn, WeatherSettings, check_settings
from .costs import Estimate, dense_estimate
from .dense import weather_dense
from .plan import estimate_tiled, sparse_plan, use_tiles
from .result import WeatheredMesh
from .tiled.driver import weather_tiled
from .units import face_bounds, voxel_size_for


def estimate(lower, upper, settings: WeatherSettings, *, budget: Optional[int] = None) -> Estimate:
    """Grid size, peak memory and time of a job from the mesh bounds alone, before anything is allocated;
    the tiled figures when the job runs in tiles (``plan.use_tiles`` with this memory budget in bytes,
    default the memory available)."""
    check_settings(settings)
    from ..volume.voxelise import grid_for

    h = voxel_size_for(lower, upper, settings)
    grid = grid_for(lower, upper, h, 0)
    if use_tiles(grid.shape, settings, budget):
        tiled = estimate_tiled(grid, settings, tile_size=int(settings.tile_size), budget=budget)
        return Estimate(grid.shape, h, tiled.peak_bytes, tiled.seconds)
    return dense_estimate(grid, h, settings)


def check_point_mask(point_mask, vertex_count: int) -> Optional[np.ndarray]:
    """The per-vertex mask as float32 in [0, 1] (values outside are clipped: a painted attribute may
    overshoot), or None for "everywhere"; refused when it does not match the vertices or is not finite."""
    if point_mask is None:
        return None
    mask = np.asarray(point_mask)
    if mask.dtype == bool:
        mask = mask.astype(np.float32)
    if mask.shape != (vertex_count,) or not np.issubdtype(mask.dtype, np.number):
        raise WeatheringError(f"the mask needs one number per vertex ({vertex_count}), got an array of shape "
                              f"{mask.shape}")
    mask = mask.astype(np.float32)
    if not np.isfinite(mask).all():
        raise WeatheringError("the mask holds NaN or infinite values; repaint or recompute it")
    return np.clip(mask, 0.0, 1.0)


# The surface voxels the directed operators read the intensity at (weathering._surface_voxel's choice: a
# stone voxel next to the air, the nearest of a cell's corners where the gradient leaves none) lie within
# this squared distance of the air.
_SURFACE_D2 = 4


def directing_intensity(occupancy, distance, grid, vertices, triangles, mask, settings: WeatherSettings):
    """The [0, 1] intensity volume the mask and the exposure give, on the stone's surface voxels (the only
    ones the directed operators read), or None when nothing directs the weathering.

    intensity = mask · (1 − strength + strength · exposure): the painted mask says where, the exposure how
    much. The mask is carried to each surface voxel's centre from the nearest point of the mesh.
    """
    strength = float(settings.exposure_strength)
    if mask is not None and settings.invert_mask:
        mask = 1.0 - mask
    if mask is not None and mask.min() >= 1.0:
        mask = None  # everywhere: the same as no mask, without the surface query
    if mask is None and strength <= 0:
        return None
    surface = np.flatnonzero(occupancy.reshape(-1) & (distance.reshape(-1) <= _SURFACE_D2))
    level = np.ones(surface.size, np.float32)
    if mask is not None and mask.max() <= 0:
        level[:] = 0.0
    elif mask is not None:
        from ..surface.transfer import SurfaceIndex

        # A painted mask varies over many voxels: it is read once per 2×2×2 block of the surface layer (at
        # the block's centre, within √3/2 voxel of each of its voxels), a quarter of the queries.
        half = tuple((n + 1) // 2 for n in occupancy.shape)
        keys, which = np.unique(np.ravel_multi_index([i // 2 for i in np.unravel_index(surface, occupancy.shape)],
                                                     half), return_inverse=True)
        blocks = np.stack(np.unravel_index(keys, half), axis=1)
        centres = np.asarray(grid.origin, np.float64) + (2 * blocks + 0.5) * float(grid.voxel_size)
        found = SurfaceIndex.for_voxels(vertices, triangles, grid.voxel_size).nearest(centres)
        values = np.einsum("vk,vk->v", found.weights, mask[np.asarray(triangles)[found.triangle]])
        level = values.astype(np.float32)[which.reshape(-1)]
    if strength > 0 and level.max() > 0:
        from ..weathering.exposure import directional_exposure

        exposed = directional_exposure(occupancy, settings.exposure_direction).reshape(-1)[surface]
        level *= np.float32(1.0 - strength) + np.float32(strength) * exposed
    intensity = np.zeros(occupancy.shape, np.float32)
    intensity.reshape(-1)[surface] = np.clip(level, 0.0, 1.0)
    return intensity


def weather_mesh(vertices, triangles, settings: WeatherSettings, progress: Optional[ProgressFn] = None, *,
                 point_mask=None, executor=None, memory_budget: Optional[int] = None) -> WeatheredMesh:
    """Voxelise a world-space triangle mesh, weather it, mesh it back with mineral colours and depth.

    In tiles (core.job.tiled) when ``settings.tile_size`` says so, or with 0 when the dense job would not
    fit ``memory_budget`` (bytes; default the memory available): the same result. executor: any
    ``concurrent.futures.Executor`` the tiles run on (default: threads in this process).

    point_mask: (V,) numbers from 0 to 1, one per vertex (a painted vertex group), saying where the stone
    may weather: each surface voxel takes the value at its nearest point of the mesh; None weathers
    everywhere. With ``settings.invert_mask`` it is read as 1 − mask.
    """
    from ..volume.voxelise import grid_for

    check_settings(settings)
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles)
    lower, upper = face_bounds(v, t)
    mask = check_point_mask(point_mask, len(v))
    h = voxel_size_for(lower, upper, settings)
    if use_tiles(grid_for(lower, upper, h, 0).shape, settings, memory_budget, directed=mask is not None):
        return weather_tiled(v, t, settings, progress, executor=executor, tile_size=int(settings.tile_size),
                             budget=memory_budget)
    # Automatic, and the dense job fits: still tiles where the stone fills little of its grid.
    plan = sparse_plan(v, t, h, settings) if mask is None and not int(settings.tile_size) else None
    if plan is not None:
        return weather_tiled(v, t, settings, progress, executor=executor, budget=memory_budget, plan=plan)

    def directing(occupancy, distance, grid):
        return directing_intensity(occupancy, distance, grid, v, t, mask, settings)

    return weather_dense(v, t, settings, progress, bounds=(lower, upper), voxel_size=h, directing=directing)
