"""Dense or tiled, and how a tiled job is cut: the tile size, the halos, which tiles run.

The grid of a job (the one ``voxelise.solid`` builds) is cut into cubes of ``tile_size`` voxels. Each
processed tile runs the whole job on its cube grown by a halo ``H`` and keeps what is exact in the cube:

* voxelise: ``voxelise.solid_box`` follows every ray through the box along its whole length, so the
  occupancy is bit-identical to the dense grid's everywhere in the box; the sub-voxel distance reads
  crossings up to ``voxelise.SDF_REACH`` voxels along the axes, so it is exact that far inside the box.
* material and ε are functions of the world lattice (``grid.lattice_origin``): the same in every tile.
* weather: one iteration decides a voxel from voxels within ``reach = r + max(r, ceil(max W + s)) + 1`` (the
  opening's erosion and dilation, erosion_p's ball, its dilation); the box's border counts as air, which is
  wrong only within that reach of it per iteration: after n iterations the result is exact ``n · reach``
  inside the box. The first erosion's distance transform (the box's own) is exact wherever it decides.
* mesh: the blended field is a Gaussian of reach ``ρ = ceil(3σ)`` of the voxels, marching cubes reads the
  corners of its cells, and for the normals (summed over the cells around each vertex's edge, from central
  differences) a ring of cells more and their neighbours: ``M = ρ + 3`` voxels of exact stone around the
  cube make the cube's cells the dense ones (``meshing.mesh_cells``). The depth of deep hollows reads the
  distance transform and the sdf up to ``D = n · max(r, W + s) + ceil(3σ) + 3`` voxels from a vertex (the
  eaten depth, and how far the blur can move the surface in).

So ``H = max(M + n · reach, max(M, D + 1) + SDF_REACH)`` (``halo_widths``). Tiles smaller than the halo work;
they only cost more.

Sparse: before any tile runs, tiles whose grown box no face meets (bounds, then the separating-axis test
for long faces) are classified from the exact occupancy at their eight corners (``voxelise.occupancy_at``,
the same votes on a sparse lattice of rays): all air is skipped, all stone contributes its voxels (and its
faces to the fragment links) without work and no mesh; corners that disagree make it run
(``classify_tiles``). That holds because a closed, consistently wound surface has one winding number all
through a box no face meets; a mesh that is not (holes, flipped faces; ``is_closed``) runs every tile,
which is exact but does not skip. The cost of a job then grows with its surface. A compact stone's tiles
nearly all hold surface within their halo, so the automatic mode keeps such a job dense while it fits; it
tiles a job that fits when the stone fills little of its grid (``sparse_plan``: scattered stones, a thin
diagonal piece).

Directable settings: a painted mask (intensity), the spheroidal and cavernous modes, directional exposure,
accessibility and the aging sequence are not tiled: an explicit ``tile_size`` with any of them is refused
with a WeatheringError, and the automatic mode keeps such a job dense (``use_tiles``). Exposure casts
shadows across the whole stone; the mask's blend and tafoni are local but not yet given their halos here.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Optional

import numpy as np

from ..errors import WeatheringError
from ..settings import WeatherSettings
from ..volume.grid import Grid
from .costs import Estimate, TiledEstimate, dense_estimate, dense_fits, tiled_figures
from .memory import default_budget
from .units import core_minerals, face_bounds

#: Candidate tile edges for the automatic choice, largest first.
AUTO_TILES = (256, 192, 160, 128, 96, 64, 48, 32)
#: The kinds of tile: skipped (all air), counted without work (all stone), run.
AIR, STONE, PROCESS = 0, 1, 2


def halo_widths(settings: WeatherSettings, voxel_size: float) -> dict:
    """The reaches (voxels) a tile's box needs beyond its cube: per iteration, meshing, depth, the halo."""
    from ..volume.meshing import MESH_REACH
    from ..volume.morphology import radius_squared
    from ..volume.voxelise import SDF_REACH

    weathers = settings.radius > 0 and int(settings.iterations) > 0
    n = int(settings.iterations) if weathers else 0
    r = int(math.floor(math.sqrt(radius_squared(settings.radius))))
    widest = max((m.radius + m.spread for m in core_minerals(settings)), default=0.0)
    m = max(r, int(math.ceil(widest)))
    reach = r + m + 1
    mesh = int(math.ceil(3 * float(settings.smoothing))) + MESH_REACH
    # a vertex lies at most the eaten depth below the original, plus what the blur moves the surface in by
    depth = n * m + int(math.ceil(3 * float(settings.smoothing))) + 3
    halo = max(mesh + n * reach, max(mesh, depth + 1) + SDF_REACH)
    return {"iteration": reach, "mesh": mesh, "depth": depth, "halo": halo, "iterations": n}


def use_tiles(grid_shape, settings: WeatherSettings, budget: Optional[int] = None, *, directed: bool = False) -> bool:
    """Whether ``weather_mesh`` runs in tiles: an explicit ``settings.tile_size`` always (refusing
    what tiles cannot do, ``directed`` being a painted mask); automatic (0) when the dense job would not fit
    the budget (default: the memory available) or the voxel cap, and nothing keeps it dense."""
    if int(settings.tile_size) > 0:
        if directed:
            raise WeatheringError("a painted mask is not available in tiles; set Tile Size to 0 (automatic keeps "
                                  "a masked job dense) or remove the mask")
        check_tileable(settings)
        return True
    if directed:
        return False
    try:
        check_tileable(settings)
    except WeatheringError:
        return False
    return not dense_fits(grid_shape, default_budget() if budget is None else int(budget), settings,
                          weathering_engine(grid_shape, settings))


def tiled_plan(grid, settings: WeatherSettings, budget: Optional[int] = None, *, directed: bool = False,
               dense: Optional[Estimate] = None) -> Optional[TiledEstimate]:
    """The tiled estimate (``TiledEstimate``) when the job on `grid` runs in tiles, None when it
    runs dense: what ``estimate`` reports and ``weather_mesh`` runs.

    In tiles when ``use_tiles`` says so (an explicit tile size, or automatic and the dense job, on the engine
    ``weathering_engine`` picks for it, would not fit the budget), except that automatic keeps a job dense that the tiles would need more
    memory for than it (a small grid under a budget below the fixed part, where halos and the tiles' own
    machinery cost more than they save): either is refused then, and the refusal quotes the smaller.
    """
    from ..volume.voxelise import MAX_VOXELS

    if not use_tiles(grid.shape, settings, budget, directed=directed):
        return None
    tiled = estimate_tiled(grid, settings, tile_size=int(settings.tile_size), budget=budget)
    if dense is None:
        dense = dense_estimate(grid, grid.voxel_size, settings, weathering_engine(grid.shape, settings))
    if not int(settings.tile_size) and grid.voxel_count <= MAX_VOXELS and tiled.peak_bytes >= dense.peak_bytes:
        return None
    return tiled


#: The automatic mode also tiles a job whose stone fills so little of its grid that the tiles near its
#: faces come to under this share of the dense job's work (its margin: halos counted twice where boxes
#: overlap, the tiles' own machinery); tried with these tile sizes.
SPARSE_SHARE = 0.6
SPARSE_TILES = (128, 64)
#: Below this many voxels the dense job takes a second or two and the question is not worth asking.
SPARSE_FROM = 2**23


class SparsePlan(NamedTuple):
    """What ``sparse_plan`` chose: the tile size, and the index-space triangles and grid it checked for
    closedness (``voxelise.index_triangles``), which the tiled run takes instead of computing them again."""

    tile_size: int
    indexed: tuple


def sparse_plan(vertices, triangles, voxel_size: float, settings: WeatherSettings) -> Optional[SparsePlan]:
    """Tiles for a job that would fit dense, when skipping the tiles no face comes near makes it much
    cheaper (stones scattered over a big grid, a thin diagonal piece); None keeps it dense.

    A tile's work is taken as its box cropped to the bounds of the faces that reach it (its weathering and
    meshing crop to its stone, and on a closed surface a box no face reaches costs nothing); the dense
    job's as its whole grid, which its arrays span. From the faces' bounds alone, so it costs little beside
    the job; the closedness that skipping needs is checked only when tiles would pay."""
    try:
        check_tileable(settings)
    except WeatheringError:
        return None
    from ..volume.voxelise import grid_for, index_triangles

    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles)
    lower, upper = face_bounds(v, t)
    grid = grid_for(lower, upper, voxel_size, 0)
    shape = np.asarray(grid.shape, np.int64)
    if np.prod(shape) < SPARSE_FROM:
        return None
    corners = (v[t] - np.asarray(grid.origin)) / voxel_size
    if not np.isfinite(corners).all():
        return None  # the dense job names what is wrong
    # (pairwise over the three corners: several times faster than a reduction along a length-3 axis)
    f_lo = np.floor(np.minimum(np.minimum(corners[:, 0], corners[:, 1]), corners[:, 2])).astype(np.int64)
    f_hi = np.ceil(np.maximum(np.maximum(corners[:, 0], corners[:, 1]), corners[:, 2])).astype(np.int64) + 1
    halo = halo_widths(settings, voxel_size)["halo"]
    best, best_work = 0, SPARSE_SHARE * float(np.prod(shape))
    for tile in SPARSE_TILES:
        if 2 * tile > shape.max():
            continue  # one tile along every axis: nothing to skip
        work = _sparse_work(f_lo, f_hi, tile, halo, shape)
        if work < best_work:
            best, best_work = tile, work
    if not best:
        return None
    indexed = index_triangles(v, t, voxel_size=voxel_size)
    if not is_closed(indexed[0]):
        return None  # every tile would run
    return SparsePlan(best, indexed)


def _tiles_in_reach(lo, hi, tile, halo, counts):
    """(faces, their tiles (k, 3)) for each tile whose box grown by a voxel a face's index bounds lo..hi
    (inclusive) reach, one offset into the faces' ranges of tiles at a time (a few per axis)."""
    first = np.clip((lo - halo - 1) // tile, 0, counts - 1)
    last = np.clip((hi + halo + 1) // tile, 0, counts - 1)
    span = np.ascontiguousarray((last - first + 1).T)  # per axis, contiguous: the comparisons below
    for d in np.ndindex(*(int(x) for x in span.max(axis=1))):
        ids = np.flatnonzero((d[0] < span[0]) & (d[1] < span[1]) & (d[2] < span[2]))
        if ids.size:
            yield ids, first[ids] + np.asarray(d)


def _sparse_work(f_lo, f_hi, tile, halo, shape) -> float:
    """Voxels the tiles reached by the faces (index bounds f_lo..f_hi) work on: per tile, its box cropped
    to the reaching faces' bounds, as its distance transforms, weathering and meshing crop to its stone
    (voxelising the whole box costs little beside them)."""
    counts = tile_counts(shape, tile, halo)
    n = int(np.prod(counts))
    # per axis, contiguous: numpy's fast path of ufunc.at
    lo = np.full((3, n), np.iinfo(np.int64).max)
    hi = np.full((3, n), np.iinfo(np.int64).min)
    face_lo, face_hi = np.ascontiguousarray(f_lo.T), np.ascontiguousarray(f_hi.T)
    for ids, cells in _tiles_in_reach(f_lo, f_hi - 1, tile, halo, counts):
        flat = np.ravel_multi_index(tuple(cells.T), tuple(counts))
        for a in range(3):
            np.minimum.at(lo[a], flat, face_lo[a][ids])
            np.maximum.at(hi[a], flat, face_hi[a][ids])
    lo, hi = lo.T, hi.T
    reached = np.flatnonzero(lo[:, 0] <= hi[:, 0])
    index = np.stack(np.unravel_index(reached, tuple(counts)), axis=1)
    c_lo, c_hi = cube_bounds(index, tile, counts, shape)
    a = np.maximum(np.maximum(c_lo - halo, 0), lo[reached])
    b = np.minimum(np.minimum(c_hi + halo, shape), hi[reached])
    return float(np.prod(np.clip(b - a, 0, None), axis=1).sum())


def check_tileable(settings: WeatherSettings) -> None:
    """Refuse settings the tiles cannot give exactly (see the module docstring)."""
    mode = settings.mode
    if mode != "morphological":
        raise WeatheringError(f"the {mode!r} mode is not available in tiles; set Tile Size to 0 (automatic "
                              "keeps it dense) or use the morphological mode")
    if float(settings.exposure_strength) > 0:
        raise WeatheringError("directional exposure casts shadows across the whole stone and is not "
                              "available in tiles; set Tile Size to 0 (automatic keeps it dense) or the "
                              "exposure strength to 0")
    if float(settings.runoff) > 0 or settings.wetness:
        raise WeatheringError("rain that runs follows the water over the whole stone and is not available in "
                              "tiles; set Tile Size to 0 (automatic keeps it dense) or runoff to 0 and wetness off")
    if settings.accessibility:
        raise WeatheringError("accessibility per vertex is not available in tiles; set Tile Size to 0 or turn "
                              "accessibility off")
    if settings.keep_steps:
        raise WeatheringError("the aging sequence (every step) is not available in tiles; set Tile Size to 0 "
                              "or turn the sequence off")


def estimate_tiled(grid: Grid, settings: WeatherSettings, *, tile_size: int = 0, budget: Optional[int] = None,
                   workers: int = 2) -> TiledEstimate:
    """Peak memory and time of the tiled job from the grid alone; with ``tile_size`` 0 the largest of
    ``AUTO_TILES`` whose peak fits the budget (if none does, the largest whose peak is within ``NEAR_PEAK``
    of the least); ``costs.tiled_figures``."""
    from ..volume.voxelise import MAX_VOXELS

    budget = default_budget() if budget is None else int(budget)
    widths = halo_widths(settings, grid.voxel_size)
    if tile_size:
        return _figures(grid, widths, int(tile_size), workers, settings)
    longest = int(max(grid.shape))
    tried = []
    for t in AUTO_TILES:
        est = _figures(grid, widths, min(t, longest), workers, settings)
        if (est.tile_size + 2 * est.halo) ** 3 > MAX_VOXELS:
            continue
        if est.peak_bytes <= budget:
            return est
        tried.append(est)
    if not tried:
        return est
    # Nothing fits. A smaller tile saves only its working set, while the halos' share of the work grows
    # (a 32-voxel tile with the halo of 28 the defaults give at 4096 works on 21 times its cube): where the
    # mesh or the fixed part is most of the peak, the smallest tile would need nearly as much and take
    # hours. The largest within NEAR_PEAK of the least peak is taken (and quoted).
    least = min(e.peak_bytes for e in tried)
    return next(e for e in tried if e.peak_bytes <= least * NEAR_PEAK)


#: estimate_tiled's choice when no tile size fits: the largest whose peak is within this factor of the least.
NEAR_PEAK = 1.05


def _figures(grid: Grid, widths: dict, tile: int, workers: int, settings: WeatherSettings) -> TiledEstimate:
    box = tile + 2 * widths["halo"]
    band = weathering_engine((box, box, box), settings) == "band"  # as each tile chooses on its grown box
    return tiled_figures(grid.shape, widths, tile, tile_counts(grid.shape, tile, widths["halo"]), workers,
                         band=band)


def tile_counts(shape, tile: int, halo: int) -> np.ndarray:
    """Tiles along each axis. A last tile narrower than the halo joins the one before: that one's box
    already reaches the grid's end, so the sliver would cost a whole tile's work for nothing."""
    shape = np.asarray(shape, np.int64)
    counts = -(-shape // tile)
    return counts - ((counts > 1) & (shape - (counts - 1) * tile < halo))


def cube_bounds(index, tile: int, counts, shape):
    """(lo, hi) of a tile's cube: ``tile`` voxels from ``index * tile``, the last along an axis to the grid's
    end."""
    index = np.asarray(index, np.int64)
    lo = index * tile
    return lo, np.where(index == np.asarray(counts) - 1, np.asarray(shape, np.int64), lo + tile)


def cube_voxels(index, tile: int, counts, shape) -> int:
    """Voxels in a tile's cube."""
    lo, hi = cube_bounds(index, tile, counts, shape)
    return int(np.prod(hi - lo))


def classify_tiles(p, grid: Grid, tile: int, halo: int, counts) -> np.ndarray:
    """The kind of each tile (AIR, STONE or PROCESS) of the index-space triangles `p`.

    A tile is processed when some face's bounds reach its grown box; otherwise its box holds no face and
    its eight corners' exact occupancy decides it (all stone, all air, or processed where they differ)."""
    shape = np.asarray(grid.shape, np.int64)
    reached = set()
    extent = (p.max(axis=1) - p.min(axis=1)).max(axis=1)
    bounds = np.floor(p.min(axis=1)).astype(np.int64), np.ceil(p.max(axis=1)).astype(np.int64)
    for ids, cells in _tiles_in_reach(*bounds, tile, halo, counts):
        # the bounds only propose: a long face crosses few of the tiles its bounds cover (a small one,
        # which reaches few, skips the finer test)
        ok = np.ones(len(ids), dtype=bool)
        long_ = np.flatnonzero(extent[ids] > tile)
        box_lo = cells[long_] * tile - halo - 2
        box_hi = cube_bounds(cells[long_], tile, counts, shape)[1] + halo + 1
        ok[long_] = _triangle_meets_box(p[ids[long_]], box_lo, box_hi)
        flat = np.ravel_multi_index(tuple(cells[ok].T), tuple(counts))
        reached.update(int(x) for x in np.unique(flat))
    kinds = np.full(tuple(counts), AIR, dtype=np.int8)
    kinds.reshape(-1)[list(reached)] = PROCESS
    free = np.argwhere(kinds != PROCESS)
    if len(free):
        from ..volume.voxelise import occupancy_at

        lines = [np.unique(np.concatenate([np.arange(n) * tile, np.append(np.arange(1, n) * tile, s) - 1]))
                 for n, s in zip(counts, shape)]
        occ = occupancy_at(p, grid.shape, lines)
        for index in free:
            lo, hi = cube_bounds(index, tile, counts, shape)
            hi = hi - 1
            corners = [np.searchsorted(line, (a, b)) for line, a, b in zip(lines, lo, hi)]
            values = occ[np.ix_(*corners)]
            key = tuple(int(i) for i in index)
            if values.all():
                kinds[key] = STONE
            elif values.any():
                kinds[key] = PROCESS
    return kinds


def is_closed(p) -> bool:
    """Whether the triangles (welded by position) form closed, consistently wound surfaces: every directed
    edge once, and its reverse once."""
    corners = np.ascontiguousarray(p.reshape(-1, 3))
    order = np.lexsort(corners.T[::-1])
    ranked = corners[order]
    ids = np.empty(len(corners), dtype=np.int64)
    ids[order] = np.concatenate([[0], np.cumsum(np.any(ranked[1:] != ranked[:-1], axis=1))])
    t = ids.reshape(-1, 3)
    a = t.reshape(-1)
    b = np.roll(t, -1, axis=1).reshape(-1)
    n = int(ids.max()) + 1
    forward = np.unique(a * n + b, return_counts=True)
    if len(forward[0]) != len(a) or np.any(a == b):
        return False  # an edge used twice the same way, or a collapsed one
    backward = np.sort(b * n + a)
    return bool(np.array_equal(forward[0], backward))


def _triangle_meets_box(tri, lo, hi) -> np.ndarray:
    """Whether each triangle (N, 3, 3) meets its box [lo, hi] (N, 3): the separating axis test (the box's
    axes, the face's normal, the nine edge cross products), exact up to rounding, which the boxes'
    margin absorbs."""
    centre = (lo + hi) * 0.5
    half = (hi - lo) * 0.5
    v = tri - centre[:, None, :]
    edges = [v[:, 1] - v[:, 0], v[:, 2] - v[:, 1], v[:, 0] - v[:, 2]]
    apart = np.zeros(len(tri), dtype=bool)
    for a in range(3):
        apart |= (v[:, :, a].min(axis=1) > half[:, a]) | (v[:, :, a].max(axis=1) < -half[:, a])
    axes = [np.cross(edges[0], edges[1])]
    for k in range(3):
        unit = np.zeros(3)
        unit[k] = 1.0
        axes += [np.cross(unit, e) for e in edges]
    for axis in axes:
        proj = np.einsum("nij,nj->ni", v, axis)
        reach = np.einsum("nj,nj->n", half, np.abs(axis))
        apart |= (proj.min(axis=1) > reach) | (proj.max(axis=1) < -reach)
    return ~apart


#: Engines of the weathering in a dense job: the dense reference and issue 21's narrow band.
ENGINES = ("dense", "band")
#: From this many voxels (about 161³) the automatic choice runs the band engine. Measured (benchmarks/README.md,
#: "The band engine from 2²² voxels"; the 2 cores at load 3-4, the same process alternating): since the band
#: reads the material only where the mineral decides (repo 25aa16b) the whole band job is 1.5x the dense one on
#: the compact stone at 160, 256 and 384 across and 1.6x on the closed Suzanne at 512 (66 M voxels), 1.4-1.6x on
#: the subdivided Suzanne at 256 (8 M voxels); at 120 (1 M voxels) and 64 they take the same CPU, so the dense
#: engine, the reference, stays below this. (Before 25aa16b the band was 0.55-0.58x at 256-384 and this was 512³.)
BAND_FROM = 2**22


def band_applies(settings: WeatherSettings, *, directed: bool = False) -> bool:
    """Whether the band engine can weather this job by itself: the morphological mode with something to
    erode, a ball (anisotropy 1) and nothing directing it (no painted mask, exposure or runoff, whose blend
    reads distances beyond the band). Otherwise the band engine would only hand the job to the dense one."""
    return (settings.mode == "morphological" and float(settings.radius) > 0 and int(settings.iterations) > 0
            and float(settings.anisotropy) == 1.0 and not directed and float(settings.exposure_strength) <= 0
            and float(settings.runoff) <= 0)


def weathering_engine(grid_shape, settings: WeatherSettings, *, directed: bool = False,
                      engine: Optional[str] = None) -> str:
    """'band' or 'dense' for a dense job on `grid_shape`: `engine` when given ('band' still runs dense what
    it cannot do, see ``band_applies``), else the band from ``BAND_FROM`` voxels where it applies."""
    if engine is not None and engine not in ENGINES:
        raise WeatheringError(f"engine must be one of {', '.join(ENGINES)} or None (automatic), got {engine!r}")
    if not band_applies(settings, directed=directed):
        return "dense"
    if engine is not None:
        return engine
    return "band" if int(np.prod(grid_shape)) >= BAND_FROM else "dense"


def depth_limit(settings: WeatherSettings) -> int:
    """The squared distance to the air (voxels²) up to which a dense job's depth attribute reads it: a vertex
    lies at most ``halo_widths``' depth below the original surface, and the reads around it (its cell, the
    gradient's half steps) reach two voxels more along each axis, so √3·2 < 4 voxels farther."""
    depth = halo_widths(settings, 1.0)["depth"]
    return int((depth + 4) ** 2)
