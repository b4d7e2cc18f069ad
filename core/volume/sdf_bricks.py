"""The voxeliser's sub-voxel distance kept on the 8³ bricks the surface reaches, not on the whole grid.

Away from the surface the distance is the band value, its sign the occupancy's: a brick no crossing reaches
(none within the crossings' reach along an axis) stores nothing and reads ±``far`` from the occupancy. The
bricks the crossings reach hold their float32 values, computed as the whole grid's are, so every voxel reads
the same float32 either way. At 1024 across that is a few hundred MB instead of 4 GiB, and no pass over the
grid's 4 GiB to fill, clamp and sign it.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage

from ..parallel import map_threads
from .bricks import BRICK

#: From this many voxels a job keeps its sub-voxel distance on bricks (where it also meshes in chunks);
#: below it the grid is small and its own array is as quick to read.
ON_BRICKS_FROM = 1 << 24

#: Points a thread interpolates at a time: a run's cube and indices (about 80 B a point) stay small.
INTERPOLATE_RUN = 1 << 18


class BrickSdf:
    """A signed distance read as the array it stands for: ``sdf[box]`` (a tuple of slices, step 1) gives
    that box's float32 values, :meth:`interpolate` what ``scipy.ndimage.map_coordinates(sdf, points.T,
    order=1, mode="nearest")`` gives, bit for bit; ``np.asarray(sdf)`` the whole grid (small grids only).

    table: (bricks along each axis) int32, each brick's row in `store`; store: (K, 8, 8, 8) float32, whose
    last two rows are +far and -far throughout: a brick no crossing reaches has one occupancy throughout (a
    change inside it would be a crossing it holds) and reads one of them. occupancy: the bool grid (read,
    never written), which is exactly sdf < 0."""

    ndim = 3
    dtype = np.dtype(np.float32)

    def __init__(self, table: np.ndarray, store: np.ndarray, occupancy: np.ndarray):
        self.table = table
        self.store = store
        self.occupancy = occupancy
        self.shape = tuple(occupancy.shape)
        self._flat_table = table.reshape(-1)
        self._flat_store = store.reshape(-1)

    @property
    def nbytes(self) -> int:
        return self.table.nbytes + self.store.nbytes

    def min(self, box=None):
        """The smallest value in `box` (a tuple of slices; the whole grid by default), as ``np.min`` of the
        grid's would give it, read a plane of bricks at a time."""
        box = _box(box if box is not None else (), self.shape)
        first, stop = box[0].start, box[0].stop
        if any(b.stop <= b.start for b in box):
            raise ValueError("min of an empty box")
        cuts = sorted({first, stop, *range(first - first % BRICK + BRICK, stop, BRICK)})
        return min(self[(slice(a, b),) + box[1:]].min() for a, b in zip(cuts[:-1], cuts[1:]))

    def __array__(self, dtype=None, copy=None):
        out = self[tuple(slice(0, n) for n in self.shape)]
        return out if dtype is None else out.astype(dtype, copy=False)

    def __getitem__(self, key) -> np.ndarray:
        box = _box(key, self.shape)
        lo = np.array([b.start for b in box])
        hi = np.array([b.stop for b in box])
        if np.any(hi <= lo):
            return np.zeros(tuple(hi - lo), np.float32)
        b_lo = lo // BRICK
        b_hi = (hi - 1) // BRICK + 1
        n = b_hi - b_lo
        rows = self.table[tuple(slice(a, b) for a, b in zip(b_lo, b_hi))]
        # the bricks laid out as the grid, then cut to the box
        values = self.store[rows].transpose(0, 3, 1, 4, 2, 5).reshape(*(n * BRICK))
        return np.ascontiguousarray(values[tuple(slice(a - z * BRICK, b - z * BRICK)
                                                 for a, b, z in zip(lo, hi, b_lo))])

    def interpolate(self, points: np.ndarray) -> np.ndarray:
        """``map_coordinates(grid, points.T, order=1, mode="nearest")`` (float32) at (N, 3) index points,
        in runs of INTERPOLATE_RUN points on every thread (each point's value is its own cube's).

        Each point's 2³ corners are gathered into a cube of its own, and scipy interpolates in the cube
        at the point's place in it: the point less the cube's whole-number corner is exact in float64,
        so scipy's weights and sum are the ones it forms on the grid. Cubes are stacked along a fourth
        axis, read at a whole number (weight 1 on the point's own cube, 0 on the next: the same products,
        and zeros added to the sum)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(p) <= INTERPOLATE_RUN:
            return self._interpolate(p)
        runs = map_threads(lambda lo: self._interpolate(p[lo:lo + INTERPOLATE_RUN]), range(0, len(p), INTERPOLATE_RUN))
        return np.concatenate(runs)

    def _interpolate(self, p: np.ndarray) -> np.ndarray:
        if not len(p):
            return np.zeros(0, np.float32)
        size = np.asarray(self.shape)
        # the corner below the point, kept where a cube of two fits (scipy's 'nearest' clamps the
        # coordinate to the grid, which the cube's own ends then do the same way)
        low = np.clip(np.floor(p), 0, np.maximum(size - 2, 0)).astype(np.int32)
        width = np.minimum(size, 2)
        # per axis and offset d: the corner's brick and its place in the brick (int32: numpy's int32
        # arithmetic runs in vector registers)
        nb = self.table.shape
        brick, place = [], []
        for a in range(3):
            c = [low[:, a] + np.int32(d) for d in range(width[a])]
            brick.append([x >> 3 for x in c])
            place.append([x & 7 for x in c])
        index_type = np.int32 if self._flat_store.size < 2**31 else np.int64
        # the point last: each corner's values are one contiguous row
        cube = np.empty((*width, len(p)), np.float32)
        for d0 in range(width[0]):
            for d1 in range(width[1]):
                b01 = (brick[0][d0] * np.int32(nb[1]) + brick[1][d1]) * np.int32(nb[2])
                o01 = (place[0][d0] * np.int32(BRICK) + place[1][d1]) * np.int32(BRICK)
                for d2 in range(width[2]):
                    row = self._flat_table[b01 + brick[2][d2]].astype(index_type)
                    at = row * index_type(BRICK**3) + (o01 + place[2][d2])
                    np.take(self._flat_store, at, out=cube[d0, d1, d2])
        coords = np.empty((4, len(p)))
        np.subtract(p.T, low.T, out=coords[:3])
        coords[3] = np.arange(len(p))
        return ndimage.map_coordinates(cube, coords, order=1, mode="nearest")


def _box(key, shape) -> tuple:
    if not isinstance(key, tuple):
        key = (key,)
    key = key + (slice(None),) * (len(shape) - len(key))
    box = []
    for k, n in zip(key, shape):
        if not isinstance(k, slice):
            raise TypeError("a BrickSdf is read by boxes: a tuple of slices")
        start, stop, step = k.indices(n)
        if step != 1:
            raise TypeError("a BrickSdf is read by boxes of step 1")
        box.append(slice(start, max(start, stop)))
    return tuple(box)


def sdf_at(sdf, points: np.ndarray) -> np.ndarray:
    """The signed distance (an array or a :class:`BrickSdf`) linearly interpolated at (N, 3) index points,
    clamped to the grid: ``map_coordinates(sdf, points.T, order=1, mode="nearest")``."""
    if isinstance(sdf, BrickSdf):
        return sdf.interpolate(points)
    return ndimage.map_coordinates(sdf, np.asarray(points).T, order=1, mode="nearest")
