"""One tile: voxelise its grown box, weather it (or take the final voxels given), mesh its cube's cells.

A tile is a ``TileTask`` of plain, picklable data (the triangles near its box, its box, the settings), run by
the module-level ``run_tile``, so any ``concurrent.futures.Executor`` runs it, threads, processes or a Dask
cluster's workers alike.
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ...settings import WeatherSettings, bedding_normal
from ...volume.grid import Grid
from ..units import core_minerals, correlation_voxels
from .fragments import fragment_links


@dataclass
class TileTask:
    """Everything one tile needs, as plain data. ``final`` (phase 'mesh'): the job's final voxels on the
    box ``final_lo``..``final_hi`` as bits (np.packbits), for a tile meshed again after fragments fell."""

    index: tuple
    lo: tuple
    hi: tuple
    box_lo: tuple
    box_hi: tuple
    grid: Grid
    triangles: np.ndarray  # index-space triangles near the box (voxelise.index_triangles)
    settings: WeatherSettings
    image_box: tuple
    widths: dict
    labels: bool
    phase: str = "weather"
    final: Optional[np.ndarray] = None
    final_lo: tuple = ()
    final_hi: tuple = ()
    engine: Optional[str] = None  # the weathering engine: 'dense', 'band' or None (automatic, per box)


@dataclass
class TileResult:
    """What a tile gives back: its weathered cube as bits, its counts and extremes, its mesh piece (vertices
    named by lattice edge, ``keys``) and, with labels, its fragment links (``fragments.fragment_links``)."""

    index: tuple
    phase: str
    core: Optional[np.ndarray] = None  # packed weathered cube
    voxels_before: int = 0
    voxels_after: int = 0
    sdf_min: float = 0.0
    distance_max: float = 0.0
    keys: Optional[np.ndarray] = None
    vertices: Optional[np.ndarray] = None
    faces: Optional[np.ndarray] = None
    mineral: Optional[np.ndarray] = None
    depth: Optional[np.ndarray] = None
    fragments: dict = field(default_factory=dict)
    seconds: float = 0.0
    engine: str = "dense"


def run_tile(task: TileTask) -> TileResult:
    """One tile: voxelise its box, weather it (phase 'weather') or take the given final voxels (phase
    'mesh'), mesh its cube's cells with their attributes; with ``labels`` also the fragment links."""
    from ...material.field import MaterialField
    from ...volume import meshing, voxelise
    from ...weathering.band import weather_band
    from ...weathering.opening import weather
    from ..dense import first_distance
    from ..plan import weathering_engine

    start = time.perf_counter()
    settings = task.settings
    grid = task.grid
    box_lo = np.asarray(task.box_lo, np.int64)
    box_hi = np.asarray(task.box_hi, np.int64)
    lo = np.asarray(task.lo, np.int64) - box_lo
    hi = np.asarray(task.hi, np.int64) - box_lo
    core = tuple(slice(a, b) for a, b in zip(lo, hi))
    occ, signed_distance = voxelise.solid_box(task.triangles, grid.shape, box_lo, box_hi)
    tile_grid = grid.crop(box_lo, box_hi)
    # The engine is chosen per box, as a dense job's is per grid: the same voxels either way.
    engine = weathering_engine(occ.shape, settings, engine=task.engine)
    measured, distance, depth_options = first_distance(occ, settings, engine)
    field_ = MaterialField(tile_grid, settings.material, seed=int(settings.seed),
                            image_box=task.image_box)
    minerals = core_minerals(settings)
    result = TileResult(task.index, task.phase, engine=engine)
    result.voxels_before = int(np.count_nonzero(occ[core]))
    # The sub-voxel distance is only needed for meshing: it is computed beside the weathering, as the
    # dense job does.
    with ThreadPoolExecutor(max_workers=1) as pool:
        sdf = pool.submit(signed_distance, False)
        if task.phase == "weather":
            if task.widths["iterations"] > 0:
                shape = (weather_band if engine == "band" else weather)(
                    occ, field_, minerals, float(settings.radius), seed=int(settings.seed),
                    iterations=int(settings.iterations),
                    correlation_length=correlation_voxels(settings, grid.voxel_size),
                    lattice_origin=tile_grid.lattice_origin, distance=measured,
                    anisotropy=float(settings.anisotropy), bedding=bedding_normal(settings))
            else:
                shape = occ
            result.core = np.packbits(shape[core])
            if task.labels:
                result.fragments = fragment_links(shape, occ, lo, hi)
        else:
            shape = np.zeros(occ.shape, dtype=bool)
            flo = np.asarray(task.final_lo, np.int64) - box_lo
            fhi = np.asarray(task.final_hi, np.int64) - box_lo
            n = int(np.prod(fhi - flo))
            shape[tuple(slice(a, b) for a, b in zip(flo, fhi))] = (
                np.unpackbits(task.final, count=n).reshape(tuple(fhi - flo)).view(bool))
        sdf = sdf.result()
    result.voxels_after = int(np.count_nonzero(shape[core]))
    result.sdf_min = float(sdf[core].min())
    result.distance_max = float(distance[core].max())

    # The cells of the cube (lowest corner in it) are this tile's; the field reaches M around them.
    m = task.widths["mesh"]
    r_lo = np.maximum(lo - m, 0)
    r_hi = np.minimum(hi + m, occ.shape)
    region = tuple(slice(a, b) for a, b in zip(r_lo, r_hi))
    verts, faces, normals = meshing.mesh_cells(shape[region], sdf[region], float(settings.smoothing),
                                               lo - r_lo, hi - r_lo)
    if len(faces):
        local = verts + r_lo  # array indices of the tile's box (float64, exact shift)
        gidx = local + box_lo  # the grid's indices
        result.keys = meshing.lattice_edge_keys(gidx, grid.shape)
        # As mesh_volume places its vertices: array index times the voxel size from the grid's origin.
        result.vertices = gidx * grid.voxel_size + np.asarray(grid.origin)
        result.faces = faces
        tile_vertices = local * grid.voxel_size + np.asarray(tile_grid.origin)
        result.mineral, result.depth = meshing.surface_attributes(
            tile_vertices, tile_grid, field_, minerals, sdf, normals=normals, distance=distance, **depth_options)
    result.seconds = time.perf_counter() - start
    return result
