"""The one memory and time model of a job, dense or in tiles: its figures from the grid alone, before
anything is allocated.

Memory: a dense job's peak is about ``BYTES_PER_VOXEL`` per voxel of its grid plus ``FIXED_BYTES`` (on the band
engine ``BAND_BYTES_PER_VOXEL`` and ``BAND_BYTES_PER_AREA`` of its box's surface); a tile's
working set is the same per voxel of its grown box (the cap of ``voxelise.MAX_VOXELS`` applies per tile), and
a tiled job adds the bits of the processed cubes and the mesh pieces while tiles run, then the weld of the
output mesh, both sized from the bounding box's area.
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
# The band engine's job (issue 21; ``plan.weathering_engine``) holds whole-grid arrays (the occupancy, the
# band distance as uint8, the result) and, for its passes, stacks of the bricks near the surface; from 2^24
# voxels its sub-voxel distance is kept on the bricks its crossings reach (``volume.sdf_bricks``), its
# fragments labelled and its mesh marched on the bricks the surface crosses (``volume.pieces``,
# ``meshing.CHUNKED_FROM``): bytes per voxel of the grid plus bytes per voxel² of its box's surface (the
# surface taken as the box's, as for a tiled job's mesh). Measured with VmHWM less the RSS at the start
# (imports warmed up; MALLOC_MMAP_THRESHOLD_=131072) on the compact stone (bench_band, one iteration, r 6) at
# 200, 256, 384, 512, 768 and 1024 across (0.26, 0.36, 0.78, 1.32, 2.54, 4.77 GiB, repo fb92a3b; at 8db0ef4,
# with the distance on the grid, 0.26, 0.45, 0.97, 1.54, 4.24, 9.03): fitted from 256 on by 0.25 B/voxel +
# 767 B/voxel², the memory now following the surface; 2 and 900 keep 1.11 (200, below 2^24 voxels, whose
# distance is a grid) to 1.51 (768 and 1024) of the measured peaks, and never more than the dense engine's
# figure. Accessibility, wetness and the aging sequence add whole-grid arrays of their own (accessibility
# 24.3 B/voxel at 512, three kept steps 19.4): those jobs keep the dense figure.
BAND_BYTES_PER_VOXEL = 2
BAND_BYTES_PER_AREA = 900
# Its time: a part that follows the grid (voxelise, the sub-voxel distance, the bricks' classification) and
# one that follows the surface, per iteration (taken as the grid box's area, voxels²); fitted to the same
# stone (about 7 s at 512, 28-38 s at 1024 on bpy 5.3 and 5.0's Pythons).
BAND_SECONDS_PER_VOXEL = 1.25e-8
BAND_SECONDS_PER_AREA_ITERATION = 3.5e-6
#: Output mesh of a tiled job: lattice-edge vertices per voxel² of the bounding box's surface (1 on a box's
#: own faces, a sphere about 0.65, the compact stone 0.78, a sculpted stone with hollows more), the bytes per
#: vertex of the tiles' pieces held until the weld (keys, positions, faces, mineral, depth: 64), and the bytes
#: per vertex the weld adds to a process that still holds the tiles' working sets (their memory is not handed
#: back): the pieces as the weld consumes them, its sort, the result with colours. Measured on the compact
#: stone (bench_big, the cubes' bits still held then): 2048 across 5.47 GiB at its peak (19.0 M vertices),
#: 4096 across 16.87 GiB (75.9 M): 152 and 199 B a vertex over the two tiles' working sets.
VERTICES_PER_AREA = 1.0
PIECE_BYTES_PER_VERTEX = 64
BYTES_PER_VERTEX = 200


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


def dense_estimate(grid: Grid, voxel_size: float, settings: WeatherSettings, engine: str = "dense") -> Estimate:
    """The dense job's peak memory and time on its grid, its weathering on `engine` ('dense' or 'band',
    ``plan.weathering_engine``'s choice)."""
    n = grid.voxel_count
    if engine == "band":
        seconds = n * BAND_SECONDS_PER_VOXEL + box_area(grid.shape) * BAND_SECONDS_PER_AREA_ITERATION * int(
            settings.iterations)
    else:
        if settings.mode == "morphological":
            work = SECONDS_PER_VOXEL_ITERATION * (int(settings.iterations) if settings.radius > 0 else 0)
        else:
            work = SECONDS_PER_VOXEL_STEP * int(settings.steps)
        seconds = n * (SECONDS_PER_VOXEL + work)
    # Each kept step holds its stone as bits until it is meshed.
    kept = n * (int(settings.iterations) - 1) // 8 if settings.keep_steps else 0
    return Estimate(grid.shape, voxel_size, int(job_bytes(grid.shape, settings, engine) + kept), float(seconds))


def job_bytes(grid_shape, settings: WeatherSettings, engine: str = "dense") -> int:
    """Peak bytes of the dense job on a grid of this shape, its weathering on `engine` (without the aging
    sequence's kept bits): the band's figure where nothing adds whole-grid arrays of its own."""
    n = int(np.prod(grid_shape, dtype=np.int64))
    dense = n * BYTES_PER_VOXEL + FIXED_BYTES
    if engine == "band" and not (settings.accessibility or settings.wetness or settings.keep_steps):
        return min(dense, n * BAND_BYTES_PER_VOXEL + int(box_area(grid_shape) * BAND_BYTES_PER_AREA) + FIXED_BYTES)
    return dense


def box_area(grid_shape) -> float:
    """The surface of a grid's box, voxels²."""
    x, y, z = (float(n) for n in grid_shape)
    return 2.0 * (x * y + y * z + x * z)


def dense_fits(grid_shape, budget: int, settings: WeatherSettings, engine: str = "dense") -> bool:
    """Whether the dense job on a grid of this shape stays within the voxel cap and the budget (bytes)."""
    from ..volume.voxelise import MAX_VOXELS

    return int(np.prod(grid_shape, dtype=np.int64)) <= MAX_VOXELS and job_bytes(grid_shape, settings, engine) <= budget


def tile_bytes(tile: int, halo: int) -> int:
    """Peak bytes of one tile's working set: its cube of ``tile`` voxels grown by the halo."""
    return int((tile + 2 * halo) ** 3 * BYTES_PER_VOXEL)


def tiled_figures(grid_shape, widths: dict, tile: int, counts, workers: int, *, band: bool = False) -> TiledEstimate:
    """The tiled job's figures for one tile size (``counts``: the tiles along each axis; ``widths``: the
    halo and the iterations, ``plan.halo_widths``). Unknown before voxelising: which tiles the surface
    crosses; taken as those along the bounding box's surface (its area over a tile's face, doubled for
    curvature), the rest as skipped."""
    halo = widths["halo"]
    counts = tuple(int(n) for n in counts)
    area = box_area(grid_shape)
    vertices = int(area * VERTICES_PER_AREA)
    mesh = vertices * BYTES_PER_VERTEX
    total_tiles = int(np.prod(counts))
    surface_tiles = min(total_tiles, int(math.ceil(2.0 * area / (tile * tile))) + 1)
    per_tile = tile_bytes(tile, halo)
    bits = surface_tiles * tile ** 3 // 8
    # The tiles' working sets, and then the larger of what they leave while they run (the cubes' bits, the
    # pieces so far) and the weld (the bits dropped before it).
    peak = FIXED_BYTES + min(workers, surface_tiles) * per_tile + max(bits + vertices * PIECE_BYTES_PER_VERTEX, mesh)
    work = widths["iterations"]
    box = tile + 2 * halo
    if band:
        # a band tile on its box as a band job on its grid, one core each, `workers` at a time (bench_big: a
        # 312³ box 2.5 tile-seconds at 2048 and 4096 across, the model 2.4)
        seconds = surface_tiles * (box ** 3 * BAND_SECONDS_PER_VOXEL + box_area((box,) * 3)
                                   * BAND_SECONDS_PER_AREA_ITERATION * work) / max(1, min(workers, surface_tiles))
    else:
        # the tiles share the cores as the dense job's arrays do
        seconds = surface_tiles * box ** 3 * (SECONDS_PER_VOXEL + SECONDS_PER_VOXEL_ITERATION * work)
    # a fifth more for the per-tile work
    return TiledEstimate(tile, halo, counts, per_tile, vertices, int(mesh), int(peak), float(seconds * 1.2))
