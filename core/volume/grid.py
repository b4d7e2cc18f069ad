"""Where a voxel volume sits in the world.

Every volume in core is a 3-D array plus a :class:`Grid`. The origin is snapped to a multiple of the
voxel size, so two objects voxelised with the same voxel size share one world lattice: the material
field and the random perturbation (both keyed on the global lattice index) agree where they meet.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import WeatheringError


@dataclass(frozen=True)
class Grid:
    """origin: world position of the centre of voxel (0, 0, 0); voxel i sits at origin + i * voxel_size."""

    origin: tuple[float, float, float]
    voxel_size: float
    shape: tuple[int, int, int]

    def __post_init__(self):
        if not (np.isfinite(self.voxel_size) and self.voxel_size > 0):
            raise WeatheringError(f"voxel size must be a positive number, got {self.voxel_size!r}")
        if len(self.shape) != 3 or min(self.shape) < 1:
            raise WeatheringError(f"a grid needs three positive dimensions, got {self.shape!r}")

    @classmethod
    def around(cls, lower, upper, voxel_size: float, padding: int) -> "Grid":
        """The snapped grid covering the box [lower, upper] with `padding` voxels to spare on every side."""
        lower = np.asarray(lower, dtype=np.float64)
        upper = np.asarray(upper, dtype=np.float64)
        first = np.floor(lower / voxel_size).astype(np.int64) - padding
        last = np.ceil(upper / voxel_size).astype(np.int64) + padding
        shape = tuple(int(n) for n in (last - first + 1))
        return cls(tuple(float(v) for v in first * voxel_size), float(voxel_size), shape)

    @property
    def lattice_origin(self) -> np.ndarray:
        """Global lattice index of voxel (0, 0, 0): the key for world-coherent randomness."""
        return np.rint(np.asarray(self.origin) / self.voxel_size).astype(np.int64)

    @property
    def voxel_count(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))

    def voxel_index(self, points) -> np.ndarray:
        """Fractional voxel indices of world points, shape (..., 3)."""
        return (np.asarray(points, dtype=np.float64) - np.asarray(self.origin)) / self.voxel_size

    def crop(self, lower, upper) -> "Grid":
        """The sub-grid of voxels lower <= index < upper (index triples)."""
        lower = np.asarray(lower, dtype=np.int64)
        upper = np.asarray(upper, dtype=np.int64)
        origin = np.asarray(self.origin) + lower * self.voxel_size
        return Grid(tuple(float(v) for v in origin), self.voxel_size, tuple(int(n) for n in upper - lower))

    def slab_points(self, start: int, stop: int) -> np.ndarray:
        """World coordinates of every voxel centre in slices start:stop along axis 0, shape (n, ny, nz, 3)."""
        i = np.arange(start, stop, dtype=np.float64)
        j = np.arange(self.shape[1], dtype=np.float64)
        k = np.arange(self.shape[2], dtype=np.float64)
        o = self.origin
        h = self.voxel_size
        pts = np.empty((stop - start, self.shape[1], self.shape[2], 3), dtype=np.float64)
        pts[..., 0] = (o[0] + i * h)[:, None, None]
        pts[..., 1] = (o[1] + j * h)[None, :, None]
        pts[..., 2] = (o[2] + k * h)[None, None, :]
        return pts


def point_bounds(points: np.ndarray):
    """(lower, upper) corners of (N, 3) points, column by column: numpy reduces a column ~8x faster than
    it reduces along axis 0 of a three-wide array."""
    return (np.array([points[:, a].min() for a in range(3)]), np.array([points[:, a].max() for a in range(3)]))
