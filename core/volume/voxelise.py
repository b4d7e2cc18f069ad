"""Triangles in world space -> a solid voxel volume plus a sub-voxel signed distance.

Inside/outside comes from signed ray crossings along grid lines: every voxel centre lies on three axis
rays, and on each ray the winding number is counted from both ends (six estimates). A voxel is solid when
at least half of the six estimates say so. For a watertight mesh all six agree, so the answer is exact;
at holes in open meshes (some rays get in without a crossing) the others outvote them, which closes the
hole flat. Overlapping parts have winding 2 (nonzero rule: solid); parts that are inside out as a whole
are turned around first; rays whose crossings do not sum to zero (faces wound against their
neighbours) fall back to the even-odd rule.

Ray/triangle tests use canonical edge functions with a symbolic perturbation of the ray (simulation of
simplicity), so a ray through a shared edge or vertex is counted exactly once and the parity of every ray
is consistent.

The crossings also give exact surface positions along grid lines. From the distances d_x, d_y, d_z of a
voxel centre to the nearest surface crossing along each axis, 1 / sqrt(1/d_x^2 + 1/d_y^2 + 1/d_z^2) is
the exact distance to a plane, so marching cubes on that field puts vertices on the true surface instead
of on voxel stair-steps. (Near edges and corners, where two planes are within reach, it reads a little
short; only the corners of cells the surface cuts matter for the mesh, and there it is sub-voxel.)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

from ..errors import WeatheringError, positive_number, whole_number
from .bricks import BRICK
from .grid import Grid, point_bounds
from .sdf_bricks import BrickSdf
from ..parallel import map_threads

#: |sdf| is clamped to this many voxels; marching cubes and the meshing blend only read the first couple.
SDF_BAND = 3.0
#: Beyond this the int64 flat indices are fine but the memory is not: 2**30 voxels is ~1024^3.
MAX_VOXELS = 2**30
# Pair (triangle, ray) candidates per chunk: bounds the temporary arrays to a few tens of MB.
_PAIRS_PER_CHUNK = 1 << 21
_AXIS_REACH = 8
_ON_CENTRE = 1e-4


@dataclass
class Voxels:
    """occupancy: bool (nx, ny, nz); sdf: float32 signed distance in voxels, negative inside, clamped to
    +-SDF_BAND; grid: where the arrays sit in the world.

    sdf < 0 exactly where occupancy is True. Its magnitude is sub-voxel accurate wherever an axis ray
    through the centre meets the surface nearby, which includes both ends of every grid edge the surface
    cuts (all marching cubes reads). Outside a convex edge or corner, seen diagonally, no axis ray may
    meet it; such centres read the band value.
    """

    occupancy: np.ndarray
    sdf: np.ndarray
    grid: Grid


def voxelise(vertices, triangles, *, resolution=None, voxel_size=None, padding=0) -> Voxels:
    """Solid voxels of a triangle mesh.

    resolution: voxels along the longest axis of the mesh bounds; voxel_size: world size of a voxel.
    Give exactly one. padding: extra background voxels on every side beyond the minimum of 2.
    """
    occupancy, grid, signed_distance = solid(vertices, triangles, resolution=resolution,
                                             voxel_size=voxel_size, padding=padding)
    return Voxels(occupancy, signed_distance(), grid)


def solid(vertices, triangles, *, resolution=None, voxel_size=None, padding=0):
    """:func:`voxelise` in two steps: (occupancy, grid, signed_distance), where ``signed_distance()``
    computes ``Voxels.sdf``; a caller may run it on another thread while it works with the occupancy
    (which it must not modify), and then pass ``threads=False`` so it takes one core, not all.
    ``signed_distance(bricks=True)`` gives the same values as a ``sdf_bricks.BrickSdf`` (without padding;
    with it, the grid), which keeps reading the occupancy."""
    tri, corner = _clean_triangles(vertices, triangles)
    lower, upper = point_bounds(tri.reshape(-1, 3))
    extent = float((upper - lower).max())
    h = _voxel_size(extent, resolution, voxel_size)
    grid = grid_for(lower, upper, h, whole_number("padding (voxels)", padding))
    if grid.voxel_count > MAX_VOXELS:
        raise WeatheringError(
            f"the grid would have {grid.shape[0]} x {grid.shape[1]} x {grid.shape[2]} voxels, more than "
            f"{MAX_VOXELS:,}; lower the resolution or raise the voxel size")

    tri = _orient_parts(tri, corner)
    # The work happens on the grid without the caller's padding (the same lattice, `padding` voxels in
    # from every side): the padding is background at the band distance and costs only its allocation.
    inner = grid_for(lower, upper, h, 0)
    # Index coordinates: voxel centres (and so every ray) sit at integers.
    p = (tri - np.asarray(inner.origin)) / h
    # The three axes are independent until their votes and distances are summed.
    hits, occ = _rays(p, inner.shape)
    if not occ.any():
        raise WeatheringError(
            "the mesh encloses no voxel centre at this resolution (a single sheet, or parts thinner than a "
            f"voxel of {h:.4g}); raise the resolution or give the mesh thickness (Solidify)")
    core = tuple(slice(padding, padding + n) for n in inner.shape)

    def signed_distance(threads: bool = True, bricks: bool = False):
        dist = _signed_distance(occ, hits, threads, bricks and padding == 0)
        if padding == 0:
            return dist
        sdf = np.full(grid.shape, SDF_BAND, dtype=np.float32)
        sdf[core] = dist
        return sdf

    if padding == 0:
        return occ, grid, signed_distance
    occupancy = np.zeros(grid.shape, dtype=bool)
    occupancy[core] = occ
    return occupancy, grid, signed_distance


def index_triangles(vertices, triangles, *, voxel_size):
    """(p, grid): the triangles ``solid(vertices, triangles, voxel_size=voxel_size)`` voxelises, oriented as it
    orients them, in index coordinates of its grid (voxel centres at integers), and that grid. With
    :func:`solid_box` this voxelises any box of the grid with solid's voxels (core.tiles). No voxel cap: a
    caller voxelising boxes applies its own."""
    tri, corner = _clean_triangles(vertices, triangles)
    lower, upper = point_bounds(tri.reshape(-1, 3))
    h = _voxel_size(float((upper - lower).max()), None, voxel_size)
    grid = grid_for(lower, upper, h, 0)
    tri = _orient_parts(tri, corner)
    # the same arithmetic as solid's, so every crossing is bit-identical
    return (tri - np.asarray(grid.origin)) / h, grid


def triangles_near(p: np.ndarray, lo, hi, bounds=None) -> np.ndarray:
    """Mask of the index-space triangles `p` that can cross a ray through the box lo <= index < hi: along each
    axis a ray meets a triangle only where the triangle's bounds cover the ray's two other coordinates.
    bounds: ``(ceil(p.min(axis=1)), floor(p.max(axis=1)))`` if the caller asks about many boxes."""
    first, last = bounds if bounds is not None else (np.ceil(p.min(axis=1)), np.floor(p.max(axis=1)))
    over = (first <= np.asarray(hi) - 1) & (last >= np.asarray(lo))
    return np.count_nonzero(over, axis=1) >= 2


#: Voxels beyond a box along each axis that the sub-voxel distance of its voxels reads: the crossings'
#: reach, plus one for the match of a crossing against a change of occupancy in the next gap.
SDF_REACH = _AXIS_REACH + 2


def solid_box(p: np.ndarray, shape, lo, hi):
    """(occupancy, signed_distance) of the box lo <= index < hi of the grid of `shape` that :func:`solid`
    voxelises from index-space triangles `p` (:func:`index_triangles`; those :func:`triangles_near` the box
    suffice). The occupancy is bit-identical to solid's on the box: every ray through it is followed along
    its whole length, so its votes count the same crossings. ``signed_distance(threads=True)`` is solid's
    sdf on the box, exact on voxels at least ``SDF_REACH`` inside the box (or at the grid's border)."""
    lo = np.asarray(lo, dtype=np.int64)
    hi = np.asarray(hi, dtype=np.int64)
    if not lo.any() and np.array_equal(hi, shape):
        # the whole grid (a job in one tile): solid's own voxelisation, whose rays are the box's
        hits, whole = _rays(p, tuple(int(n) for n in shape))
        return whole, lambda threads=True, bricks=False: _signed_distance(whole, hits, threads, bricks)
    lines = [np.arange(a, b, dtype=np.int64) for a, b in zip(lo, hi)]
    occ, hits = _occupancy_on_lines(p, shape, lines)
    box_shape = tuple(int(n) for n in hi - lo)
    local = []
    for h in hits:
        g = np.unravel_index(h.key, tuple(shape))
        # crossings beyond the box along the ray only decide voxels outside it
        keep = (g[h.axis] >= lo[h.axis]) & (g[h.axis] < hi[h.axis])
        key = np.ravel_multi_index(tuple(x[keep] - o for x, o in zip(g, lo)), box_shape)
        local.append(_Hits(h.axis, key, h.frac[keep], h.sign[keep]))

    def signed_distance(threads: bool = True, bricks: bool = False):
        return _signed_distance(occ, local, threads, bricks)

    return occ, signed_distance


def occupancy_at(p: np.ndarray, shape, lines) -> np.ndarray:
    """solid's occupancy at the voxels of the product lines[0] x lines[1] x lines[2] (sorted index
    coordinates): the exact voxels at a sparse lattice of points, at the cost of its rays alone."""
    return _occupancy_on_lines(p, shape, [np.asarray(x, dtype=np.int64) for x in lines])[0]


def _occupancy_on_lines(p, shape, lines):
    def axis_hits(axis):
        return _axis_hits(p, axis, tuple(shape), (lines[(axis + 1) % 3], lines[(axis + 2) % 3]))

    hits = map_threads(axis_hits, range(3))
    changes = map_threads(lambda h: _line_changes(h, tuple(shape), lines), hits)
    return _occupancy(changes, tuple(len(x) for x in lines)), hits


def _line_changes(h: _Hits, shape, lines):
    """`_vote_changes` on the grid of the product of `lines` (positions and rays numbered in the lists),
    from the crossings along whole rays of `shape`: every crossing between two listed voxels changes the
    vote from the next listed one on."""
    axis = h.axis
    g = np.unravel_index(h.key, shape)
    across = [a for a in range(3) if a != axis]
    # the rays run through listed voxels, so their places in the lists are exact
    ray = np.ravel_multi_index(tuple(np.searchsorted(lines[a], g[a]) for a in across),
                               tuple(len(lines[a]) for a in across))
    position = np.searchsorted(lines[axis], g[axis] + 1, "left")
    return _changes_along_rays(ray, position, h.sign, len(lines[axis]))


def grid_for(lower, upper, voxel_size: float, padding: int) -> Grid:
    """The grid voxelise() builds for these bounds: the estimate sizes a job with it before allocating."""
    # One voxel beyond the promised padding + 2 so the ±band distance and the outer marching-cubes
    # cells never reach the array border.
    return Grid.around(lower, upper, voxel_size, padding=padding + 3)


def check_mesh(vertices, triangles) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, triangles (T, 3) int64), refused unless they are a triangle mesh: numbers
    of the right shapes, at least one face, integer indices into the vertices."""
    t = np.asarray(triangles)
    if t.size and (t.ndim != 2 or t.shape[1] != 3):
        raise WeatheringError(f"triangles must have shape (T, 3) of vertex indices, got {t.shape}")
    return check_indexed(vertices, t)


def check_indexed(vertices, indices) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, indices int64 of any shape): `check_mesh` for the faces' corner indices
    however they are grouped (the panel reads a mesh's corners without its faces)."""
    try:
        v = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise WeatheringError(f"vertices must be numbers of shape (V, 3): {exc}") from None
    if v.ndim != 2 or v.shape[1] != 3:
        raise WeatheringError(f"vertices must have shape (V, 3), got {v.shape}")
    t = np.asarray(indices)
    if t.size == 0:
        raise WeatheringError("the mesh has no faces; give a mesh with triangles enclosing a volume")
    if len(v) == 0:
        raise WeatheringError("the mesh has no vertices")
    if not np.issubdtype(t.dtype, np.integer):
        if not (np.issubdtype(t.dtype, np.floating) and np.all(t == np.round(t))):
            raise WeatheringError(f"triangles must hold integer vertex indices, got dtype {t.dtype}")
    t = t.astype(np.int64, copy=False)
    if t.min() < 0 or t.max() >= len(v):
        raise WeatheringError(
            f"triangle vertex indices must lie in 0..{len(v) - 1}, found {int(t.min())}..{int(t.max())}")
    return v, t


def _clean_triangles(vertices, triangles):
    """(T, 3, 3) float64 corner positions of the triangles with area, and (T, 3) ids of their corners'
    positions (equal ids = equal positions); loose vertices never enter."""
    v, t = check_mesh(vertices, triangles)

    def weld():
        # Corners are welded by position, not index, so meshes with unwelded corners (STL-style) still
        # form parts; welding the vertex array (rather than every corner) is the cheaper way for indexed
        # meshes.
        order = np.lexsort(v.T[::-1])
        ranked = v[order]
        ids = np.empty(len(v), dtype=np.int64)
        ids[order] = np.concatenate([[0], np.cumsum(np.any(ranked[1:] != ranked[:-1], axis=1))])
        return ids

    def faces():
        tri = v[t]
        if not np.isfinite(tri).all():
            raise WeatheringError("some face vertices are not finite (NaN or inf); fix or delete them")
        lower, upper = point_bounds(tri.reshape(-1, 3))
        extent = float((upper - lower).max())
        area2 = np.sqrt(np.square(_cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])).sum(axis=1))
        # Relative threshold: collapsed and collinear faces from modelling carry no inside/outside
        # information.
        keep = area2 > 1e-12 * extent * extent
        if not keep.any():
            raise WeatheringError(f"all {len(t)} faces have zero area; the mesh has no surface to voxelise")
        return tri, keep

    # (the sort of the welding is the longest step, and independent of the rest)
    ids, (tri, keep) = map_threads(lambda job: job(), (weld, faces))
    if keep.all():
        return tri, ids[t]
    return tri[keep], ids[t[keep]]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (N, 3) arrays (np.cross is several times slower on many short rows)."""
    ax, ay, az = a[:, 0], a[:, 1], a[:, 2]
    bx, by, bz = b[:, 0], b[:, 1], b[:, 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=1)


def _orient_parts(tri: np.ndarray, vertex: np.ndarray) -> np.ndarray:
    """Turn every connected part whose faces enclose a negative volume outside in.

    An inside-out part (a mirrored object, an import with flipped normals) has winding number -1, which
    the nonzero rule accepts on its own but which cancels a correctly wound part where the two overlap.
    vertex: (T, 3) position ids of the corners, which define the parts.
    """
    corners = tri.reshape(-1, 3)
    n = int(vertex.max()) + 1
    edges = sparse.coo_matrix(
        (np.ones(2 * len(vertex), dtype=np.int8), (vertex[:, :2].ravel(), vertex[:, 1:].ravel())), shape=(n, n))
    count, label = csgraph.connected_components(edges, directed=False)
    part = label[vertex[:, 0]]
    # each part's volume about its own centre, which makes the sign meaningful for a part with holes
    centre = np.stack([np.bincount(part, corners[0::3, a], minlength=count) for a in range(3)], axis=1)
    # (loose and dropped vertices form parts without faces; they are never looked up)
    faces = np.bincount(part, minlength=count)[:, None]
    np.divide(centre, faces, out=centre, where=faces > 0)
    rel = tri - centre[part][:, None, :]
    signed = np.einsum("ij,ij->i", rel[:, 0], _cross(rel[:, 1], rel[:, 2]))
    inverted = np.bincount(part, signed, minlength=count) < 0
    if not inverted.any():
        return tri
    flip = inverted[part]
    out = tri.copy()
    out[flip] = tri[flip][:, ::-1]
    return out


def check_voxel_size(voxel_size) -> float:
    """The edge of a voxel in world units, refused unless a finite number > 0."""
    return positive_number("voxel size", voxel_size)


def _voxel_size(extent: float, resolution, voxel_size) -> float:
    if (resolution is None) == (voxel_size is None):
        raise WeatheringError("give exactly one of resolution (voxels along the longest axis) or voxel_size")
    if voxel_size is not None:
        return check_voxel_size(voxel_size)
    return extent / whole_number("resolution (voxels)", resolution, minimum=1)


@dataclass
class _Hits:
    """Surface crossings of one axis' rays: flat grid index of the voxel just below each crossing, the
    crossing's fractional offset above it in [0, 1), and +1/-1 for the triangle's facing along the axis."""

    axis: int
    key: np.ndarray
    frac: np.ndarray
    sign: np.ndarray


def _axis_hits(p: np.ndarray, axis: int, shape, lines=None) -> _Hits:
    """Crossings of the rays along `axis` through every voxel centre of `shape`, or with ``lines = (lb, lc)``
    (sorted integer coordinates along the two other axes, in the cyclic order below) only of the rays
    through those: the same crossings of the same pairs in the same order, so a tile sees bit-identical
    values. Keys are flat indices into `shape` either way."""
    b, c = (axis + 1) % 3, (axis + 2) % 3  # cyclic, so counter-clockwise in (b, c) means normal along +axis
    # (corner, triangle) arrays: elementwise work on contiguous rows is several times faster than on
    # the strided columns of p, and np.take per edge from them faster than indexing by (triangle, edge)
    u, w, a = (np.ascontiguousarray(p[:, :, x].T) for x in (b, c, axis))
    stride = np.array([shape[1] * shape[2], shape[2], 1], dtype=np.int64)

    # Canonical edges: each edge is evaluated from its lexicographically smaller 2-D end, so the two
    # triangles sharing it compute bit-identical values and differ only in the sign they apply.
    su, sw = u, w
    eu, ew = u[[1, 2, 0]], w[[1, 2, 0]]  # edge e runs corner e -> corner e+1
    swap = (su > eu) | ((su == eu) & (sw > ew))
    au, aw = np.where(swap, eu, su), np.where(swap, ew, sw)
    du, dw = np.where(swap, su - eu, eu - su), np.where(swap, sw - ew, ew - sw)
    flip = np.where(swap, -1, 1).astype(np.int8)
    # Sign of the edge function for a ray nudged by (eps, eps^2) in (b, c): decides rays exactly on edges.
    tie = np.where(dw != 0, -np.sign(dw), np.sign(du)).astype(np.int8)

    b0 = np.ceil(np.minimum(np.minimum(u[0], u[1]), u[2])).astype(np.int64)
    b1 = np.floor(np.maximum(np.maximum(u[0], u[1]), u[2])).astype(np.int64)
    c0 = np.ceil(np.minimum(np.minimum(w[0], w[1]), w[2])).astype(np.int64)
    c1 = np.floor(np.maximum(np.maximum(w[0], w[1]), w[2])).astype(np.int64)
    if lines is not None:
        # Each triangle's range of rays as positions in the line lists instead of coordinates.
        lb, lc = (np.asarray(x, dtype=np.int64) for x in lines)
        b0, b1 = np.searchsorted(lb, b0, "left"), np.searchsorted(lb, b1, "right") - 1
        c0, c1 = np.searchsorted(lc, c0, "left"), np.searchsorted(lc, c1, "right") - 1
    nb = np.maximum(b1 - b0 + 1, 0)
    nc = np.maximum(c1 - c0 + 1, 0)
    count = nb * nc
    ends = np.cumsum(count)

    keys, fracs, signs = [], [], []
    start_tri = 0
    n = len(p)
    while start_tri < n:
        base = ends[start_tri - 1] if start_tri else 0
        stop_tri = int(np.searchsorted(ends, base + _PAIRS_PER_CHUNK, side="right"))
        stop_tri = max(stop_tri, start_tri + 1)
        sl = slice(start_tri, stop_tri)
        cnt = count[sl]
        total = int(cnt.sum())
        start_tri = stop_tri
        if total == 0:
            continue
        t_id = np.repeat(np.arange(sl.start, sl.stop), cnt)
        first = np.repeat(np.cumsum(cnt) - cnt, cnt)
        off = np.arange(total, dtype=np.int64) - first
        ncs = np.take(nc, t_id)
        pb = np.take(b0, t_id) + off // ncs
        pc = np.take(c0, t_id) + off % ncs
        del off, first, ncs
        if lines is not None:
            pb, pc = lb[pb], lc[pc]
        pbf, pcf = pb.astype(np.float64), pc.astype(np.float64)

        e_val = np.empty((3, total))
        e_sign = np.empty((3, total), dtype=np.int8)
        for e in range(3):
            ea = (np.take(du[e], t_id) * (pcf - np.take(aw[e], t_id))) - (
                np.take(dw[e], t_id) * (pbf - np.take(au[e], t_id)))
            s = np.sign(ea).astype(np.int8)
            f = np.take(flip[e], t_id)
            s = np.where(s == 0, np.take(tie[e], t_id), s) * f
            e_val[e] = ea * f
            e_sign[e] = s
        # (np.take at the indices: indexing by a boolean mask is several times slower)
        inside = np.flatnonzero((e_sign[0] == e_sign[1]) & (e_sign[1] == e_sign[2]))
        if not len(inside):
            continue
        t_id, pb, pc = np.take(t_id, inside), np.take(pb, inside), np.take(pc, inside)
        e_val = np.take(e_val, inside, axis=1)
        sign = np.take(e_sign[0], inside)
        # Barycentric weights of corner e+2 are proportional to edge e's function; the weighted depth
        # stays inside the triangle's own depth range even for slivers.
        wsum = e_val.sum(axis=0)
        depth_num = (e_val[0] * np.take(a[2], t_id) + e_val[1] * np.take(a[0], t_id)
                     + e_val[2] * np.take(a[1], t_id))
        safe = wsum != 0
        depth = depth_num / np.where(safe, wsum, 1.0)
        if not safe.all():
            depth[~safe] = p[t_id[~safe], :, axis].mean(axis=1)
        k = np.floor(depth).astype(np.int64)
        keys.append(k * stride[axis] + pb * stride[b] + pc * stride[c])
        fracs.append((depth - k).astype(np.float32))
        signs.append(sign)

    if keys:
        return _Hits(axis, np.concatenate(keys), np.concatenate(fracs), np.concatenate(signs))
    return _Hits(axis, np.empty(0, np.int64), np.empty(0, np.float32), np.empty(0, np.int8))


def _rays(p: np.ndarray, shape):
    """(hits, occupancy): the crossings of the rays along the three axes through every voxel centre of
    `shape`, and the voxels at least half of the six estimates (three axes, both ends of each ray) say
    are inside."""
    # Each axis in two halves of the triangles, so that the two cores stay busy to the end (three tasks
    # on two leave one idle for a third of the time); the halves' crossings, one after the other, are
    # the whole's.
    half = len(p) // 2
    parts = map_threads(lambda job: _axis_hits(p[job[1]], job[0], shape),
                        [(a, part) for a in range(3) for part in (slice(0, half), slice(half, None))])
    hits = [_Hits(a, *(np.concatenate((getattr(x, f), getattr(y, f))) for f in ("key", "frac", "sign")))
            for a, (x, y) in enumerate(zip(parts[0::2], parts[1::2]))]
    return hits, _occupancy(map_threads(lambda h: _vote_changes(h, shape), hits), shape)


def _occupancy(changes, shape) -> np.ndarray:
    """The voxels that get at least 3 votes from the rays along the three axes (`_vote_changes`)."""
    # Axis 2 first: its rays run along memory, so its votes come out whole from one np.repeat, which is
    # then the buffer the others add into plane by plane (np.cumsum along an axis is several times slower
    # than the whole of this).
    total = _votes_along_memory(changes[2], shape)
    for axis in (0, 1):
        _add_votes_by_planes(total, axis, changes[axis])
    return np.greater_equal(total, 3, out=total.view(bool))


def _vote_changes(h: _Hits, shape):
    """How many of the two ends of each voxel's ray along h.axis say it is inside (0, 1 or 2), as changes
    along the rays: (ray, position, change), where ray is the flat index of the ray in the grid with h.axis
    dropped and the vote changes by `change` (int8) from the voxel at `position` on. Every ray's vote is 0
    before its first change and after its last, which may sit at ``position = shape[h.axis]``, past the
    ray's end. Unordered, and a ray may have several changes at one position."""
    axis, n = h.axis, shape[h.axis]
    across = tuple(d for a, d in enumerate(shape) if a != axis)
    if not len(h.key):
        return np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0, np.int8)
    where = np.unravel_index(h.key, shape)
    # The step of a crossing applies from the first voxel centre past it.
    ray = np.ravel_multi_index(tuple(w for a, w in enumerate(where) if a != axis), across)
    return _changes_along_rays(ray, where[axis] + 1, h.sign, n)


def _changes_along_rays(ray, position, sign, n):
    """`_vote_changes` from each crossing's ray, the position its step applies from (0..n) and its sign."""
    if not len(ray):
        return np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0, np.int8)
    # A ray along +axis entering through a face that faces -axis steps the winding up.
    order = np.argsort(ray * (n + 1) + position)
    ray, position = ray[order], position[order]
    step = -sign[order].astype(np.int64)

    first = np.flatnonzero(np.concatenate(([True], ray[1:] != ray[:-1])))
    count = np.diff(np.append(first, len(ray)))
    last = first + count - 1
    winding = np.cumsum(step)
    winding -= np.repeat(winding[first] - step[first], count)
    total = winding[last]
    # Counted from the far end the crossings are the same, referenced to the ray's total: on a ray whose
    # crossings sum to zero both ends agree. On a closed surface every full ray sums to zero however its
    # parts overlap; a ray that does not met faces wound against their neighbours (or a hole), and the
    # even-odd rule, which does not care about winding, decides it: the parity after each crossing,
    # against 1 from the start and against the ray's own parity from the end.
    parity = (np.arange(len(ray)) - np.repeat(first, count) + 1) & 1
    ray_parity = np.repeat(count & 1, count)
    consistent = np.repeat(total == 0, count)
    inside = winding != 0
    from_start = np.where(consistent, inside, parity == 1)
    from_end = np.where(consistent, inside, parity != ray_parity)
    vote = from_start.astype(np.int8) + from_end.astype(np.int8)
    # before its first crossing a ray is outside from the start, and from the end if its parity is even
    start = np.where(total == 0, 0, count & 1).astype(np.int8)
    before = np.empty_like(vote)
    before[1:] = vote[:-1]
    before[first] = start

    rays = ray[first]
    ray = np.concatenate((rays, ray, rays))
    position = np.concatenate((np.zeros(len(rays), np.int64), position, np.full(len(rays), n)))
    change = np.concatenate((start, vote - before, -vote[last]))
    keep = change != 0
    return ray[keep], position[keep], change[keep]


def _votes_along_memory(changes, shape) -> np.ndarray:
    """The votes of the rays along axis 2 (int8, the grid's shape): each ray is a run of memory, so the
    flat grid is a sequence of constant stretches between the changes."""
    ray, position, change = changes
    if not len(ray):
        return np.zeros(shape, np.int8)  # no ray meets a face (a box of a tile, say)
    flat = ray * shape[2] + position  # a ray's end is the next one's start
    order = np.argsort(flat)
    flat = flat[order]
    vote = np.cumsum(change[order], dtype=np.int64)
    last = np.flatnonzero(np.append(flat[1:] != flat[:-1], True))
    bounds = np.concatenate(([0], flat[last], [int(np.prod(shape))]))
    values = np.concatenate(([0], vote[last])).astype(np.int8)
    return np.repeat(values, np.diff(bounds)).reshape(shape)


def _add_votes_by_planes(total: np.ndarray, axis: int, changes) -> None:
    """Add the votes of the rays along `axis` to `total` a plane across the axis at a time: a running plane
    of votes takes each plane's changes and is added to it."""
    n = total.shape[axis]
    ray, position, change = changes
    order = np.argsort(position)
    ray, change = ray[order], change[order]
    bounds = np.searchsorted(position[order], np.arange(n + 1))
    running = np.zeros(tuple(d for a, d in enumerate(total.shape) if a != axis), dtype=np.int8)
    flat = running.reshape(-1)
    planes = np.moveaxis(total, axis, 0)
    for i in range(n):
        lo, hi = bounds[i], bounds[i + 1]
        if hi > lo:
            np.add.at(flat, ray[lo:hi], change[lo:hi])
        np.add(planes[i], running, out=planes[i])


def _changes(occupancy: np.ndarray, axis: int) -> np.ndarray:
    """Sorted flat grid indices of the voxels whose next neighbour along `axis` differs."""
    n0, n1, n2 = occupancy.shape
    lo = [slice(None)] * 3
    hi = [slice(None)] * 3
    lo[axis] = slice(0, -1)
    hi[axis] = slice(1, None)
    # In slabs of planes across axis 0 (2 MB): a comparison of the whole grid makes a grid-sized temporary
    # to fault in and read back.
    step = max(1, (1 << 21) // max(n1 * n2, 1))
    parts = [np.empty(0, dtype=np.int64)]
    for s in range(0, n0 - (axis == 0), step):
        if axis == 0:
            e = min(s + step, n0 - 1)
            differ = occupancy[s:e] != occupancy[s + 1:e + 1]
        else:
            slab = occupancy[s:s + step]
            differ = slab[tuple(lo)] != slab[tuple(hi)]
        idx = np.flatnonzero(differ)
        # from the flat index in the one-shorter array back to the full grid
        if axis == 1:
            idx += (idx // ((n1 - 1) * n2)) * n2
        elif axis == 2:
            idx += idx // (n2 - 1)
        parts.append(idx + s * n1 * n2)
    return np.concatenate(parts)


def _signed_distance(occupancy: np.ndarray, hits, threads: bool = True, bricks: bool = False):
    """The sub-voxel distance of solid's voxels: a float32 grid, or with `bricks` a :class:`BrickSdf` of the
    same values on the bricks the crossings reach."""
    # Per axis, the nearest crossing's 1/d^2 (max of 1/d^2 = min of d when a ray crosses several times
    # nearby), summed over the axes. This happens in slabs of planes across axis 0 that stay in the
    # cache: the maxima scattered over the whole grid spend most of their time waiting on memory.
    run = map_threads if threads else (lambda fn, items: list(map(fn, items)))
    axes = run(lambda h: _axis_inv2(occupancy, h), hits)
    near = [groups for groups, _ in axes]
    shape = occupancy.shape
    plane = occupancy[0].size
    if bricks:
        # a slab is one plane of bricks: its stored bricks are consecutive rows of the store
        step = BRICK
        table = _reached_bricks(shape, [(h.axis, below) for h, (_, below) in zip(hits, axes)])
        store = np.empty((int(table.max(initial=-1)) + 3, BRICK, BRICK, BRICK), dtype=np.float32)
        widest = int((table >= 0).sum(axis=(1, 2)).max(initial=0))
    else:
        step = max(1, (1 << 19) // max(plane, 1))  # planes in 2 MB of float32
        inv2 = np.empty(shape, dtype=np.float32)
    del axes
    edges = np.append(np.arange(0, len(occupancy), step), len(occupancy))
    # each group's rows in each slab
    rows = [[np.searchsorted(key, edges * plane) for key, _, _ in groups] for groups in near]

    def slabs(first):
        scratch = np.zeros(step * plane if not bricks else widest * BRICK**3, dtype=np.float32)
        for s in range(first, len(edges) - 1, 2 if threads else 1):
            if bricks:
                in_slab = table[s] >= 0
                if not in_slab.any():
                    continue
                slots = table[s][in_slab]
                out = store[slots[0]:slots[-1] + 1]

                def place(at, first_slot=int(slots[0]), s=s):
                    return _brick_positions(at, shape, table[s], first_slot)
                inside = _brick_occupancy(occupancy[edges[s]:edges[s + 1]], np.nonzero(in_slab))
            else:
                out = inv2[edges[s]:edges[s + 1]]
                start = edges[s] * plane

                def place(at, start=start):
                    return at - start
                inside = occupancy[edges[s]:edges[s + 1]]
            flat = out.reshape(-1)
            flat.fill(0)
            for axis, groups in enumerate(near):
                # the first axis' maxima are the sum so far; the others' are added to it
                target = flat if axis == 0 else scratch[:len(flat)]
                for (_, at, value), bounds in zip(groups, rows[axis]):
                    a, b = bounds[s], bounds[s + 1]
                    np.maximum.at(target, place(at[a:b].reshape(-1)), value[a:b].reshape(-1))
                if axis:
                    flat += target
                    target.fill(0)
            # No crossing within reach on any axis (inv2 == 0) ends up at the band like everything
            # beyond it.
            _distance_from_inv2(out, inside)

    run(slabs, range(2 if threads else 1))
    if bricks:
        # the bricks no crossing reaches read the band's value, of their occupancy's sign
        far = _distance_from_inv2(np.zeros(2, np.float32), np.array([False, True]))
        store[-2:] = far[:, None, None, None]
        # one voxel tells a far brick's occupancy (a brick with both holds a change)
        corner = occupancy[::BRICK, ::BRICK, ::BRICK]
        table[table < 0] = len(store) - 2 + corner[table < 0]
        return BrickSdf(table, store, occupancy)
    return inv2


def _distance_from_inv2(out: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """The summed 1/d² turned into the signed distance in place, clamped to the band (no crossing within
    reach, a sum of 0, reads the band as everything beyond it does)."""
    np.maximum(out, np.float32(1 / SDF_BAND**2), out=out)
    np.sqrt(out, out=out)
    np.divide(1.0, out, out=out)
    np.negative(out, out=out, where=inside)
    return out


def _reached_bricks(shape, changes) -> np.ndarray:
    """(bricks along each axis) int32: a row of the store for each brick some change's crossings reach (in
    C order, so a plane of bricks has consecutive rows), -1 elsewhere. changes: (axis, sorted flat indices
    of the voxels before a change along it)."""
    # the crossings reach _AXIS_REACH voxels either way along their axis: the change's brick and its
    # neighbours along the axis
    assert _AXIS_REACH <= BRICK
    n = tuple(-(-int(k) // BRICK) for k in shape)
    reached = np.zeros(n, dtype=bool)
    for axis, below in changes:
        marked = np.zeros(n, dtype=bool)
        cells = np.unravel_index(below, shape)
        marked[tuple(c >> 3 for c in cells)] = True
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(0, -1), slice(1, None)
        spread = marked.copy()
        spread[tuple(lo)] |= marked[tuple(hi)]
        spread[tuple(hi)] |= marked[tuple(lo)]
        reached |= spread
    table = np.full(n, -1, dtype=np.int32)
    table[reached] = np.arange(int(reached.sum()), dtype=np.int32)
    return table


def _brick_positions(at: np.ndarray, shape, table_plane: np.ndarray, first_slot: int) -> np.ndarray:
    """Flat grid indices (all in one plane of bricks) as flat indices into that plane's stored bricks."""
    # int32 throughout (a grid has fewer than 2**31 voxels, a plane's bricks far fewer): numpy divides
    # int32 by a scalar in vector registers, int64 one element at a time
    n1, n2 = np.int32(shape[1]), np.int32(shape[2])
    at = at.astype(np.int32)
    i = at // (n1 * n2)
    r = at - i * (n1 * n2)
    j = r // n2
    k = r - j * n2
    slot = table_plane.reshape(-1)[(j >> 3) * np.int32(table_plane.shape[1]) + (k >> 3)] - np.int32(first_slot)
    return ((slot * BRICK + (i & 7)) * BRICK + (j & 7)) * BRICK + (k & 7)


def _brick_occupancy(slab: np.ndarray, bricks) -> np.ndarray:
    """(len(bricks), 8, 8, 8) bool: the occupancy of the given bricks (their (j, k) in a plane of bricks)
    of a slab of at most 8 planes, False past the grid's edge."""
    m, n1, n2 = slab.shape
    whole = np.zeros((BRICK, -(-n1 // BRICK) * BRICK, -(-n2 // BRICK) * BRICK), dtype=bool)
    whole[:m, :n1, :n2] = slab
    per_brick = whole.reshape(BRICK, whole.shape[1] // BRICK, BRICK, whole.shape[2] // BRICK, BRICK)
    return per_brick.transpose(1, 3, 0, 2, 4)[bricks]


def _axis_inv2(occupancy: np.ndarray, h: _Hits):
    """The voxels within `_AXIS_REACH` of each change of occupancy along h.axis on its ray, and their
    float32 1/d^2 to it, as groups (key, at, value): at (flat indices) and value have a row per entry of
    key, sorted flat indices in the slab of the row's voxels. One voxel may be listed several times.
    Also the changes: the sorted flat indices of the voxels before each."""
    shape = occupancy.shape
    axis, n = h.axis, shape[h.axis]
    stride = (shape[1] * shape[2], shape[2], 1)[axis]
    below = _changes(occupancy, axis)
    frac = np.full(len(below), 0.5, dtype=np.float32)
    # Only crossings where the solid actually changes mark its surface: internal faces of overlapping
    # parts and pairs of crossings inside one voxel gap are not the boundary. Changes without a
    # crossing (decided by the vote at holes) keep the gap's midpoint.
    if len(h.key) and len(below):
        matched = np.zeros(len(below), dtype=bool)
        # A crossing on (or within rounding of) a voxel centre bounds the gap on either side of that
        # centre, and the vote may have put the change of occupancy in either; such crossings get a
        # second chance against the neighbouring gap, after the exact matches.
        low, high = h.frac < _ON_CENTRE, h.frac > 1 - _ON_CENTRE
        candidates = (
            (h.key, h.frac),
            (h.key[low] - stride, np.ones(low.sum(), np.float32)),
            (h.key[high] + stride, np.zeros(high.sum(), np.float32)),
        )
        for key, fr in candidates:
            pos = np.minimum(np.searchsorted(below, key), len(below) - 1)
            match = (below[pos] == key) & ~matched[pos]
            frac[pos[match]] = fr[match]
            matched[pos[match]] = True
    # Crossings are looked for well beyond the band: a grazing axis whose crossing lies outside the search
    # drops out of the sum and inflates the distance by 1/sqrt(1 - n_a^2); reach = 8 keeps that under 2%
    # at one voxel from the surface.
    reach = _AXIS_REACH
    # a centre exactly on the surface gets a tiny finite distance rather than 1/0
    down = np.maximum(frac, 1e-4)
    up = np.maximum(1 - frac, 1e-4)
    if axis == 0:
        # A ray along axis 0 crosses the slabs: one group per offset, each sorted, and past either end
        # of the ray is past the grid's.
        at, value = [], []
        for o in range(reach):
            at += [below - o * stride, below + (1 + o) * stride]
            value += [1 / (down + o) ** 2, 1 / (up + o) ** 2]
        return list(zip(at, at, value)), below
    # A ray along axis 1 or 2 lies in one plane: one group, a row per change, so the voxels come in the
    # order of the changes and stay near each other.
    o = np.arange(reach)
    at = below[:, None] + np.concatenate((-o * stride, (1 + o) * stride))
    value = np.empty(at.shape, dtype=np.float32)
    # float32 offsets: the same float32 sums as adding each offset on its own
    np.add(down[:, None], o.astype(np.float32), out=value[:, :reach])
    np.add(up[:, None], o.astype(np.float32), out=value[:, reach:])
    np.divide(1, np.square(value, out=value), out=value)
    coord = (below // stride) % n
    edge = np.flatnonzero((coord < reach - 1) | (coord + 1 + reach > n))
    if len(edge):
        # past the ends of the ray: a zero at the change itself instead, which changes no maximum
        c = coord[edge, None]
        beyond = np.concatenate((c - o < 0, c + 1 + o >= n), axis=1)
        at[edge] = np.where(beyond, below[edge, None], at[edge])
        value[edge] = np.where(beyond, np.float32(0), value[edge])
    # the slab of a row is the slab of its change
    return [(below, at, value)], below
