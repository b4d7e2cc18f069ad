"""Voxel volume -> watertight world-space triangle mesh, and the stone carried to its vertices.

The surface is the zero level set of one field, meshed by scikit-image's marching cubes:

* where the volume still equals the original solid, the original sub-voxel signed distance
  (``Voxels.sdf``), so untouched faces, edges and corners come back where they were;
* where voxels were removed, the bool volume blurred by a Gaussian of ``smoothing`` voxels, so weathered
  surfaces lose their stair-steps but keep their bumps and pits;
* the two are joined by the blur itself (see ``_blended_field``), and the surface never leaves the
  original solid.

Fields are negative inside, float32, and read only for their zero crossing.
"""
from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Optional, Sequence

import numpy as np
from scipy import ndimage
from skimage.measure import marching_cubes

from ..errors import WeatheringError, finite_number
from .grid import Grid
from .bricks import BRICK, brick_reduce, slab_rows
from .morphology import edt_squared, bounding_box
from ..parallel import THREADS, map_threads
from .sdf_bricks import BrickSdf, sdf_at
from .voxelise import SDF_BAND
from ..weathering.minerals import mineral_index


# Marching cubes treats exact zeros at corners as surface points shared by several edges; the resulting
# coincident vertices look like cracks to tools that merge by position. Nudging them inwards by a
# thousandth of a voxel keeps every vertex distinct.
_ZERO_NUDGE = 1e-3


def mesh_volume(volume, grid: Grid, *, original_sdf=None, smoothing: float = 1.0, normals: bool = False,
                original_inside=None):
    """Watertight, outward-wound mesh of a bool volume: (vertices (V, 3) float64 world, faces (F, 3) int32),
    and with ``normals`` also (V, 3) float32 outward unit normals (the field's gradient at each vertex).

    original_sdf: ``Voxels.sdf`` of the unweathered shape on the same grid; where the volume was not
    changed the surface follows it exactly. smoothing: Gaussian sigma in voxels for weathered surfaces
    (0 = raw voxel faces). original_inside: original_sdf < 0, if the caller has it (the voxeliser's
    occupancy is exactly that: its distance is never 0), which spares a pass and a grid.
    """
    vol = _check_volume(volume, grid, "volume")
    sigma = check_smoothing(smoothing)
    if not vol.any():
        raise WeatheringError("the volume is empty: nothing is left to mesh (weathering removed everything; "
                              "lower the radius or the number of iterations)")
    orig = None if original_sdf is None else _check_sdf(original_sdf, grid)
    was = None
    if orig is not None:
        was = _inside(orig) if original_inside is None else _check_volume(original_inside, grid,
                                                                          "original_inside")
    if orig is not None and vol.size >= CHUNKED_FROM:
        chunked = ChunkedMesh.of(vol, orig, was, sigma, grid)
        chunked = None if chunked is None else chunked.mesh(normals)
        if chunked is not None:
            return chunked
    # The surface lies within one cell of the solids' box (a blur never pushes it past a bounding plane),
    # so the padding the weathering needed costs the meshing nothing.
    reach = 1 + int(np.ceil(3 * sigma))
    # the box of vol | was is the union of their boxes: no grid-sized union is written
    box = bounding_box(vol, reach) if orig is None else _union_box(bounding_box(vol, reach), bounding_box(was, reach))
    if orig is None:
        field = _smoothed_indicator(vol[box], sigma)
    else:
        field = _blended_field(vol[box], orig[box], sigma, was[box])
    del was

    inside = _nudge(field)
    if not inside.any():
        # Every solid voxel sat on the surface (a slab about a voxel thick lying on a plane of voxel
        # centres), or the blur spread what weathering left thinner than zero: no level set to mesh.
        unchanged = orig is not None and np.array_equal(vol[box], orig[box] < 0)
        raise WeatheringError(
            "nothing is left to mesh: " + (
                "the stone is nowhere thicker than about a voxel, and its surface runs through the voxel "
                "centres it holds; raise the resolution, or give it thickness (Solidify)" if unchanged else
                "what is left is thinner than a voxel everywhere and the smoothing blurs it away; lower the "
                "smoothing (or the radius and iterations that wore it thin), or raise the resolution"))
    # A closed surface needs background all around; pad only when a caller's volume reaches the border.
    shift = np.array([b.start for b in box], dtype=np.float64)
    if _touches_border(field):
        field = np.pad(field, 1, mode="constant", constant_values=1.0)
        inside = np.pad(inside, 1, mode="constant", constant_values=False)
        shift -= 1
    # scikit-image's 'descent' winding (its default) is the one whose normals leave a solid that is
    # negative inside, checked by the signed-volume tests.
    verts, faces, inward, _ = marching_cubes(field, level=0.0, gradient_direction="descent",
                                             allow_degenerate=True, mask=_surface_cells(inside))
    vertices = (verts.astype(np.float64) + shift) * grid.voxel_size + np.asarray(grid.origin)
    faces = faces.astype(np.int32, copy=False)
    if normals:
        # with 'descent' scikit-image's normals point into the solid
        return vertices, faces, np.negative(inward, out=inward)
    return vertices, faces


def _check_volume(volume, grid: Grid, name: str) -> np.ndarray:
    vol = np.asarray(volume)
    if vol.shape != tuple(grid.shape):
        raise WeatheringError(f"{name} has shape {vol.shape} but the grid is {tuple(grid.shape)}")
    if vol.dtype != bool:
        raise WeatheringError(f"{name} must be a bool volume (True = stone), got dtype {vol.dtype}")
    return vol


def _check_sdf(sdf, grid: Grid):
    """The original's distance as float32: an array, or a BrickSdf kept as it is (read by boxes and points)."""
    if isinstance(sdf, BrickSdf):
        if sdf.shape != tuple(grid.shape):
            raise WeatheringError(f"original_sdf has shape {sdf.shape} but the grid is {tuple(grid.shape)}")
        return sdf
    arr = np.asarray(sdf)
    if arr.shape != tuple(grid.shape):
        raise WeatheringError(f"original_sdf has shape {arr.shape} but the grid is {tuple(grid.shape)}; pass "
                              "the Voxels.sdf from the voxelisation that made this grid")
    if not np.issubdtype(arr.dtype, np.floating):
        raise WeatheringError(f"original_sdf must be a float signed distance, got dtype {arr.dtype}")
    return arr.astype(np.float32, copy=False)


def check_smoothing(smoothing) -> float:
    """The Gaussian sigma in voxels, refused unless a finite number ≥ 0."""
    return finite_number("smoothing (voxels)", smoothing, minimum=0)


def _smoothed_indicator(vol: np.ndarray, sigma: float) -> np.ndarray:
    """-0.5 inside, +0.5 outside, blurred."""
    field = np.where(vol, np.float32(-0.5), np.float32(0.5))
    if sigma > 0:
        field = _blur(field, sigma, "nearest")
    return field


def _blended_field(vol: np.ndarray, orig: np.ndarray, sigma: float, was=None) -> np.ndarray:
    """The original's distance as a soft indicator, plus the blurred difference to the new volume.

    0.5 * clip(sdf, -1, 1) runs from -0.5 inside to +0.5 outside like the bool indicator, but crosses zero
    exactly on the original surface (the two corners of a cell edge the surface cuts are never more than
    one voxel of distance apart, so the clip never touches them). Adding the Gaussian-blurred change
    (+1 removed, -1 added) turns it into the smoothed indicator of the new volume wherever the change is
    wider than the blur, leaves it bit-for-bit alone farther than the blur's reach from any change, and
    fades smoothly in between.
    """
    field = np.empty(orig.shape, np.float32)

    def soft(a, b):
        np.clip(orig[a:b], -1.0, 1.0, out=field[a:b])
        field[a:b] *= np.float32(0.5)

    _in_slabs(soft, field)
    if was is None:
        was = _below_zero(orig)
    index = _changed(vol, was)
    if not len(index):
        return field
    # +1 removed, -1 added (a weathered volume has no added voxels, but a caller's may)
    change = np.where(was[np.unravel_index(index, was.shape)], np.float32(1), np.float32(-1))
    any_added = bool(change.min() < 0)
    blurred = (index, change) if sigma == 0 else _blur_sparse(index, change, field.shape, sigma)
    if blurred is None:
        _add_dense_blur(field, index, change, sigma, any_added)
        return field
    index, change = blurred
    flat = field.reshape(-1)
    value = flat[index] + change
    if any_added:
        # never outside the original, even where a caller's volume grew
        np.maximum(value, flat[index], out=value)
    flat[index] = value
    return field


def _inside(orig) -> np.ndarray:
    """orig < 0: a BrickSdf's occupancy, which is exactly that (the voxeliser's distance is never 0)."""
    return orig.occupancy if isinstance(orig, BrickSdf) else _below_zero(orig)


def _below_zero(field: np.ndarray) -> np.ndarray:
    """field < 0, in slabs on every thread."""
    out = np.empty(field.shape, bool)
    _in_slabs(lambda a, b: np.less(field[a:b], 0, out=out[a:b]), field)
    return out


def _union_box(a, b):
    """The smallest box holding both boxes (``bounding_box``'s slices, either None where empty)."""
    if a is None or b is None:
        return b if a is None else a
    return tuple(slice(min(x.start, y.start), max(x.stop, y.stop)) for x, y in zip(a, b))


def _changed(vol: np.ndarray, was: np.ndarray) -> np.ndarray:
    """np.flatnonzero(vol != was), in slabs along axis 0 on every thread (the same sorted indices)."""
    n = len(vol)
    plane = int(np.prod(vol.shape[1:]))
    cuts = np.linspace(0, n, min(n, 4 * THREADS) + 1).astype(int) if n else np.zeros(1, int)
    parts = map_threads(lambda k: np.flatnonzero(vol[cuts[k]:cuts[k + 1]] != was[cuts[k]:cuts[k + 1]]) + cuts[k] * plane,
                        range(len(cuts) - 1))
    return np.concatenate(parts) if parts else np.zeros(0, np.int64)


def _add_dense_blur(field: np.ndarray, index: np.ndarray, change: np.ndarray, sigma: float, any_added: bool):
    """_blended_field's blurred change for a change too large to blur sparsely, on its bounding box."""
    delta = np.zeros(field.shape, np.float32)
    delta.reshape(-1)[index] = change
    box = bounding_box(delta != 0, int(np.ceil(3 * sigma)))  # the blur's reach (truncate=3 below)
    delta = _blur(delta[box], sigma, "constant")
    floor = field[box].copy() if any_added else None
    field[box] += delta
    if floor is not None:
        np.maximum(field[box], floor, out=field[box])


#: The sparse blur gives up (for the dense one) past this many voxels per voxel of the box: its index and
#: value arrays cost about as much memory per voxel they hold as the dense blur's scratch per voxel of box.
_SPARSE_LIMIT = 1 / 8

#: scipy filters a 1-d array through a line buffer as long as the array, which falls out of cache; the packed
#: runs are filtered as rows of this many voxels (each with its neighbours' voxels within reach).
_PACKED_ROW = 4096


def _blur_sparse(index: np.ndarray, value: np.ndarray, shape, sigma: float):
    """The Gaussian blur (truncated at 3 sigma, zero beyond the array) of a volume that is zero but at the
    flat indices ``index``: (sorted flat indices, float32 values) of every voxel within its reach,
    bit-identical to ``ndimage.gaussian_filter(volume, sigma, mode="constant", truncate=3.0)`` there (zero
    elsewhere). None where that many voxels would cost more than the dense blur (or not fit the keys).

    scipy blurs axis by axis, each voxel's 1-d pass summing its own line's voxels within the kernel's reach,
    in a fixed order, into float32. So each pass here packs, line by line, the runs of voxels within reach
    of a nonzero one into one 1-d array (a run starts and ends with `reach` zeros, so no window sees another
    run's voxels, just zeros as in the volume) and filters that: every voxel sums the same values in the
    same order as in the volume.
    """
    reach = int(3.0 * sigma + 0.5)  # scipy's kernel radius for truncate=3
    n0, n1, n2 = (int(n) for n in shape)
    # A pass's key is (line, position) with the position fastest; each line has room for the reach beyond
    # both ends and one key more, so runs never join across lines.
    spans = [n + 2 * reach + 1 for n in (n0, n1, n2)]
    size = n0 * n1 * n2
    if max(size // n * s for n, s in zip((n0, n1, n2), spans)) >= 2 ** 31:
        return None  # the keys must fit 31 bits to be sorted with the values below
    limit = max(1024, int(_SPARSE_LIMIT * size))
    i, jk = np.divmod(index, n1 * n2)
    key = jk * spans[0] + i + reach
    value = np.asarray(value, dtype=np.float32)
    for axis in range(3):
        # The values ride in the low bits, sorting with their keys (a plain sort is much faster than argsort).
        both = (key << 32) | value.view(np.uint32)
        both.sort()
        key = both >> 32
        value = both.astype(np.uint32).view(np.float32)
        del both
        starts = np.flatnonzero(np.diff(key) > 2 * reach + 1) + 1
        bounds = np.concatenate(([0], starts, [len(key)]))
        first = key[bounds[:-1]] - reach  # each run's first key, `reach` before its first nonzero voxel
        length = key[bounds[1:] - 1] + reach + 1 - first
        offset = np.cumsum(length) - length  # where each run starts in the packed array
        total = int(offset[-1] + length[-1])
        if total > limit:
            return None
        rows = -(-total // _PACKED_ROW)
        packed = np.zeros(rows * _PACKED_ROW + 2 * reach, np.float32)
        packed[key - np.repeat(first - offset - reach, np.diff(bounds))] = value
        windows = np.lib.stride_tricks.sliding_window_view(packed, _PACKED_ROW + 2 * reach)[::_PACKED_ROW]
        blurred = ndimage.gaussian_filter1d(windows, sigma, axis=1, mode="constant", truncate=3.0)
        value = blurred[:, reach:reach + _PACKED_ROW].reshape(-1)[:total]
        del packed, windows, blurred
        # Along a run only this pass's axis varies, so the next pass's key (or, after the last, the flat
        # index) is the run's first plus a fixed stride per voxel.
        line, start = np.divmod(first, spans[axis])
        start -= reach
        if axis == 0:
            j, k = np.divmod(line, n2)
            stride = n2 * spans[1]
            base = start * stride + k * spans[1] + j + reach
        elif axis == 1:
            i, k = np.divmod(line, n2)
            stride = spans[2]
            base = (i * n1 + start) * stride + k + reach
        else:
            stride = 1
            base = line * n2 + start
        key = np.repeat(base - offset * stride, length) + np.arange(total) * stride
        n = (n0, n1, n2)[axis]
        if np.any((start < 0) | (start + length > n)):
            pos = np.repeat(start - offset, length) + np.arange(total)
            within = (pos >= 0) & (pos < n)
            key, value = key[within], value[within]
    return key, value


def _blur(volume: np.ndarray, sigma: float, mode: str) -> np.ndarray:
    """Gaussian blur (truncated at 3 sigma) of `volume` in place, in slabs along axis 0 on every thread,
    bit-identical to one call: each slab carries its neighbours' voxels within the kernel's reach, and
    the passes along the other axes never mix slabs."""
    reach = int(3.0 * sigma + 0.5)  # scipy's kernel radius for truncate=3
    n = volume.shape[0]
    cuts = np.linspace(0, n, min(THREADS, max(1, n // (4 * reach + 1))) + 1).astype(int)

    def slab(k):
        a, b = cuts[k], cuts[k + 1]
        lo, hi = max(0, a - reach), min(n, b + reach)
        # The border rule applies at the array's own ends, which are the slabs' ends there too.
        return ndimage.gaussian_filter(volume[lo:hi], sigma, mode=mode, truncate=3.0)[a - lo:b - lo]

    pieces = map_threads(slab, range(len(cuts) - 1))
    # every slab has read its halo by now, so the blurred slabs can go back into the input
    for k, piece in enumerate(pieces):
        volume[cuts[k]:cuts[k + 1]] = piece
    return volume


def _distance_to(mask: np.ndarray) -> np.ndarray:
    """Euclidean distance in voxels from every voxel to the nearest True voxel of mask, float32."""
    return np.sqrt(edt_squared(~mask, black_border=False))


def _mixed_cells(inside: np.ndarray) -> np.ndarray:
    """Cells (indexed by their lowest corner, one fewer along each axis) whose eight corners are not all on
    one side."""
    # Some corner inside and not every corner inside, reduced over the cell's 2x2x2 corners axis by axis.
    some, every = inside[:-1] | inside[1:], inside[:-1] & inside[1:]
    some, every = some[:, :-1] | some[:, 1:], every[:, :-1] & every[:, 1:]
    mixed = some[:, :, :-1] | some[:, :, 1:]
    mixed &= ~(every[:, :, :-1] & every[:, :, 1:])
    return mixed


def _surface_cells(inside: np.ndarray) -> np.ndarray:
    """Where marching cubes must look: the cells whose eight corners are not all on one side.

    The stone fills a fraction of its box, so skipping the rest halves the meshing. scikit-image reads
    a cell's mask at its far corner (index + 1); the mask is set at both corners of every such cell so it
    holds whichever corner a version reads (a test checks the result equals the unmasked one).
    """
    mask = np.zeros(inside.shape, dtype=bool)
    n = len(inside)

    def rows(a, b):
        # rows a..b-1 of the mask: the lowest corners of cells a..b-1, the far corners of cells a-1..b-2
        lo, hi = max(a - 1, 0), min(b, n - 1)
        if hi <= lo:
            return
        mixed = _mixed_cells(inside[lo:hi + 1])
        mask[a:hi, :-1, :-1] = mixed[a - lo:]
        top = min(b - 1, hi)
        mask[lo + 1:top + 1, 1:, 1:] |= mixed[:top - lo]

    _in_slabs(rows, inside)
    return mask


def _nudge(field: np.ndarray) -> np.ndarray:
    """Moves the field's near-zeros to +_ZERO_NUDGE in place; returns where it is negative (inside)."""
    inside = np.empty(field.shape, dtype=bool)
    nudge = np.float32(_ZERO_NUDGE)

    def rows(a, b):
        f = field[a:b]
        np.copyto(f, nudge, where=np.abs(f) < nudge)
        np.less(f, 0, out=inside[a:b])

    _in_slabs(rows, field)
    return inside


#: Voxels per slab of _in_slabs: its few temporaries stay in a core's cache.
_SLAB_VOXELS = 1 << 18


def _in_slabs(fn, volume: np.ndarray):
    """fn(a, b) for slabs a:b of rows along axis 0 that cover the volume, on every thread.

    Whole-box numpy passes each stream the box through memory; a slab's chain of them mostly stays in
    cache, and numpy releases the GIL, so the slabs also share the cores."""
    n = len(volume)
    rows = max(1, _SLAB_VOXELS // max(1, volume[0].size)) if n else 1
    cuts = list(range(0, n, rows)) + [n]
    map_threads(lambda k: fn(cuts[k], cuts[k + 1]), range(len(cuts) - 1))


def mesh_cells(volume, original_sdf, smoothing: float, lo, hi, *, was=None):
    """The part of :func:`mesh_volume` that the cells lo <= c < hi (by lowest corner, array indices) make,
    for a tile of a larger volume: (vertices (V, 3) array indices, float64 holding scikit-image's float32
    values, faces (F, 3) int32, outward normals (V, 3) float32). Identical to mesh_volume's vertices, faces
    and normals in those cells when the arrays reach ``MESH_REACH + ceil(3 * smoothing)`` voxels beyond
    them on every side (or the volume's border, where there is no surface): the field there is the same
    blur of the same voxels. Empty arrays where no surface crosses the cells. was: original_sdf < 0, if the
    caller has it."""
    vol = np.asarray(volume, dtype=bool)
    orig = np.asarray(original_sdf, dtype=np.float32)
    sigma = check_smoothing(smoothing)
    lo = np.maximum(np.asarray(lo, dtype=np.int64), 0)
    hi = np.minimum(np.asarray(hi, dtype=np.int64), np.asarray(vol.shape) - 1)
    empty = (np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros((0, 3), np.float32))
    if np.any(hi <= lo):
        return empty
    field = _blended_field(vol, orig, sigma, was)
    # scikit-image sums a vertex's normal over the cells around its edge, from central differences at
    # their corners: the ring of cells around these and one corner more are read for the normals.
    s_lo = np.maximum(lo - 2, 0)
    s_hi = np.minimum(hi + 3, vol.shape)
    f = field[tuple(slice(a, b) for a, b in zip(s_lo, s_hi))]
    del field
    np.copyto(f, np.float32(_ZERO_NUDGE), where=(f < _ZERO_NUDGE) & (f > -_ZERO_NUDGE))
    mixed = _mixed_cells(f < 0)

    def march(c_lo, c_hi):
        cells = tuple(slice(max(a, 0), b) for a, b in zip(c_lo - s_lo, c_hi - s_lo))
        wanted = np.zeros(mixed.shape, dtype=bool)
        wanted[cells] = mixed[cells]
        box = bounding_box(wanted)
        if box is None:
            return None
        # Only the box of the wanted cells is marched (scikit-image visits every cell of what it is given),
        # with the corners around it their normals' differences read.
        b_lo = np.array([max(b.start - 2, 0) for b in box])
        b_hi = np.minimum([b.stop + 3 for b in box], f.shape)
        sub = f[tuple(slice(a, b) for a, b in zip(b_lo, b_hi))]
        # The mask is read at one corner of each cell (which one depends on scikit-image's version).
        mask = np.zeros(sub.shape, dtype=bool)
        k = _mask_corner()
        n = np.array(sub.shape) - 1
        mask[k:k + n[0], k:k + n[1], k:k + n[2]] = wanted[tuple(slice(a, a + c) for a, c in zip(b_lo, n))]
        verts, faces_, normals_, _ = marching_cubes(sub, level=0.0, gradient_direction="descent",
                                                    allow_degenerate=True, mask=mask)
        return verts.astype(np.float64) + b_lo, faces_, normals_  # exact: small whole numbers added

    # One march over the cells and a ring more: its vertices on our cells' edges have their complete
    # normals, and a cell's triangles depend on its own corners only, so ours are the ones whose centroid
    # lies in our cells (the nudge keeps every vertex strictly inside its edge, so the centroid strictly
    # inside its cell).
    ring = march(lo - 1, hi + 1)
    if ring is None:
        return empty
    r_verts, r_faces, r_normals = ring[0], ring[1], ring[2]
    cell = np.floor(r_verts[r_faces].mean(axis=1)) + s_lo
    faces = r_faces[np.all((cell >= lo) & (cell < hi), axis=1)]
    if not len(faces):
        return empty
    # the vertices the kept faces use, in their order, and the faces renumbered to them (np.unique's
    # sorted values and inverse, without its sort)
    kept = np.zeros(len(r_verts), bool)
    kept[faces] = True
    used = np.flatnonzero(kept)
    faces = (np.cumsum(kept, dtype=np.int32) - np.int32(1))[faces]
    verts = r_verts[used] + s_lo  # exact: small whole numbers added in float64
    inward = r_normals[used]
    return verts, faces, np.negative(inward, out=inward)


#: Voxels beyond a tile's cells whose field mesh_cells reads (its normals' ring of cells and differences).
MESH_REACH = 3

#: From this many voxels a volume is meshed in chunks of CHUNK³ cells, only those its surface may cross.
CHUNKED_FROM = 1 << 24
CHUNK = 96


def mesh_chunks(volume, grid: Grid, *, original_sdf, smoothing: float = 1.0, original_inside=None):
    """``mesh_volume``'s surface of a big volume (from ``CHUNKED_FROM`` voxels, with an original) as a
    ``ChunkedMesh``, whose ``mesh()`` welds it and whose ``again(volume)`` meshes a volume differing from this
    one in places only where it differs; None where mesh_volume meshes the volume in one march (small, no
    original, the stone at the grid's border, or no chunk holding a surface)."""
    vol = _check_volume(volume, grid, "volume")
    if vol.size < CHUNKED_FROM or original_sdf is None:
        return None
    orig = _check_sdf(original_sdf, grid)
    was = _inside(orig) if original_inside is None else _check_volume(original_inside, grid, "original_inside")
    return ChunkedMesh.of(vol, orig, was, check_smoothing(smoothing), grid)


class ChunkedMesh:
    """mesh_volume's surface (vertices, faces, normals) from ``mesh_cells`` on the chunks of cells it may
    cross, welded on the lattice edges.

    A chunk is skipped where the volume and the original are both all stone, or both all air, over its
    cells' corners and e = max(1, the blur's reach) voxels more: no change is blurred into it, and each
    corner's 26 neighbours agree with it, so the original's distance there is at least 1/√3 (every crossing
    on its axes is a voxel or more away), the field's magnitude at least 0.29, far past the nudge, and of
    one sign: no cell changes side. Told at brick level, from the bricks' any and all.

    The same vertices as one march over the box up to float32 rounding (a vertex is the corner's index plus
    its fraction, in float32, from the chunk's region here, from the box there: within 1e-4 voxel), the
    same faces and normals; vertices in the order of their lattice edges, faces chunk by chunk. A chunk's
    piece depends on the voxels of its region alone (its cells and ``MESH_REACH`` + the blur's reach more),
    so ``again`` keeps every piece whose region the change does not reach: the pieces, and so the mesh, are
    those of meshing the new volume afresh."""

    def __init__(self, vol, orig, was, sigma: float, grid: Grid, pieces: dict):
        self.vol, self.orig, self.was, self.sigma, self.grid = vol, orig, was, sigma, grid
        self.pieces = pieces  # {a chunk's lowest cell: (vertices, faces, normals, lattice edge keys)}

    @classmethod
    def of(cls, vol, orig, was, sigma: float, grid: Grid, *, before=None, changed=None):
        """The volume's pieces (None where it reaches the grid's border: mesh_volume closes it with a padding
        the chunks do not have); those of `before` kept where `changed` (a brick grid) is False over a
        chunk's region."""
        if any((np.take(a, i, axis=k)).any() for a in (vol, was) for k in range(3) for i in (0, -1)):
            return None
        wanted = _wanted_chunks(vol, was, sigma)
        shape = np.asarray(vol.shape, np.int64)
        m = MESH_REACH + int(np.ceil(3 * sigma))
        keys = [tuple(int(x) for x in lo) for lo, _ in wanted]
        kept, todo = {}, []
        for key, (lo, hi) in zip(keys, wanted):
            if before is not None and key in before.pieces:
                r_lo = np.maximum(lo - m, 0) // BRICK
                r_hi = -(-np.minimum(hi + m, shape) // BRICK)
                if not changed[tuple(slice(a, b) for a, b in zip(r_lo, r_hi))].any():
                    kept[key] = before.pieces[key]
                    continue
            todo.append((key, (lo, hi)))

        def chunk(bounds):
            lo, hi = bounds
            r_lo = np.maximum(lo - m, 0)
            r_hi = np.minimum(hi + m, shape)
            region = tuple(slice(a, b) for a, b in zip(r_lo, r_hi))
            verts, faces, normals = mesh_cells(vol[region], orig[region], sigma, lo - r_lo, hi - r_lo,
                                               was=was[region])
            verts += r_lo
            # each chunk's lattice edges on its own thread: the weld after them runs on one
            return verts, faces, normals, lattice_edge_keys(verts, shape)

        for (key, _), piece in zip(todo, map_threads(chunk, [bounds for _, bounds in todo])):
            kept[key] = piece
        # in the chunks' order (np.ndindex's), as a fresh march lists them
        pieces = {key: kept[key] for key in keys}
        return cls(vol, orig, was, sigma, grid, pieces)

    def again(self, volume) -> Optional["ChunkedMesh"]:
        """The ChunkedMesh of `volume` (on the same grid, with the same original), its pieces meshed again
        only where it differs from this one's volume."""
        vol = _check_volume(volume, self.grid, "volume")
        return ChunkedMesh.of(vol, self.orig, self.was, self.sigma, self.grid, before=self,
                              changed=_changed_bricks(vol, self.vol))

    def mesh(self, normals: bool = True):
        """(vertices (V, 3) float64 world, faces (F, 3) int32[, normals (V, 3) float32]) as mesh_volume gives
        them; None where no chunk holds a surface (mesh_volume's one march then says why)."""
        parts = [p for p in self.pieces.values() if len(p[1])]
        if not parts:
            return None
        first, faces = weld_on_edges(np.concatenate([p[3] for p in parts]), [p[1] for p in parts],
                                     [len(p[0]) for p in parts])
        index = np.concatenate([p[0] for p in parts])
        vertices = index[first] * self.grid.voxel_size + np.asarray(self.grid.origin)
        if not normals:
            return vertices, faces
        return vertices, faces, np.concatenate([p[2] for p in parts])[first]


def _wanted_chunks(vol: np.ndarray, was: np.ndarray, sigma: float) -> list:
    """The (lo, hi) cells of the chunks the surface may cross (``ChunkedMesh``'s rule), in np.ndindex order."""
    blur = int(3.0 * sigma + 0.5) if sigma > 0 else 0  # scipy's kernel radius for truncate=3
    e = max(1, blur)
    stone = brick_reduce(vol, np.logical_and) & brick_reduce(was, np.logical_and)
    air = ~brick_reduce(vol, np.logical_or) & ~brick_reduce(was, np.logical_or)
    mixed = ~(stone | air)
    shape = np.asarray(vol.shape, np.int64)
    counts = -(-(shape - 1) // CHUNK)  # cells run to one fewer than the voxels along each axis
    wanted = []
    for c in np.ndindex(*counts):
        lo = np.asarray(c, np.int64) * CHUNK
        hi = np.minimum(lo + CHUNK, shape - 1)
        b = tuple(slice(max(0, int(a - e) // BRICK), min(n, int(z + e) // BRICK + 1))
                  for a, z, n in zip(lo, hi, stone.shape))
        if mixed[b].any() or (stone[b].any() and air[b].any()):
            wanted.append((lo, hi))
    return wanted


def _changed_bricks(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(bricks along each axis) bool: the bricks where two bool volumes differ, in slabs of whole bricks on
    every thread (no grid-sized difference is written)."""
    n = len(a)
    rows = slab_rows(n)
    parts = map_threads(lambda lo: brick_reduce(np.not_equal(a[lo:lo + rows], b[lo:lo + rows]), np.logical_or),
                        range(0, n, rows))
    return np.concatenate(parts)


def weld_on_edges(keys: np.ndarray, faces: Sequence[np.ndarray], counts: Sequence[int]):
    """One mesh from pieces whose vertices are named by their lattice edges (`keys`, the pieces' vertices'
    ``lattice_edge_keys`` one piece after another, `counts` a piece): (the index of each welded vertex's
    first copy, the pieces' faces re-indexed to the welded vertices, int32). Both pieces sharing an edge
    give its vertex from the same two field values."""
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1).astype(np.int32)
    offsets = np.cumsum([0] + list(counts))
    # written piece by piece into the one array (a concatenation would hold every piece's copy as well)
    out = np.empty((sum(len(f) for f in faces), 3), np.int32)
    at = 0
    for f, o in zip(faces, offsets):
        out[at:at + len(f)] = inverse[f + o]
        at += len(f)
    return first, out


def lattice_edge_keys(index: np.ndarray, shape) -> np.ndarray:
    """The lattice edge each marching-cubes vertex lies on, as one integer (its lower corner and axis):
    vertices are (V, 3) array indices, two of each whole, one strictly between two lattice points (the
    farthest from a whole number, so indices read back from world coordinates name their edges too)."""
    whole = np.rint(index)
    axis = np.argmax(np.abs(index - whole), axis=1)
    corner = whole.astype(np.int64)
    rows = np.arange(len(corner))
    corner[rows, axis] = np.floor(index[rows, axis]).astype(np.int64)
    n = np.asarray(shape, np.int64)
    return ((corner[:, 0] * n[1] + corner[:, 1]) * n[2] + corner[:, 2]) * 3 + axis


_MASK_CORNER = []


def _mask_corner() -> int:
    """0 if scikit-image marches cell c where mask[c] is set, 1 if where mask[c + 1] is (found once)."""
    if not _MASK_CORNER:
        f = np.ones((4, 4, 4), np.float32)
        f[1, 1, 1] = -1.0  # the surface crosses the cells 0 and 1 along each axis
        m = np.zeros(f.shape, bool)
        m[1, 1, 1] = True
        verts = marching_cubes(f, 0.0, mask=m)[0]
        _MASK_CORNER.append(0 if len(verts) and verts.min() >= 1 else 1)
    return _MASK_CORNER[0]


def _touches_border(field: np.ndarray) -> bool:
    return any((np.take(field, i, axis=a) <= 0).any() for a in range(3) for i in (0, -1))


# --------------------------------------------------------------------------------------------------
# Surface attributes


def surface_attributes(vertices, grid: Grid, material, minerals: Sequence, original_sdf, *, faces=None,
                       normals=None, distance=None, distance_limit=None, wider_distance=None):
    """Per-vertex (mineral_index (V,) int32, depth (V,) float32 world units).

    material: the material volume on ``grid``, or a ``core.material.field.MaterialField`` on it, whose ``at`` reads
    only the voxels the surface needs. minerals: the ``core.weathering.minerals.Mineral`` table. distance:
    ``squared_distance_to_background`` of the original solid (``original_sdf < 0``) if the caller has it,
    for depths beyond the stored band; otherwise it is computed here. distance_limit: `distance` is exact
    only up to it (limit + 1 on every voxel farther in, as ``core.weathering.band.band_distance`` gives it);
    if a depth would read a voxel so clipped, ``wider_distance()`` (the grid's distance exact further) is read
    instead, so the depth is what the wider distance gives, bit for bit, while the narrow one usually serves.

    mineral_index: the mineral whose interval [lower, upper) holds the material value at the vertex (the
    topmost interval includes its upper bound; values outside every interval take the nearest one).
    With ``normals`` (outward, unit; as ``mesh_volume(normals=True)`` gives) or ``faces`` (normals from
    the faces) the material is read one voxel inwards along the vertex normal, so the reported grain is
    the exposed stone rather than the air in front of it; without either, at the nearest voxel.
    depth: how far the surface receded from the original, 0 on untouched surface, positive in hollows.
    """
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise WeatheringError(f"vertices must have shape (V, 3), got {v.shape}")
    if hasattr(material, "at"):
        at = material.at
    else:
        mat = np.asarray(material)
        if mat.shape != tuple(grid.shape):
            raise WeatheringError(f"material has shape {mat.shape} but the grid is {tuple(grid.shape)}")

        def at(cells):
            return mat[cells[:, 0], cells[:, 1], cells[:, 2]]
    if distance is not None and np.shape(distance) != tuple(grid.shape):
        raise WeatheringError(f"distance has shape {np.shape(distance)} but the grid is {tuple(grid.shape)}")
    orig = _check_sdf(original_sdf, grid)
    idx = grid.voxel_index(v)
    probe = idx
    if normals is None and faces is not None:
        normals = _vertex_normals(v, faces)
    if normals is not None:
        normals = np.asarray(normals)
        if normals.shape != v.shape:
            raise WeatheringError(f"normals must be one per vertex, shape {v.shape}, got {normals.shape}")
        # One voxel in, the nearest centre (at most sqrt(3)/2 away) is inside a locally flat surface,
        # and smoothed pits, whose surface floats up to half a voxel into the air, still read stone.
        probe = idx - normals
    cell = np.clip(np.rint(probe).astype(np.int64), 0, np.asarray(grid.shape) - 1)
    del probe

    def minerals_at():
        # Neighbouring vertices share probe voxels: each is looked up once.
        lin, back = np.unique(np.ravel_multi_index(tuple(cell.T), grid.shape), return_inverse=True)
        cells = np.stack(np.unravel_index(lin, grid.shape), axis=1)
        return mineral_index(np.asarray(at(cells))[back], minerals, nearest=True)

    # The material's lookup and the depth read different things, and much of each holds the GIL (the
    # grains' Python, the sort): side by side they share the cores.
    with ThreadPoolExecutor(max_workers=1) as pool:
        index = pool.submit(minerals_at)
        depth = -sdf_at(orig, idx)
        deep = depth > SDF_BAND - 0.5
        if deep.any():
            depth[deep] = np.maximum(depth[deep], _depth_beyond_band(orig, idx[deep], distance, distance_limit,
                                                                     wider_distance))
        depth = np.maximum(depth, 0.0) * grid.voxel_size
        index = index.result()
    return index.astype(np.int32), depth.astype(np.float32)


def _depth_beyond_band(orig: np.ndarray, points: np.ndarray, distance=None, limit=None, wider=None) -> np.ndarray:
    """Depth in voxels below the original surface of index-space points deeper than the stored band.

    The distance e to the nearest outside voxel centre y overshoots the surface by y's own (sub-voxel,
    stored) distance outside, so e - sdf(y) is exact for a plane; y is found along the gradient of e.
    distance: the squared e on the whole grid, if known; limit, wider: as ``surface_attributes``'
    distance_limit and wider_distance.

    With a distance the points go in groups, one per DEPTH_GROUP³ block of the grid, each reading e on its
    own box: a point's value is its eight corners and its fractions (the same whatever box holds them, the
    boxes reaching two voxels past their points and clipped only at the grid's edges, as one box would be),
    and e, its square root, is then taken over those boxes, not over the box of every hollow on the stone.
    """
    if distance is None:
        # Past the original's box plus one layer every voxel is outside, so the transform needs no more.
        box = bounding_box(_inside(orig), 1)
        return _depth_in_box(orig, points, _distance_to(orig[box] >= 0), box, None, None, False)
    if wider is not None:
        wide, asked, lock = [], wider, threading.Lock()

        def wider():  # one grid for every group that needs it
            with lock:
                if not wide:
                    wide.append(asked())
            return wide[0]
    block = np.floor(points / DEPTH_GROUP).astype(np.int64)
    group = (block[:, 0] * (1 << 20) + block[:, 1]) * (1 << 20) + block[:, 2]
    order = np.argsort(group, kind="stable")
    cuts = np.flatnonzero(np.diff(group[order])) + 1
    out = np.empty(len(points))

    def depth_of(rows):
        p = points[rows]
        # e is read within a voxel of the points only (the step to y reads the sdf instead).
        lo = np.maximum(np.floor(p.min(axis=0)).astype(int) - 2, 0)
        hi = np.minimum(np.ceil(p.max(axis=0)).astype(int) + 3, orig.shape)
        box = tuple(slice(a, b) for a, b in zip(lo, hi))
        # the band's distance is uint8 or uint16: a view, not a float32 grid
        out[rows] = _depth_in_box(orig, p, np.asarray(distance)[box], box, limit, wider, True)

    map_threads(depth_of, np.split(order, cuts))  # each group writes its own rows
    return out


#: Points whose depth reads the distance together: those in one block of this many voxels a side.
DEPTH_GROUP = 64


def _depth_in_box(orig, points, outside, box, limit, wider, squared) -> np.ndarray:
    """``_depth_beyond_band`` for points whose reads lie in `box`, where `outside` holds e (squared: e²)."""
    local = points - np.array([b.start for b in box], dtype=np.float64)
    steps = []
    for a in range(3):
        step = np.zeros(3)
        step[a] = 0.5
        steps.append(step)
    # every point e and its gradient read, each interpolated from the corners around it
    reads = [local] + [local + sign * step for step in steps for sign in (-1.0, 1.0)]
    if limit is not None and wider is not None and not _all_within(outside, local, limit):
        # a clipped corner with a nonzero weight gives the 0/1 indicator a positive interpolation; a
        # corner of zero weight adds nothing to either interpolation
        clipped = np.empty(outside.shape, bool)
        _in_slabs(lambda a, b: np.greater(outside[a:b], np.float32(limit), out=clipped[a:b]), outside)
        clipped = clipped.view(np.uint8)
        if any(ndimage.map_coordinates(clipped, at.T, order=1, mode="nearest", output=np.float64).any()
               for at in reads):
            outside = np.asarray(wider())[box]
        del clipped
    if squared:
        root = np.empty(outside.shape, np.float32)
        # float32's loop whatever the type (numpy would take float16's for a small integer)
        _in_slabs(lambda a, b: np.sqrt(outside[a:b], out=root[a:b], dtype=np.float32), outside)
        outside = root
    e = ndimage.map_coordinates(outside, local.T, order=1, mode="nearest")
    grad = np.empty_like(points)
    for a, step in enumerate(steps):
        grad[:, a] = (ndimage.map_coordinates(outside, (local - step).T, order=1, mode="nearest")
                      - ndimage.map_coordinates(outside, (local + step).T, order=1, mode="nearest"))
    norm = np.linalg.norm(grad, axis=1)
    # On the medial axis the gradient vanishes; there half a voxel is the best guess for sdf(y).
    ok = norm > 0.5
    direction = np.divide(grad, norm[:, None], out=np.zeros_like(grad), where=ok[:, None])
    y = points + direction * e[:, None]
    beyond = sdf_at(orig, y)
    return e - np.where(ok, np.clip(beyond, 0.0, 1.0), 0.5)


def _all_within(outside: np.ndarray, local: np.ndarray, limit) -> bool:
    """Whether every voxel the depth's reads around `local` (the points and half a voxel either way along
    each axis, linearly interpolated) can touch has a squared distance ≤ `limit` in `outside` (so none of them
    was clipped), told from the voxel at each point's floor alone: those voxels lie within 2 along each axis
    of it (√12 away at most) and the distance to the air moves by no more than the step. True only where
    that is sure; False sends the caller to the exact check."""
    base = np.clip(np.floor(local).astype(np.int64), 0, np.asarray(outside.shape) - 1)
    d = outside[base[:, 0], base[:, 1], base[:, 2]].astype(np.float64)
    return bool(len(d) == 0 or np.sqrt(d.max()) + np.sqrt(12.0) + 1e-6 <= np.sqrt(float(limit)))


def mineral_colours(mineral_index, colours) -> np.ndarray:
    """(V, 4) float32 RGBA: colours[mineral_index] with alpha 1 (colours: one RGB or RGBA per mineral)."""
    idx = np.asarray(mineral_index)
    table = np.asarray(colours, dtype=np.float32)
    if table.ndim != 2 or table.shape[1] not in (3, 4) or len(table) == 0:
        raise WeatheringError(f"colours must be one RGB (or RGBA) triple per mineral, got shape {table.shape}")
    if idx.size and (idx.min() < 0 or idx.max() >= len(table)):
        raise WeatheringError(f"mineral indices run {int(idx.min())}..{int(idx.max())} but only "
                              f"{len(table)} colours were given")
    if table.shape[1] == 3:
        table = np.concatenate([table, np.ones((len(table), 1), np.float32)], axis=1)
    return table[idx]


def _vertex_normals(vertices: np.ndarray, faces) -> np.ndarray:
    f = np.asarray(faces, dtype=np.int64)
    if f.ndim != 2 or f.shape[1] != 3 or (f.size and (f.min() < 0 or f.max() >= len(vertices))):
        raise WeatheringError("faces must be (F, 3) indices into vertices")
    tri = vertices[f]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # length = 2 * area: area weighting
    corners = f.ravel()
    n = np.stack([np.bincount(corners, np.repeat(fn[:, a], 3), minlength=len(vertices)) for a in range(3)], axis=1)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)
