"""The one memory and time model of a job, dense or in tiles: its figures from the grid alone, before
anything is allocated.

Memory: a dense job's peak is about ``BYTES_PER_VOXEL`` per voxel of its grid plus ``FIXED_BYTES``; a tile's
working set is the same per voxel of its grown box (the cap of ``voxelise.MAX_VOXELS`` applies per tile), and
a tiled job adds the bits of the processed cubes and the output mesh, sized from the bounding box's area.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..settings import WeatherSettings
from ..volume.grid import Grid

# Peak memory of a job: bytes per voxel of the grid (occupancy, sub-voxel distance, the distance transform,
# the weathering working set, the meshing field) plus a fixed part. Measured with VmHWM on Suzanne from 127
# to 407 voxels along its length, 1 and 3 iterations: 26-32 B/voxel; 48 keeps the refusal on the safe side.
# A tile's grown box costs the same per voxel.
BYTES_PER_VOXEL = 48
FIXED_BYTES = 64 * 2**20
# Seconds per voxel on the reference 2-core machine: voxelise, meshing and the first distance transform
# once, then per iteration (the remeshed Suzanne of bench_operator: 1.2 s for 8 M voxels and one
# iteration, 5.0 s for 30 M and three, 4.5 s for 62 M and one, 12.3 s for 62 M and three).
SECONDS_PER_VOXEL = 6e-8
SECONDS_PER_VOXEL_ITERATION = 6e-8
# A spheroidal or cavernous step is one FFT convolution of the stone's box (bench_tafoni: 30 steps on
# 128³ in 0.6-0.9 s).
SECONDS_PER_VOXEL_STEP = 2e-8
#: Output mesh of a tiled job: lattice-edge vertices per voxel² of the bounding box's surface (a sphere
#: makes about 0.65, a sculpted stone with hollows more) and bytes per vertex while it is welded
#: (positions, normals, attributes, keys, faces, and the copies the weld makes).
VERTICES_PER_AREA = 1.0
BYTES_PER_VERTEX = 240


@dataclass(frozen=True)
class Estimate:
    """A job's grid, voxel size (world units), peak memory (bytes) and time (seconds), dense or tiled."""

    grid_shape: tuple[int, int, int]
    voxel_size: float
    peak_bytes: int
    seconds: float


@dataclass(frozen=True)
class TiledEstimate:
    """The figures of a job in tiles: the tile edge and halo (voxels), the tiles along each axis, one
    tile's working set, the output mesh's size, and the whole job's peak memory and time."""

    tile_size: int
    halo: int
    tiles: tuple[int, int, int]
    tile_bytes: int
    mesh_vertices: int
    mesh_bytes: int
    peak_bytes: int
    seconds: float


def dense_estimate(grid: Grid, voxel_size: float, settings: WeatherSettings) -> Estimate:
    """The dense job's peak memory and time on its grid."""
    n = grid.voxel_count
    if settings.mode == "morphological":
        work = SECONDS_PER_VOXEL_ITERATION * (int(settings.iterations) if settings.radius > 0 else 0)
    else:
        work = SECONDS_PER_VOXEL_STEP * int(settings.steps)
    seconds = n * (SECONDS_PER_VOXEL + work)
    # Each kept step holds its stone as bits until it is meshed.
    kept = n * (int(settings.iterations) - 1) // 8 if settings.keep_steps else 0
    return Estimate(grid.shape, voxel_size, int(n * BYTES_PER_VOXEL + FIXED_BYTES + kept), float(seconds))


def dense_fits(grid_shape, budget: int) -> bool:
    """Whether the dense job on a grid of this shape stays within the voxel cap and the budget (bytes)."""
    from ..volume.voxelise import MAX_VOXELS

    n = int(np.prod(grid_shape, dtype=np.int64))
    return n <= MAX_VOXELS and n * BYTES_PER_VOXEL + FIXED_BYTES <= budget


def tile_bytes(tile: int, halo: int) -> int:
    """Peak bytes of one tile's working set: its cube of ``tile`` voxels grown by the halo."""
    return int((tile + 2 * halo) ** 3 * BYTES_PER_VOXEL)


def tiled_figures(grid_shape, widths: dict, tile: int, counts, workers: int) -> TiledEstimate:
    """The tiled job's figures for one tile size (``counts``: the tiles along each axis; ``widths``: the
    halo and the iterations, ``plan.halo_widths``). Unknown before voxelising: which tiles the surface
    crosses; taken as those along the bounding box's surface (its area over a tile's face, doubled for
    curvature), the rest as skipped."""
    halo = widths["halo"]
    counts = tuple(int(n) for n in counts)
    shape = np.array(grid_shape, dtype=np.float64)
    area = 2.0 * (shape[0] * shape[1] + shape[1] * shape[2] + shape[0] * shape[2])
    vertices = int(area * VERTICES_PER_AREA)
    mesh = vertices * BYTES_PER_VERTEX
    total_tiles = int(np.prod(counts))
    surface_tiles = min(total_tiles, int(math.ceil(2.0 * area / (tile * tile))) + 1)
    per_tile = tile_bytes(tile, halo)
    bits = surface_tiles * tile ** 3 // 8
    peak = FIXED_BYTES + min(workers, surface_tiles) * per_tile + mesh + bits
    work = widths["iterations"]
    seconds = surface_tiles * (tile + 2 * halo) ** 3 * (SECONDS_PER_VOXEL + SECONDS_PER_VOXEL_ITERATION * work)
    # the tiles share the cores as the dense job's arrays do; a fifth more for the per-tile work
    return TiledEstimate(tile, halo, counts, per_tile, vertices, int(mesh), int(peak), float(seconds * 1.2))
