"""A volume's 8³ bricks: the unit the narrow-band engine and the labelling of big volumes work on.

Whole bricks are read and written through a strided view of the volume's own memory (one index per brick,
not one per voxel); per-brick reductions fold each run of 8 voxels axis by axis.
"""
from __future__ import annotations

import numpy as np

from ..parallel import THREADS, map_threads

#: The brick edge (voxels): OpenVDB's leaf size; small enough that bricks hug a surface.
BRICK = 8


def brick_runs(a: np.ndarray, axis: int, op, run: int = BRICK) -> np.ndarray:
    """op-reduction of each run of `run` voxels along `axis` (the last run may be shorter): strided ufunc
    calls, many times faster than ``op.reduceat``."""
    def every(k):
        return a[(slice(None),) * axis + (slice(k, None, run),)]

    out = every(0).copy()
    for k in range(1, run):
        part = every(k)
        sub = (slice(None),) * axis + (slice(0, part.shape[axis]),)
        out[sub] = op(out[sub], part)
    return out


def brick_reduce(a: np.ndarray, op) -> np.ndarray:
    """op-reduction of each brick (the last along an axis may be cut by the grid's edge): one value a brick.
    A bool volume's any (op np.logical_or) or all (np.logical_and) reads its last axis eight voxels to a
    64-bit word where its rows are whole words: a pass over the volume instead of eight. A big volume is
    reduced in slabs of whole bricks along its first axis, on every thread."""
    n = len(a) if a.ndim else 0
    if a.size >= _SLABS_FROM and n > BRICK and THREADS > 1:
        rows = slab_rows(n)
        return np.concatenate(map_threads(lambda lo: _brick_reduce(a[lo:lo + rows], op), range(0, n, rows)))
    return _brick_reduce(a, op)


def slab_rows(n: int) -> int:
    """Rows of a slab of whole bricks along a first axis n long, about four slabs a thread."""
    return BRICK * max(1, -(-(-(-n // BRICK)) // (4 * THREADS)))


#: From this many voxels brick_reduce works in slabs on every thread.
_SLABS_FROM = 1 << 22


def _brick_reduce(a: np.ndarray, op) -> np.ndarray:
    axes = (0, 1, 2)
    if (a.dtype == bool and op in (np.logical_or, np.logical_and) and a.flags.c_contiguous and a.size
            and a.shape[-1] % BRICK == 0):
        words = a.view(np.uint64)
        a = words != 0 if op is np.logical_or else words == _EVERY_BYTE_ONE
        axes = (0, 1)
    for axis in axes:
        a = brick_runs(a, axis, op)
    return a


#: Eight True bools read as one 64-bit word (the same in either byte order).
_EVERY_BYTE_ONE = np.uint64(0x0101010101010101)


def brick_view(volume: np.ndarray) -> np.ndarray:
    """The volume's whole bricks as a (bricks along each axis, 8, 8, 8) view of its own memory: a brick's
    voxels are then read or written by one index per brick, not one per voxel."""
    n = [size // BRICK for size in volume.shape]
    s = volume.strides
    return np.lib.stride_tricks.as_strided(volume, shape=(*n, BRICK, BRICK, BRICK),
                                           strides=(s[0] * BRICK, s[1] * BRICK, s[2] * BRICK, *s),
                                           writeable=volume.flags.writeable)


def whole_bricks(shape) -> np.ndarray:
    """(bricks along each axis, ceil) bool: which bricks lie wholly inside a grid of `shape`."""
    n = [-(-int(size) // BRICK) for size in shape]
    whole = np.ones(n, bool)
    for axis, size in enumerate(shape):
        if int(size) % BRICK:
            whole[(slice(None),) * axis + (-1,)] = False
    return whole
