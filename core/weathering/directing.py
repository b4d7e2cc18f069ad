"""What directs the weathering: a painted per-vertex mask and the exposure, as a [0, 1] intensity volume, and
where on the surface each voxel reads it (the plain opening, the masked opening and tafoni read it alike)."""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Optional

import numpy as np

from ..errors import WeatheringError


def check_intensity(intensity, shape):
    """(the intensity as an array, its smallest and largest value), refused unless numbers in [0, 1] of `shape`."""
    v = np.asarray(intensity)
    if v.shape != shape:
        raise WeatheringError(f"the intensity volume's shape {v.shape} differs from the shape volume's {shape}; "
                              "give one value from 0 to 1 per voxel")
    if v.dtype == bool:
        v = v.view(np.uint8)
    if not (np.issubdtype(v.dtype, np.floating) or np.issubdtype(v.dtype, np.integer)):
        raise WeatheringError(f"the intensity volume must hold numbers from 0 to 1, got dtype {v.dtype}")
    if v.size == 0:
        return v, 1.0, 1.0
    lo, hi = v.min(), v.max()  # NaN propagates through both
    if not (lo >= 0 and hi <= 1):
        bad = "NaN" if np.isnan(lo) or np.isnan(hi) else f"values from {float(lo):g} to {float(hi):g}"
        raise WeatheringError(f"the intensity volume holds {bad}; every voxel needs a value from 0 "
                              "(untouched) to 1 (fully weathered)")
    return v, float(lo), float(hi)


def surface_voxel(d2a, where, d_air):
    """Index of the stone voxel one short of each voxel's nearest air voxel, along the gradient of d_A; the
    voxel itself where that gradient vanishes. Within d_A(x) + ¾ of x (d_A − 1 along the gradient, then
    at most √3 to a corner of that voxel cell, clipped to the box, which only brings it nearer). d2a is
    C-contiguous, read through flat indices (several times faster than index tuples); it is > 0 exactly
    on the stone."""
    top = [n - 1 for n in d2a.shape]
    stride = (d2a.shape[1] * d2a.shape[2], d2a.shape[2], 1)
    flat_d = d2a.reshape(-1)
    pos = [w.astype(np.int64) for w in where]
    here = pos[0] * stride[0] + pos[1] * stride[1] + pos[2]
    grad = []
    for axis in range(3):
        # beyond the box is air, at distance 0
        d_up = np.where(pos[axis] < top[axis], np.sqrt(flat_d.take(np.minimum(here + stride[axis], flat_d.size - 1))), 0)
        d_down = np.where(pos[axis] > 0, np.sqrt(flat_d.take(np.maximum(here - stride[axis], 0))), 0)
        grad.append((d_up - d_down) * np.float32(0.5))
    norm = np.sqrt(grad[0] * grad[0] + grad[1] * grad[1] + grad[2] * grad[2])
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(norm > 1e-6, np.maximum(d_air - 1, 0) / norm, 0).astype(np.float32)
    point = [p - g * scale for p, g in zip(pos, grad)]
    # The voxel at that point, if it is stone next to the air; elsewhere, of the eight voxels around the
    # point the stone one nearest the air (ties: nearest the point), so a voxel on the ridge of an edge,
    # where the gradient runs along the bisector, still reads the face rather than a voxel under it.
    near = [np.clip(np.rint(p).astype(np.int64), 0, t) for p, t in zip(point, top)]
    target = near[0] * stride[0] + near[1] * stride[1] + near[2]
    todo = np.flatnonzero(flat_d.take(target) != 1)
    if todo.size:
        point = [p[todo] for p in point]
        base = [np.floor(p).astype(np.int64) for p in point]
        choice = here[todo]
        best = np.full(todo.shape, np.inf, np.float32)
        for corner in np.ndindex(2, 2, 2):
            c = [np.clip(b + o, 0, t) for b, o, t in zip(base, corner, top)]
            index = c[0] * stride[0] + c[1] * stride[1] + c[2]
            off = [ci - p for ci, p in zip(c, point)]
            d2 = flat_d.take(index)
            key = np.where(d2 > 0, d2 + np.float32(0.25) * (off[0] * off[0] + off[1] * off[1] + off[2] * off[2]),
                           np.float32(np.inf))
            better = key < best
            choice[better] = index[better]
            best = np.minimum(best, key)
        target[todo] = choice
    return np.unravel_index(target, d2a.shape)


def check_point_mask(point_mask, vertex_count: int, invert: bool = False) -> Optional[np.ndarray]:
    """The per-vertex mask as float32 in [0, 1] (values outside are clipped: a painted attribute may
    overshoot), or None for "everywhere"; refused when it does not match the vertices or is not finite,
    and when it would weather nothing (0 everywhere, or 1 everywhere with `invert`)."""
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
    mask = np.clip(mask, 0.0, 1.0)
    # A mask that spares every vertex is a group created and never painted (or painted over), not a
    # request: the job would run and return the stone as it was.
    if not ((1.0 - mask) if invert else mask).any():
        raise WeatheringError(
            "the mask is 1 on every vertex and Invert Mask is on, so nothing would weather; turn Invert Mask "
            "off, or paint weight 0 where the stone should wear" if invert else
            "the mask is 0 on every vertex, so nothing would weather; paint weights above 0 where the stone "
            "should wear (Weight Paint), or clear Mask")
    return mask


# The surface voxels the directed operators read the intensity at (surface_voxel's choice: a
# stone voxel next to the air, the nearest of a cell's corners where the gradient leaves none) lie within
# this squared distance of the air.
_SURFACE_D2 = 4


def directing_intensity(occupancy, distance, grid, vertices, triangles, mask, settings):
    """The [0, 1] intensity volume the mask and the exposure give, on the stone's surface voxels (the only
    ones the directed operators read), or None when nothing directs the weathering. settings: the job's
    ``core.settings.WeatherSettings`` (its exposure and mask options; not imported: the settings' checks
    import the weathering).

    intensity = mask · (1 − strength + strength · exposure) · (1 − runoff + runoff · wetness): the painted
    mask says where, the exposure how much, the runoff how much more where the water runs (core.weathering.runoff:
    the exposure's rain accumulated downhill). The mask is carried to each surface voxel's centre from the nearest point of the mesh.
    """
    strength = float(settings.exposure_strength)
    runoff = float(settings.runoff)
    if mask is not None and settings.invert_mask:
        mask = 1.0 - mask
    if mask is not None and mask.min() >= 1.0:
        mask = None  # everywhere: the same as no mask, without the surface query
    if mask is None and strength <= 0 and runoff <= 0:
        return None
    surface = np.flatnonzero(occupancy.reshape(-1) & (distance.reshape(-1) <= _SURFACE_D2))
    level = np.ones(surface.size, np.float32)
    if mask is not None and mask.max() <= 0:
        level[:] = 0.0
    elif mask is not None:
        from ..surface.nearest import SurfaceIndex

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
    exposure = None
    # A pass may have worn the stone away (no surface left): the job then says so, as without runoff.
    anywhere = bool(level.size) and level.max() > 0
    if (strength > 0 or runoff > 0) and anywhere:
        from .exposure import directional_exposure

        if runoff > 0:
            # The water's routes need only the stone: they are made while the exposure (the rain) is.
            with ThreadPoolExecutor(1) as pool:
                rain = pool.submit(directional_exposure, occupancy, settings.exposure_direction)
                flow = _runoff_flow(occupancy, distance, rain.result)
            exposure = rain.result()
        else:
            exposure = directional_exposure(occupancy, settings.exposure_direction)
    if strength > 0 and anywhere:
        level *= np.float32(1.0 - strength) + np.float32(strength) * exposure.reshape(-1)[surface]
    if runoff > 0 and anywhere and level.max() > 0:
        from .runoff import runoff_factor, runoff_wetness

        # the rain is the exposure, then runs; the weathering grows with the water each voxel carries
        # the water runs on the voxels a face from the air, all among these: their wetness is the volume's
        wet = runoff_wetness(flow.reshape(-1)[surface])
        level *= runoff_factor(wet, runoff)
    intensity = np.zeros(occupancy.shape, np.float32)
    intensity.reshape(-1)[surface] = np.clip(level, 0.0, 1.0)
    return intensity


def _runoff_flow(occupancy, distance, rain):
    """The flow the runoff reads: `rain` (a callable giving the exposure) run down the stone and spread over
    the width running water wears."""
    from .runoff import RILL_SPREAD, surface_flow

    return surface_flow(occupancy, rain=rain, distance=distance, spread=RILL_SPREAD)
