"""Where a grid's voxel centres lie in world space as the material fields read them (the same coordinates
for the same world voxel in every grid that holds it), and the checks of the world-space inputs a field
takes: points, three-number vectors, seeds."""
from __future__ import annotations

import numbers

import numpy as np

from ..errors import WeatheringError
from ..volume.grid import Grid


def vector3(name: str, value) -> np.ndarray:
    """`value` as three finite float64 numbers, or a WeatheringError naming `name`."""
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise WeatheringError(f"{name} must be three numbers, got {value!r}") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise WeatheringError(f"{name} must be three finite numbers, got {value!r}")
    return v


def check_seed(seed) -> int:
    """The seed as an int, refused unless a whole number (not a bool, not a float)."""
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise WeatheringError(f"seed must be a whole number, got {seed!r}")
    return int(seed)


def check_points(points) -> np.ndarray:
    """World points as a float64 array (..., 3), refused otherwise."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim < 1 or p.shape[-1] != 3:
        raise WeatheringError(f"points must have shape (..., 3), got {p.shape}")
    return p


def axes(grid: Grid, start: int, stop: int):
    """World coordinates of voxel centres along each axis for slices start:stop (float64).

    On a snapped grid they are (global lattice index) * voxel_size, identical for the same world voxel in
    every grid; otherwise origin + index * voxel_size, as Grid.slab_points."""
    ranges = [np.arange(start, stop), np.arange(grid.shape[1]), np.arange(grid.shape[2])]
    return tuple(coordinates(grid, a, ranges[a]) for a in range(3))


def coordinates(grid: Grid, axis: int, index) -> np.ndarray:
    """World coordinate along `axis` of the voxel centres at `index` (see :func:`axes`)."""
    h = float(grid.voxel_size)
    o = np.asarray(grid.origin, dtype=np.float64)
    lat = np.rint(o / h)
    i = np.asarray(index).astype(np.float64)
    if np.allclose(lat * h, o, rtol=0.0, atol=1e-9 * max(h, 1.0)):
        return (lat[axis] + i) * h
    return o[axis] + i * h


def index_points(grid: Grid, where) -> np.ndarray:
    """(N, 3) world centres of the voxels at index arrays ``where``, with :func:`axes`' coordinates."""
    return np.stack([coordinates(grid, a, where[a]) for a in range(3)], axis=-1)
