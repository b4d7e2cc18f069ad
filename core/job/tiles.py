"""Tiled, out-of-core weathering: the dense pipeline's result from cubes of the grid with halos.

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

Global steps made exact:

* ``drop_fragments`` (connected pieces over the whole stone, judged against the original part they came
  from): every tile labels its cube grown by one voxel on its upper sides (26-connected, cc3d), which holds
  every 26-adjacent pair of voxels whose lower corner lies in the cube, once for the weathered and once for
  the original voxels. A node is (tile, label); a voxel beyond a cube links the node it has there to the
  node its own tile gives it on that tile's lower faces; one connected-components pass over those links
  (scipy.sparse.csgraph) gives the global pieces and parts, their sizes (voxels in the cubes) and which part
  each piece came from, for the dense rule's decision (a single piece is kept, as there). The few tiles
  whose cube or mesh halo holds a dropped voxel are meshed again from the final voxels of their
  neighbourhood (voxelise and mesh only: the weathered cubes are kept as bits, the dropped labels found
  again by labelling the same grown cube).
* marching cubes pieces are welded on the shared lattice: a vertex lies on one lattice edge, named by its
  lower corner and axis, and both tiles sharing an edge give it from the same two field values.
* the stone worn away, the voxel counts and the sdf's deepest value are sums and minima over tiles.

Sparse: before any tile runs, tiles whose grown box no face meets (bounds, then the separating-axis test
for long faces) are classified from the exact occupancy at their eight corners (``voxelise.occupancy_at``,
the same votes on a sparse lattice of rays): all air is skipped, all stone contributes its voxels (and its
faces to the fragment links) without work and no mesh; corners that disagree make it run. That holds
because a closed, consistently wound surface has one winding number all through a box no face meets; a
mesh that is not (holes, flipped faces) runs every tile, which is exact but does not skip. The cost of a
job then grows with its surface. A compact stone's tiles nearly all hold surface within their halo, so
the automatic mode keeps such a job dense while it fits; it tiles a job that fits when the stone fills
little of its grid (``sparse_plan``: scattered stones, a thin diagonal piece).

Memory: a tile's working set is about ``BYTES_PER_VOXEL`` per voxel of its grown box; the cap of 2³⁰ voxels
applies per tile; the whole job adds the bits of the processed cubes and the output mesh, which
``estimate`` sizes from the bounding box's area.

Directable settings: a painted mask (intensity), the spheroidal and cavernous modes, directional exposure,
accessibility and the aging sequence are not tiled: an explicit ``tile_size`` with any of them is refused
with a WeatheringError, and the automatic mode keeps such a job dense (``use_tiles``). Exposure casts
shadows across the whole stone; the mask's blend and tafoni are local but not yet given their halos here.

Tiles run on any ``concurrent.futures.Executor`` (default: threads); the tile function ``run_tile`` is a
module-level function of one plain, picklable ``TileJob`` (the triangles near its box, its box, the
settings), so a ProcessPoolExecutor or a Dask ``Client.get_executor()`` runs it as well.
"""
from __future__ import annotations

import math
import time
from concurrent.futures import Executor, ThreadPoolExecutor, wait, FIRST_COMPLETED
from dataclasses import dataclass, field
from typing import NamedTuple, Optional

import numpy as np

from ..errors import WeatheringError
from ..volume.grid import Grid

#: Peak bytes per voxel of a tile's grown box (the dense job's measured 26-32, on the safe side).
BYTES_PER_VOXEL = 48
#: Output mesh: lattice-edge vertices per voxel² of the bounding box's surface (a sphere makes about 0.65,
#: a sculpted stone with hollows more) and bytes per vertex while it is welded (positions, normals,
#: attributes, keys, faces, and the copies the weld makes).
VERTICES_PER_AREA = 1.0
BYTES_PER_VERTEX = 240
#: Candidate tile edges for the automatic choice, largest first.
AUTO_TILES = (256, 192, 160, 128, 96, 64, 48, 32)


# ------------------------------------------------------------------------------------------------- plan

def halo_widths(settings, voxel_size: float) -> dict:
    """The reaches (voxels) a tile's box needs beyond its cube: per iteration, meshing, depth, the halo."""
    from ..volume.meshing import MESH_REACH
    from ..volume.morphology import radius_squared
    from .run import core_minerals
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


def use_tiles(grid_shape, settings, budget: Optional[int] = None, *, directed: bool = False) -> bool:
    """Whether ``pipeline.weather_mesh`` runs in tiles: an explicit ``settings.tile_size`` always (refusing
    what tiles cannot do, ``directed`` being a painted mask); automatic (0) when the dense job would not fit
    the budget (default: the memory available) or the voxel cap, and nothing keeps it dense."""
    if int(getattr(settings, "tile_size", 0) or 0) > 0:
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
    return not dense_fits(grid_shape, settings, default_budget() if budget is None else int(budget))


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


def sparse_plan(vertices, triangles, voxel_size: float, settings) -> Optional[SparsePlan]:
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
    from .run import face_bounds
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
    if not _closed(indexed[0]):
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


def check_tileable(settings) -> None:
    """Refuse settings the tiles cannot give exactly (see the module docstring)."""
    mode = getattr(settings, "mode", "morphological")
    if mode not in (None, "morphological"):
        raise WeatheringError(f"the {mode!r} mode is not available in tiles; set Tile Size to 0 (automatic "
                              "keeps it dense) or use the morphological mode")
    if float(getattr(settings, "exposure_strength", 0.0) or 0.0) > 0:
        raise WeatheringError("directional exposure casts shadows across the whole stone and is not "
                              "available in tiles; set Tile Size to 0 (automatic keeps it dense) or the "
                              "exposure strength to 0")
    if getattr(settings, "accessibility", False):
        raise WeatheringError("accessibility per vertex is not available in tiles; set Tile Size to 0 or turn "
                              "accessibility off")
    if getattr(settings, "keep_steps", False):
        raise WeatheringError("the aging sequence (every step) is not available in tiles; set Tile Size to 0 "
                              "or turn the sequence off")


def default_budget() -> int:
    """Bytes a job may use: the memory available now (``core.memory``), 8 GiB where the platform does not say."""
    from .memory import available_bytes

    available = available_bytes()
    return 8 * 2**30 if available is None else int(available)


def dense_fits(grid_shape, settings, budget: int) -> bool:
    from .run import BYTES_PER_VOXEL as DENSE, FIXED_BYTES
    from ..volume.voxelise import MAX_VOXELS

    n = int(np.prod(grid_shape, dtype=np.int64))
    return n <= MAX_VOXELS and n * DENSE + FIXED_BYTES <= budget


def tile_bytes(tile: int, halo: int) -> int:
    return int((tile + 2 * halo) ** 3 * BYTES_PER_VOXEL)


def workers_for(executor) -> int:
    if executor is None:
        from ..parallel import THREADS
        return THREADS
    return max(1, int(getattr(executor, "_max_workers", 0) or 2))


@dataclass(frozen=True)
class TiledEstimate:
    tile_size: int
    halo: int
    tiles: tuple[int, int, int]
    tile_bytes: int
    mesh_vertices: int
    mesh_bytes: int
    peak_bytes: int
    seconds: float


def estimate_tiled(grid: Grid, settings, *, tile_size: int = 0, budget: Optional[int] = None,
                   workers: int = 2) -> TiledEstimate:
    """Peak memory and time of the tiled job from the grid alone; with ``tile_size`` 0 the largest of
    ``AUTO_TILES`` whose peak fits the budget (the smallest if none does). Unknown before voxelising: which
    tiles the surface crosses; taken as those along the bounding box's surface (its area over a tile's
    face, doubled for curvature), the rest as skipped."""
    budget = default_budget() if budget is None else int(budget)
    widths = halo_widths(settings, grid.voxel_size)
    if tile_size:
        return _tiled_figures(grid, widths, int(tile_size), workers)
    longest = int(max(grid.shape))
    for t in AUTO_TILES:
        est = _tiled_figures(grid, widths, min(t, longest), workers)
        if est.peak_bytes <= budget and (est.tile_size + 2 * est.halo) ** 3 <= _max_voxels():
            return est
    return est


def _max_voxels() -> int:
    from ..volume.voxelise import MAX_VOXELS
    return MAX_VOXELS


def _tiled_figures(grid, widths, tile, workers) -> TiledEstimate:
    from .run import SECONDS_PER_VOXEL, SECONDS_PER_VOXEL_ITERATION, FIXED_BYTES

    halo = widths["halo"]
    counts = tuple(int(n) for n in tile_counts(grid.shape, tile, halo))
    shape = np.array(grid.shape, dtype=np.float64)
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


# ------------------------------------------------------------------------------------------- the tiles

@dataclass
class TileJob:
    """Everything one tile needs, as plain data. ``final`` (phase 'mesh'): the job's final voxels on the
    box ``final_lo``..``final_hi`` as bits (np.packbits), for a tile meshed again after fragments fell."""

    index: tuple
    lo: tuple
    hi: tuple
    box_lo: tuple
    box_hi: tuple
    grid: Grid
    triangles: np.ndarray  # index-space triangles near the box (voxelise.index_triangles)
    settings: object
    image_box: tuple
    widths: dict
    labels: bool
    phase: str = "weather"
    final: Optional[np.ndarray] = None
    final_lo: tuple = ()
    final_hi: tuple = ()


@dataclass
class TileResult:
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


def run_tile(job: TileJob) -> TileResult:
    """One tile: voxelise its box, weather it (phase 'weather') or take the given final voxels (phase
    'mesh'), mesh its cube's cells with their attributes; with ``labels`` also the fragment links."""
    from ..material.field import MaterialField
    from ..volume import meshing, voxelise
    from ..weathering import opening as weathering
    from ..volume.morphology import squared_distance_to_background
    from .run import core_minerals, correlation_voxels

    start = time.perf_counter()
    settings = job.settings
    grid = job.grid
    box_lo = np.asarray(job.box_lo, np.int64)
    box_hi = np.asarray(job.box_hi, np.int64)
    lo = np.asarray(job.lo, np.int64) - box_lo
    hi = np.asarray(job.hi, np.int64) - box_lo
    core = tuple(slice(a, b) for a, b in zip(lo, hi))
    occ, signed_distance = voxelise.solid_box(job.triangles, grid.shape, box_lo, box_hi)
    tile_grid = grid.crop(box_lo, box_hi)
    distance = squared_distance_to_background(occ)
    field_ = MaterialField(tile_grid, settings.material, seed=int(settings.seed), image_box=job.image_box)
    minerals = core_minerals(settings)
    result = TileResult(job.index, job.phase)
    result.voxels_before = int(np.count_nonzero(occ[core]))
    # The sub-voxel distance is only needed for meshing: it is computed beside the weathering, as the
    # dense job does.
    with ThreadPoolExecutor(max_workers=1) as pool:
        sdf = pool.submit(signed_distance, False)
        if job.phase == "weather":
            if job.widths["iterations"] > 0:
                shape = weathering.weather(
                    occ, field_, minerals, float(settings.radius), seed=int(settings.seed),
                    iterations=int(settings.iterations),
                    correlation_length=correlation_voxels(settings, grid.voxel_size),
                    lattice_origin=tile_grid.lattice_origin, distance=distance)
            else:
                shape = occ
            result.core = np.packbits(shape[core])
            if job.labels:
                result.fragments = _fragment_links(shape, occ, job, lo, hi)
        else:
            shape = np.zeros(occ.shape, dtype=bool)
            flo = np.asarray(job.final_lo, np.int64) - box_lo
            fhi = np.asarray(job.final_hi, np.int64) - box_lo
            n = int(np.prod(fhi - flo))
            shape[tuple(slice(a, b) for a, b in zip(flo, fhi))] = (
                np.unpackbits(job.final, count=n).reshape(tuple(fhi - flo)).view(bool))
        sdf = sdf.result()
    result.voxels_after = int(np.count_nonzero(shape[core]))
    result.sdf_min = float(sdf[core].min())
    result.distance_max = float(distance[core].max())

    # The cells of the cube (lowest corner in it) are this tile's; the field reaches M around them.
    m = job.widths["mesh"]
    r_lo = np.maximum(lo - m, 0)
    r_hi = np.minimum(hi + m, occ.shape)
    region = tuple(slice(a, b) for a, b in zip(r_lo, r_hi))
    verts, faces, normals = meshing.mesh_cells(shape[region], sdf[region], float(settings.smoothing),
                                               lo - r_lo, hi - r_lo)
    if len(faces):
        local = verts + r_lo  # array indices of the tile's box (float64, exact shift)
        gidx = local + box_lo  # the grid's indices
        whole = np.rint(gidx)
        along = np.abs(gidx - whole) > 0  # the one coordinate that lies between two lattice points
        axis = np.argmax(along, axis=1)
        corner = whole.astype(np.int64)
        rows = np.arange(len(corner))
        corner[rows, axis] = np.floor(gidx[rows, axis]).astype(np.int64)
        shape_ = np.asarray(grid.shape, np.int64)
        result.keys = ((corner[:, 0] * shape_[1] + corner[:, 1]) * shape_[2] + corner[:, 2]) * 3 + axis
        # As mesh_volume places its vertices: array index times the voxel size from the grid's origin.
        result.vertices = gidx * grid.voxel_size + np.asarray(grid.origin)
        result.faces = faces
        tile_vertices = local * grid.voxel_size + np.asarray(tile_grid.origin)
        result.mineral, result.depth = meshing.surface_attributes(
            tile_vertices, tile_grid, field_, minerals, sdf, normals=normals, distance=distance)
    result.seconds = time.perf_counter() - start
    return result


def _fragment_links(shape, occ, job, lo, hi) -> dict:
    """Per volume (weathered 'w', original 'o'): the labels of the cube grown by one voxel upwards, each
    label's voxels in the cube, its labels on the cube's three lower faces and on the three layers beyond
    the cube (planes, in the smallest integer type; see the module docstring); for 'w' also the original
    label each weathered label lies in."""
    from ..volume.morphology import label_pieces, label_sizes

    ext_hi = np.minimum(hi + 1, shape.shape)
    ext = tuple(slice(a, b) for a, b in zip(lo, ext_hi))
    n = tuple(int(b - a) for a, b in zip(lo, hi))
    inner = tuple(slice(0, k) for k in n)
    out, grown = {}, {}
    for name, vol in (("w", shape), ("o", occ)):
        labels, count = label_pieces(vol[ext])
        labels = labels.astype(np.uint16 if count < 2**16 else np.uint32, copy=False)
        grown[name] = labels
        # copies: a plane kept as a view would keep the whole grown cube's labels alive with the result
        low = [labels[tuple(slice(0, 1) if b == a else slice(0, n[b]) for b in range(3))].squeeze(a).copy()
               for a in range(3)]
        over = [labels[tuple(slice(n[a], n[a] + 1) if b == a else slice(None) for b in range(3))].squeeze(a).copy()
                if labels.shape[a] > n[a] else None for a in range(3)]
        out[name] = {"count": count, "sizes": label_sizes(labels[inner], count),
                     "low": low, "over": over}
    # each weathered piece lies inside one part of the original: the part of any of its voxels
    w, o = grown["w"], grown["o"]
    origin = np.zeros(out["w"]["count"] + 1, dtype=np.int64)
    if out["o"]["count"] == 1:
        origin[1:] = 1
    else:
        stone = w > 0
        origin[w[stone]] = o[stone]
    out["w"]["origin"] = origin
    return out


# ----------------------------------------------------------------------------------------------- driver

def weather_tiled(vertices, triangles, settings, progress=None, *, executor: Optional[Executor] = None,
                  tile_size: int = 0, budget: Optional[int] = None, skip: bool = True,
                  plan: Optional[SparsePlan] = None):
    """``pipeline.weather_mesh`` in tiles: the same WeatheredMesh (vertices after welding within float32
    rounding of the dense ones, the same faces and attributes). tile_size 0 picks one for the budget
    (bytes; default the memory available); ``skip=False`` runs every tile (what skipping gains, for the
    benchmark); ``plan``: ``sparse_plan``'s, whose tile size and closed, indexed triangles it takes."""
    from ..volume import voxelise
    from ..volume.meshing import mineral_colours
    from .run import WeatheredMesh, _worn_away, face_bounds, voxel_size_for
    from ..settings import check_settings

    check_settings(settings)
    check_tileable(settings)
    report = progress or (lambda fraction, message: None)
    clock = time.perf_counter()
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles)
    lower, upper = face_bounds(v, t)
    h = voxel_size_for(lower, upper, settings)
    budget = default_budget() if budget is None else int(budget)
    widths = halo_widths(settings, h)
    halo = widths["halo"]
    report(0.0, "voxelising")
    if plan is not None:
        tile_size, (p, grid) = plan.tile_size, plan.indexed
    else:
        p, grid = voxelise.index_triangles(v, t, voxel_size=h)
    own = executor is None
    workers = workers_for(executor)
    est = estimate_tiled(grid, settings, tile_size=int(tile_size), budget=budget, workers=workers)
    tile = est.tile_size
    if (tile + 2 * halo) ** 3 > voxelise.MAX_VOXELS:
        raise WeatheringError(f"a tile of {tile} voxels with its halo of {halo} would have more than "
                              f"{voxelise.MAX_VOXELS:,} voxels; lower the tile size")
    if est.mesh_bytes > budget:
        raise WeatheringError(
            f"the weathered mesh would have about {est.mesh_vertices:,} vertices and need about "
            f"{est.mesh_bytes / 2**30:.1f} GiB, more than the {budget / 2**30:.1f} GiB available; lower the "
            "resolution")
    shape = np.asarray(grid.shape, np.int64)
    counts = tile_counts(shape, tile, halo)
    # Skipping reads a face-free box's occupancy off its corners, which holds where the winding number is
    # the same all through such a box: a closed, consistently wound surface. Anything else runs every tile.
    if skip and (plan is not None or _closed(p)):
        kinds = _classify(p, grid, tile, halo, counts)
    else:
        kinds = np.full(tuple(counts), PROCESS, np.int8)
    labels = widths["iterations"] > 0 and float(settings.drop_fragments) > 0
    image_box = (tuple(float(x) for x in lower), tuple(float(x) for x in upper))
    bounds = (np.ceil(p.min(axis=1)), np.floor(p.max(axis=1)))

    def job_for(index, phase="weather", **extra):
        lo, hi = cube_bounds(index, tile, counts, shape)
        box_lo = np.maximum(lo - halo, 0)
        box_hi = np.minimum(hi + halo, shape)
        # every face a ray through the box meets, however far along the ray: the votes count them all
        sel = voxelise.triangles_near(p, box_lo, box_hi, bounds)
        return TileJob(tuple(index), tuple(int(x) for x in lo), tuple(int(x) for x in hi),
                       tuple(int(x) for x in box_lo), tuple(int(x) for x in box_hi), grid,
                       p[sel], settings, image_box, widths, labels, phase, **extra)

    todo = [tuple(int(i) for i in idx) for idx in np.argwhere(kinds == PROCESS)]
    pool = ThreadPoolExecutor(max_workers=workers) if own else executor
    results = {}
    try:
        window = 2 * workers
        _run_all(pool, (job_for(i) for i in todo), results, report, (0.02, 0.85), "tile", len(todo), window)
        dropped = _drop_fragments(results, kinds, grid, tile, settings) if labels else {}
        redo = _affected(dropped, kinds, tile, widths["mesh"], counts)
        if redo:
            final = _final_bits(results, kinds, grid, tile, dropped)
            def remesh(index):
                lo, hi = cube_bounds(index, tile, counts, shape)
                f_lo = np.maximum(lo - widths["mesh"], 0)
                f_hi = np.minimum(hi + widths["mesh"], shape)
                return job_for(index, "mesh", final=np.packbits(final(f_lo, f_hi)),
                               final_lo=tuple(int(x) for x in f_lo), final_hi=tuple(int(x) for x in f_hi))

            meshed = {}
            _run_all(pool, (remesh(i) for i in redo), meshed, report, (0.85, 0.95), "remeshing tile", len(redo),
                     window)
            for index, r in meshed.items():
                results[index].keys, results[index].vertices, results[index].faces = r.keys, r.vertices, r.faces
                results[index].mineral, results[index].depth = r.mineral, r.depth
                results[index].voxels_after = r.voxels_after
    finally:
        if own:
            pool.shutdown(wait=True, cancel_futures=True)

    stone_tiles = [tuple(int(i) for i in idx) for idx in np.argwhere(kinds == STONE)]
    stone_voxels = sum(_cube_voxels(i, tile, counts, shape) for i in stone_tiles)
    before = stone_voxels + sum(r.voxels_before for r in results.values())
    after = stone_voxels + sum(r.voxels_after for r in results.values())
    if after == 0:
        deepest = min((r.sdf_min for r in results.values()), default=0.0)
        reach = max((r.distance_max for r in results.values()), default=0.0)
        if stone_tiles:
            deepest, reach = -3.0, max(reach, float(halo + 1) ** 2)
        raise WeatheringError(_worn_away(settings, np.array([deepest]), np.array([reach])))
    report(0.95, "welding")
    verts, faces, mineral, depth = _weld([results[i] for i in sorted(results)])
    if len(faces) == 0:
        raise WeatheringError("nothing is left to mesh: what is left is thinner than a voxel everywhere and "
                              "the smoothing blurs it away; lower the smoothing (or the radius and iterations "
                              "that wore it thin), or raise the resolution")
    colours = mineral_colours(mineral, [m.colour for m in settings.minerals])
    report(1.0, "done")
    stats = {
        "grid_shape": grid.shape,
        "voxel_size": h,
        "voxels_before": int(before),
        "voxels_after": int(after),
        "timings": {"tiles": time.perf_counter() - clock},
        "tiles": {"size": tile, "halo": halo, "count": int(np.prod(counts)), "processed": len(todo),
                  "stone": len(stone_tiles), "remeshed": len(redo),
                  "seconds": float(sum(r.seconds for r in results.values()))},
    }
    return WeatheredMesh(verts, faces, mineral, colours, depth, tuple(m.name for m in settings.minerals), stats)


AIR, STONE, PROCESS = 0, 1, 2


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


def _cube_voxels(index, tile, counts, shape) -> int:
    lo, hi = cube_bounds(index, tile, counts, shape)
    return int(np.prod(hi - lo))


def _classify(p, grid, tile, halo, counts):
    """The kind of each tile (AIR, STONE or PROCESS).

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


def _closed(p) -> bool:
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


def _run_all(pool, jobs, results, report, span, what, total, window):
    """Run the jobs (an iterable, built as they are submitted: at most `window` wait at once, so the
    triangles shipped to the tiles are not all held at once), collect results as they finish, report per
    tile; a Cancelled from the callback cancels what has not started and propagates."""
    jobs = iter(jobs)
    pending = set()
    done = 0
    try:
        while True:
            while len(pending) < window:
                job = next(jobs, None)
                if job is None:
                    break
                pending.add(pool.submit(run_tile, job))
            if not pending:
                break
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                r = future.result()
                results[r.index] = r
                done += 1
                report(span[0] + (span[1] - span[0]) * done / max(1, total), f"{what} {done}/{total}")
    except BaseException:
        for future in pending:
            future.cancel()
        raise


def _drop_fragments(results, kinds, grid, tile, settings) -> dict:
    """{tile index: labels of its grown cube whose voxels in the cube drop}, by drop_fragments' rule on the
    global pieces. A node is (tile, label of its grown cube); the layer beyond a cube lies on its upper
    neighbours' lower faces, voxel for voxel, which links the node a voxel has in one to the node it has
    in the other."""
    from scipy import sparse
    from scipy.sparse import csgraph

    fraction = float(settings.drop_fragments)
    shape = np.asarray(grid.shape, np.int64)
    counts = np.asarray(kinds.shape)
    tiles_ = sorted(results) + [tuple(int(i) for i in idx) for idx in np.argwhere(kinds == STONE)]

    def dims(index):
        lo, hi = cube_bounds(index, tile, counts, shape)
        return tuple(int(x) for x in hi - lo)

    def info(index, name):
        if index in results:
            return results[index].fragments[name]
        # a stone tile: one label (1) for the whole grown cube
        n = dims(index)
        grown = tuple(k + (1 if (np.asarray(index) * tile + k)[a] < shape[a] else 0)
                      for a, k in enumerate(n))
        ones = np.ones
        return {"count": 1, "sizes": np.array([0, int(np.prod(n))]), "origin": np.array([0, 1]),
                "low": [ones(tuple(n[b] for b in range(3) if b != a), np.uint16) for a in range(3)],
                "over": [ones(tuple(grown[b] for b in range(3) if b != a), np.uint16) if grown[a] > n[a] else None
                         for a in range(3)]}

    comps, sizes, bases = {}, {}, {}
    for name in ("w", "o"):
        base, size_parts, tile_base = 0, [], {}
        for index in tiles_:
            tile_base[index] = base
            size_parts.append(np.asarray(info(index, name)["sizes"], np.int64))
            base += info(index, name)["count"] + 1
        edges = [np.zeros((0, 2), np.int64)]
        for index in tiles_:
            n = dims(index)
            for a, layer in enumerate(info(index, name)["over"]):
                if layer is None:
                    continue
                others = [b for b in range(3) if b != a]
                # the layer's part over each upper neighbour: the same rows, or the one row beyond
                for step in np.ndindex(2, 2):
                    if any(s and layer.shape[i] <= n[b] for i, (s, b) in enumerate(zip(step, others))):
                        continue
                    owner = np.asarray(index).copy()
                    owner[a] += 1
                    part = []
                    for i, (s, b) in enumerate(zip(step, others)):
                        owner[b] += s
                        part.append(slice(n[b], n[b] + 1) if s else slice(0, n[b]))
                    owner = tuple(int(x) for x in owner)
                    if not all(0 <= x < c for x, c in zip(owner, counts)) or kinds[owner] == AIR:
                        continue
                    here = layer[tuple(part)]
                    there = info(owner, name)["low"][a][tuple(slice(0, 1) if s else slice(None) for s in step)]
                    both = (here > 0) & (there > 0)
                    # one key per pair: a 1-D unique is many times faster than unique rows
                    width = int(info(owner, name)["count"]) + 1
                    keys = np.unique(here[both].astype(np.int64) * width + there[both])
                    edges.append(np.stack([keys // width + tile_base[index], keys % width + tile_base[owner]], 1))
        e = np.concatenate(edges)
        graph = sparse.coo_matrix((np.ones(len(e), np.int8), (e[:, 0], e[:, 1])), shape=(base, base))
        _, comp = csgraph.connected_components(graph, directed=False)
        comps[name], bases[name] = comp, tile_base
        sizes[name] = np.bincount(comp, weights=np.concatenate(size_parts), minlength=comp.max() + 1)
    w_comp, w_base, o_comp, o_base = comps["w"], bases["w"], comps["o"], bases["o"]
    # the pieces: components holding a voxel of some cube; each lies in the part of any of its voxels
    nodes, origin = [], []
    for index in tiles_:
        w = info(index, "w")
        has = np.flatnonzero(np.asarray(w["sizes"])[1:]) + 1
        nodes.append(w_base[index] + has)
        origin.append(o_comp[o_base[index] + np.asarray(w["origin"])[has]])
    nodes = np.concatenate(nodes) if nodes else np.zeros(0, np.int64)
    origin = np.concatenate(origin) if origin else np.zeros(0, np.int64)
    real = w_comp[nodes]
    pieces = np.unique(real)
    if len(pieces) <= 1:
        return {}
    part_of = np.zeros(w_comp.max() + 1, np.int64)
    part_of[real] = origin
    keep = sizes["w"][pieces] >= fraction * sizes["o"][part_of[pieces]]
    gone = np.zeros(w_comp.max() + 1, bool)
    gone[pieces[~keep]] = True
    dropped = {}
    for index in sorted(results):
        count = results[index].fragments["w"]["count"]
        labels = np.flatnonzero(gone[w_comp[w_base[index] + np.arange(1, count + 1)]]) + 1
        if len(labels):
            dropped[index] = labels
    return dropped


def _affected(dropped, kinds, tile, mesh, counts):
    """Processed tiles whose cube grown by the mesh halo meets a cube that lost a fragment."""
    if not dropped:
        return []
    reach = -(-mesh // tile)
    out = set()
    for index in dropped:
        for d in np.ndindex(*(2 * reach + 1,) * 3):
            n = tuple(int(i + o - reach) for i, o in zip(index, d))
            if all(0 <= x < c for x, c in zip(n, counts)) and kinds[n] == PROCESS:
                out.add(n)
    return sorted(out)


def _final_bits(results, kinds, grid, tile, dropped):
    """Apply the drops to the kept cubes and return a reader of the final voxels on any box."""
    from ..volume.morphology import label_pieces

    shape = np.asarray(grid.shape, np.int64)
    counts = np.asarray(kinds.shape)
    raw, final_cubes = {}, {}

    def weathered(index):
        if index not in raw:
            lo, hi = cube_bounds(index, tile, counts, shape)
            dims = tuple(int(x) for x in hi - lo)
            if kinds[index] == PROCESS:
                raw[index] = np.unpackbits(results[index].core, count=int(np.prod(dims))).reshape(dims).view(bool)
            else:
                raw[index] = np.full(dims, kinds[index] == STONE)
        return raw[index]

    def read(lo, hi, cube):
        out = np.zeros(tuple(int(x) for x in hi - lo), dtype=bool)
        first, last = np.minimum(lo // tile, counts - 1), np.minimum((hi - 1) // tile, counts - 1)
        for offset in np.ndindex(*(int(x) for x in last - first + 1)):
            index = tuple(int(i + f) for i, f in zip(offset, first))
            c_lo, c_hi = cube_bounds(index, tile, counts, shape)
            a, b = np.maximum(lo, c_lo), np.minimum(hi, c_hi)
            out[tuple(slice(x - y, z - y) for x, z, y in zip(a, b, lo))] = \
                cube(index)[tuple(slice(x - c, z - c) for x, z, c in zip(a, b, c_lo))]
        return out

    def final(index):
        if index not in final_cubes:
            bits = weathered(index)
            if index in dropped:
                # the tile's grown cube, rebuilt from the weathered cubes, gives the tile's own labels
                lo, hi = cube_bounds(index, tile, counts, shape)
                labels, _ = label_pieces(read(lo, np.minimum(hi + 1, shape), weathered))
                inner = tuple(slice(0, int(x)) for x in hi - lo)
                bits = bits & ~np.isin(labels[inner], dropped[index])
            final_cubes[index] = bits
        return final_cubes[index]

    return lambda lo, hi: read(np.asarray(lo, np.int64), np.asarray(hi, np.int64), final)


def _weld(results):
    """One mesh from the tiles' pieces: vertices by lattice edge (the first tile's copy), faces re-indexed."""
    parts = [r for r in results if r.faces is not None and len(r.faces)]
    if not parts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros(0, np.int32), np.zeros(0, np.float32)
    keys = np.concatenate([r.keys for r in parts])
    offsets = np.cumsum([0] + [len(r.keys) for r in parts])
    unique, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1).astype(np.int32)
    faces = np.concatenate([inverse[r.faces + o] for r, o in zip(parts, offsets)])
    verts = np.concatenate([r.vertices for r in parts])[first]
    mineral = np.concatenate([r.mineral for r in parts])[first]
    depth = np.concatenate([r.depth for r in parts])[first]
    return verts, faces.astype(np.int32), mineral.astype(np.int32), depth.astype(np.float32)
