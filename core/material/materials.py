"""Material volumes: which mineral sits where (the paper's §4, Fig. 7(b), §4.3 castle, §5 "joints").

Every field here is a deterministic function of *world* position and a seed, built on the integer hashes
of :mod:`core.noise` (no random generator, no state). Two objects weathered separately at the same voxel
size therefore see one continuous material where they meet, and a result reproduces from its settings.

Values are float32 in [0, 1]. A mineral table partitions [0, 1] into intervals ``[lower, upper)``; a voxel
belongs to the mineral whose interval holds its value. The fields are built so that table reads simply:

* ``grains``: every grain (Voronoi cell) carries one hashed uniform value, so a mineral's share of the
  grains - and, on average, of the volume - equals the *width of its interval*.
* ``strata``: every layer carries one hashed uniform value: a mineral's share of the layers equals the
  width of its interval.
* ``bricks``: mortar joints take values in [0, 0.2), bricks take per-brick uniform values in [0.2, 1).
  A table with one mineral on [0, 0.2) is the mortar; the bricks' minerals share [0.2, 1) in proportion
  to their interval widths (e.g. [0.2, 0.6) = half of the bricks).
* ``fbm``: smooth noise; its values pile up around 0.5 (a sum of octaves is not uniform), so shares
  follow the value histogram, not the interval widths: put the boundaries nearer 0.5 for balanced stone.
* ``image_stack``: the images' grey levels (0 = black, 1 = white); shares follow the images.

``grains``, ``strata``, ``bricks`` and ``fbm`` return values in [0, 1); image stacks may reach 1.0.

Point functions take world points ``(..., 3)`` float64 and return ``(...)`` float32.
:class:`MaterialField` evaluates a ``MaterialSource`` on a :class:`core.volume.grid.Grid`, slab by slab. It takes
voxel centres as ``(global lattice index) * voxel_size`` when the grid origin lies on the lattice (as
:meth:`Grid.around` guarantees), so the same world voxel gets bit-identical coordinates - and values -
in every grid that contains it, however the grids are cropped or shifted.
"""
from __future__ import annotations

import itertools
import numbers
from concurrent.futures import ThreadPoolExecutor, as_completed

import numpy as np

from ..errors import WeatheringError
from ..errors import finite_number as _finite, positive_number as _positive
from ..volume.grid import Grid, point_bounds
from .noise import hash_u64, permute_index, value_noise, value_noise_grid
from ..parallel import THREADS as _THREADS


__all__ = [
    "grains", "grain_features", "strata", "bricks", "fbm", "image_stack", "MaterialField",
    "MORTAR_MAX", "KINDS",
]

KINDS = ("grains", "strata", "bricks", "noise", "image_stack")

#: Mortar values lie in [0, MORTAR_MAX); brick values in [MORTAR_MAX, 1).
MORTAR_MAX = 0.2

# Hash streams: distinct per field so equal seeds do not correlate different kinds.
_S_GRAIN_JITTER = 0x4D01
_S_GRAIN_VALUE = 0x4D02
_S_STRATA_VALUE = 0x4D11
_S_STRATA_NOISE = 0x4D12
_S_BRICK = 0x4D21
_S_FBM = 0x4D30  # + octave
_S_PERMUTE = 0x4D41

_F32_BELOW_ONE = np.float32(np.nextafter(np.float32(1.0), np.float32(0.0)))
_F32_BELOW_MORTAR = np.float32(np.nextafter(np.float32(MORTAR_MAX), np.float32(0.0)))
_MASK21 = np.uint64((1 << 21) - 1)
_MASK24 = np.uint64((1 << 24) - 1)
_OFFSETS27 = tuple(itertools.product((-1, 0, 1), repeat=3))
# Features outside the 3x3x3 block are at least D away; re-search when the best is within this factor of D².
_FALLBACK_SLACK = np.float32(0.9999)
# A cell is skipped when its nearest side, shrunk by this factor, is farther than the best feature so far.
_BOUND_MARGIN = np.float32(0.9999)
# Strata boundaries undulate with features this many layer thicknesses across.
STRATA_NOISE_SCALE = 4.0


# ----------------------------------------------------------------------------------------------- checks

def _vec3(name: str, value) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise WeatheringError(f"{name} must be three numbers, got {value!r}") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise WeatheringError(f"{name} must be three finite numbers, got {value!r}")
    return v


def _seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise WeatheringError(f"seed must be a whole number, got {seed!r}")
    return int(seed)


def _points(points) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim < 1 or p.shape[-1] != 3:
        raise WeatheringError(f"points must have shape (..., 3), got {p.shape}")
    return p


def _unit24(h: np.ndarray) -> np.ndarray:
    """float32 uniform in [0, 1) from the top 24 bits of a hash: exact, never rounds up to 1."""
    return (h >> np.uint64(40)).astype(np.float32) * np.float32(2.0 ** -24)


def _check_normal(normal) -> np.ndarray:
    n = _vec3("strata normal", normal)
    length = float(np.sqrt(np.dot(n, n)))
    if length == 0.0:
        raise WeatheringError("strata normal must not be the zero vector; e.g. (0, 0, 1) for horizontal layers")
    return n / length


def _check_bricks(brick_size, mortar, bond_offset):
    b = _vec3("brick size", brick_size)
    if np.any(b <= 0):
        raise WeatheringError(f"brick size must be three positive lengths, got {tuple(brick_size)!r}")
    m = _finite("mortar width", mortar, minimum=0.0)
    if m >= float(b.min()):
        raise WeatheringError(
            f"mortar width {m:g} must be smaller than the smallest brick dimension {float(b.min()):g}")
    off = _finite("bond offset", bond_offset)
    return b, m, off


def _check_octaves(octaves) -> int:
    if isinstance(octaves, bool) or not isinstance(octaves, numbers.Integral) or not 1 <= int(octaves) <= 16:
        raise WeatheringError(f"noise octaves must be a whole number from 1 to 16, got {octaves!r}")
    return int(octaves)


# ----------------------------------------------------------------------------------------------- grains

def _cell_features(cx, cy, cz, seed: int):
    """Jitter (three float32 in [0, 1), exact 21-bit) and value (float32 in [0, 1)) of lattice cells."""
    h = hash_u64(cx, cy, cz, seed=seed, stream=_S_GRAIN_JITTER)
    s = np.float32(2.0 ** -21)
    jx = ((h >> np.uint64(43)) & _MASK21).astype(np.float32) * s
    jy = ((h >> np.uint64(22)) & _MASK21).astype(np.float32) * s
    jz = ((h >> np.uint64(1)) & _MASK21).astype(np.float32) * s
    v = _unit24(hash_u64(cx, cy, cz, seed=seed, stream=_S_GRAIN_VALUE))
    return jx, jy, jz, v


def grain_features(cells, grain_size: float, *, seed: int = 0):
    """The feature points behind :func:`grains`: world positions (..., 3) float64 and values (...) float32.

    Cell ``c`` (integer triple) of the cubic lattice of spacing ``grain_size`` holds one feature point at
    ``(c + jitter) * grain_size`` with ``jitter`` hashed uniform in [0, 1)³, and one hashed value.
    """
    g = _positive("grain size", grain_size)
    seed = _seed(seed)
    c = np.asarray(cells, dtype=np.int64)
    if c.ndim < 1 or c.shape[-1] != 3:
        raise WeatheringError(f"cells must have shape (..., 3), got {c.shape}")
    jx, jy, jz, v = _cell_features(c[..., 0], c[..., 1], c[..., 2], seed)
    pos = (c + np.stack([jx, jy, jz], axis=-1).astype(np.float64)) * g
    return pos, v


def _split(points: np.ndarray, g: float):
    p = points / g
    fl = np.floor(p)
    return fl.astype(np.int64), (p - fl).astype(np.float32)


def _block_bound(f: np.ndarray, r: int) -> np.ndarray:
    """Lower bound (in cells) on the distance to any feature outside the block of cells within r."""
    d = np.minimum(np.float32(r) + f, np.float32(r + 1) - f)
    return np.minimum(np.minimum(d[..., 0], d[..., 1]), d[..., 2])


def _needs_wider(best: np.ndarray, f: np.ndarray, r: int) -> np.ndarray:
    bound = _block_bound(f, r)
    return best >= _FALLBACK_SLACK * (bound * bound)


def _candidate_d2(o, jx, jy, jz, f):
    ax = (np.float32(o[0]) + jx) - f[..., 0]
    ay = (np.float32(o[1]) + jy) - f[..., 1]
    az = (np.float32(o[2]) + jz) - f[..., 2]
    return (ax * ax + ay * ay) + az * az


def _ring_search(c, f, best, value, seed: int, start: int = 2):
    """Exact completion of a nearest-feature search: try rings of cells start, start+1, ... (Chebyshev
    radius) for points whose best candidate could still be beaten from outside the searched block.
    c (N, 3) int64, f (N, 3) float32, best (N,) float32 and value (N,) float32 are updated in place."""
    todo = np.flatnonzero(_needs_wider(best, f, start - 1))
    r = start
    while todo.size:
        ring = np.array([o for o in itertools.product(range(-r, r + 1), repeat=3) if max(map(abs, o)) == r])
        for chunk in np.array_split(todo, -(-todo.size // 8192)):
            # every ring cell of every point at once: (points, ring) arrays instead of a loop per cell
            cc = c[chunk][:, None, :] + ring[None, :, :]
            jx, jy, jz, v = _cell_features(cc[..., 0], cc[..., 1], cc[..., 2], seed)
            ff = f[chunk][:, None, :]
            d2 = _candidate_d2(ring.T[:, None, :].astype(np.float32), jx, jy, jz, ff)
            k = np.argmin(d2, axis=1)
            near = np.take_along_axis(d2, k[:, None], axis=1)[:, 0]
            better = near < best[chunk]
            best[chunk[better]] = near[better]
            value[chunk[better]] = np.take_along_axis(v, k[:, None], axis=1)[better, 0]
        todo = todo[_needs_wider(best[todo], f[todo], r)]
        r += 1
def _grains_flat(c: np.ndarray, f: np.ndarray, seed: int) -> np.ndarray:
    n = c.shape[0]
    best = np.full(n, np.inf, dtype=np.float32)
    value = np.zeros(n, dtype=np.float32)
    if n == 0:
        return value
    low, high = point_bounds(c)
    lo = low - 1
    dims = high + 2 - lo
    if int(np.prod(dims, dtype=np.float64)) <= max(8 * n, 1 << 16):
        # Features of every cell in the bounding block, gathered by linear index. The same float32
        # operations as _candidate_d2 in the same order (so bit-identical to the tensor path), and only
        # the winning offset is kept per point until the end.
        axes = [np.arange(lo[a], lo[a] + dims[a], dtype=np.int64) for a in range(3)]
        gx, gy, gz = np.meshgrid(*axes, indexing="ij")
        tx, ty, tz, tv = (t.ravel() for t in _cell_features(gx, gy, gz, seed))
        shifted = [{o: np.float32(o) + t for o in (-1, 0, 1)} for t in (tx, ty, tz)]
        rel = c - lo
        lin = (rel[:, 0] * dims[1] + rel[:, 1]) * dims[2] + rel[:, 2]
        fs = [np.ascontiguousarray(f[:, a]) for a in range(3)]
        winner = np.zeros(n, dtype=np.uint8)
        deltas = [int((o[0] * dims[1] + o[1]) * dims[2] + o[2]) for o in _OFFSETS27]
        # Cells sharing an edge or a corner with the point's own are tried only where the nearest side of
        # that cell is nearer than the best feature so far: after the own cell and its six faces, that is
        # a few points in ten. The winner is the first offset of _OFFSETS27 at the least distance, as when
        # every offset is tried in that order; the bound's margin covers float32 rounding.
        gap = [(fa * fa, (np.float32(1) - fa) * (np.float32(1) - fa)) for fa in fs]
        for k in sorted(range(27), key=lambda k: sum(map(abs, _OFFSETS27[k]))):
            o = _OFFSETS27[k]
            sides = [gap[a][0 if o[a] < 0 else 1] for a in range(3) if o[a]]
            if len(sides) < 2:
                sub = None
            else:
                bound = sides[0] + sides[1] if len(sides) == 2 else (sides[0] + sides[1]) + sides[2]
                sub = np.flatnonzero(bound * _BOUND_MARGIN <= best)
                if sub.size == 0:
                    continue
            idx = lin + deltas[k] if sub is None else lin[sub] + deltas[k]
            d2 = None
            for table, fa, oa in ((shifted[0], fs[0], o[0]), (shifted[1], fs[1], o[1]), (shifted[2], fs[2], o[2])):
                buf = table[oa].take(idx, mode="clip")
                buf -= fa if sub is None else fa[sub]
                buf *= buf
                if d2 is None:
                    d2 = buf
                else:
                    d2 += buf
            held = best if sub is None else best[sub]
            better = (d2 < held) | ((d2 == held) & (np.uint8(k) < (winner if sub is None else winner[sub])))
            if sub is None:
                np.minimum(best, d2, out=best)
                winner[better] = k
            else:
                best[sub] = np.minimum(held, d2)
                winner[sub[better]] = k
        value = tv.take(lin + np.array(deltas, dtype=np.int64)[winner])
    else:
        # Sparse points over a wide region: hash the candidate cells directly.
        for o in _OFFSETS27:
            jx, jy, jz, v = _cell_features(c[:, 0] + o[0], c[:, 1] + o[1], c[:, 2] + o[2], seed)
            d2 = _candidate_d2(o, jx, jy, jz, f)
            better = d2 < best
            np.copyto(best, d2, where=better)
            np.copyto(value, v, where=better)
    _ring_search(c, f, best, value, seed)
    return value


def grains(points, grain_size: float, *, seed: int = 0) -> np.ndarray:
    """Voronoi (Worley) mineral grains about ``grain_size`` across (world units).

    One feature point per cell of the cubic lattice of spacing ``grain_size`` (see :func:`grain_features`);
    each point takes the hashed value of its nearest feature point. The 27 surrounding cells are searched
    first; the rare points whose nearest candidate is farther than the edge of that block are completed by
    searching further rings of cells, so the result is the exact nearest feature point.
    """
    g = _positive("grain size", grain_size)
    seed = _seed(seed)
    p = _points(points)
    flat = p.reshape(-1, 3)
    out = np.empty(flat.shape[0], dtype=np.float32)
    step = 1 << 20
    for s in range(0, flat.shape[0], step):
        c, f = _split(flat[s:s + step], g)
        out[s:s + step] = _grains_flat(c, f, seed)
    return out.reshape(p.shape[:-1])


def _grains_axes(xs, ys, zs, g: float, seed: int) -> np.ndarray:
    """grains() on the tensor grid xs × ys × zs, exploiting that cell indices are separable per axis.

    Bit-identical to :func:`grains` on the same points: the same float32 operations in the same order."""
    (cx, fx), (cy, fy), (cz, fz) = (_split(a, g) for a in (xs, ys, zs))
    lo = [int(a.min()) - 1 for a in (cx, cy, cz)]
    hi = [int(a.max()) + 1 for a in (cx, cy, cz)]
    dims = [h - l + 1 for l, h in zip(lo, hi)]
    if float(np.prod(dims, dtype=np.float64)) > 4.0 * xs.size * ys.size * zs.size + 65536:
        # Grains much smaller than a voxel: the cell table would outgrow the slab; go point by point.
        return grains(_tensor_points(xs, ys, zs), g, seed=seed)
    nu = [d - 2 for d in dims]  # cells occupied by voxels, per axis
    axes = [np.arange(l, h + 1, dtype=np.int64) for l, h in zip(lo, hi)]
    gx, gy, gz = np.meshgrid(*axes, indexing="ij")
    jx, jy, jz, tv = _cell_features(gx, gy, gz, seed)
    rx, ry, rz = cx - lo[0], cy - lo[1], cz - lo[2]  # block index of each voxel's own cell
    mx, my, mz = rx - 1, ry - 1, rz - 1  # index into the occupied cells
    n = (xs.size, ys.size, zs.size)
    best = np.full(n, np.inf, dtype=np.float32)
    bidx = np.zeros(n, dtype=np.uint8)
    better = np.empty(n, dtype=bool)
    for k, o in enumerate(_OFFSETS27):
        ox, oy, oz = o
        sx = slice(1 + ox, 1 + ox + nu[0])
        sy = slice(1 + oy, 1 + oy + nu[1])
        sz = slice(1 + oz, 1 + oz + nu[2])
        a = (np.float32(ox) + jx[rx + ox][:, sy, sz]) - fx[:, None, None]
        X = a * a                                            # (n_i, cells_y, cells_z)
        a = (np.float32(oy) + jy[sx][:, ry + oy][:, :, sz]) - fy[None, :, None]
        Y = a * a                                            # (cells_x, n_j, cells_z)
        a = (np.float32(oz) + jz[sx][:, sy][:, :, rz + oz]) - fz[None, None, :]
        Z = a * a                                            # (cells_x, cells_y, n_k)
        XY = X.take(my, axis=1) + Y.take(mx, axis=0)         # (n_i, n_j, cells_z)
        d2 = XY.take(mz, axis=2)
        d2 += Z.take(mx, axis=0).take(my, axis=1)
        np.less(d2, best, out=better)
        np.minimum(best, d2, out=best)
        np.copyto(bidx, np.uint8(k), where=better)
    deltas = np.array([(o[0] * dims[1] + o[1]) * dims[2] + o[2] for o in _OFFSETS27], dtype=np.int64)
    lin = ((rx * dims[1])[:, None, None] + ry[None, :, None]) * dims[2] + rz[None, None, :]
    lin += deltas[bidx]
    value = tv.ravel().take(lin)
    # Exact completion for the rare voxels whose nearest feature may lie outside the 27 cells.
    bound = np.minimum(np.minimum(
        np.minimum(np.float32(1) + fx, np.float32(2) - fx)[:, None, None],
        np.minimum(np.float32(1) + fy, np.float32(2) - fy)[None, :, None]),
        np.minimum(np.float32(1) + fz, np.float32(2) - fz)[None, None, :])
    wide = best >= _FALLBACK_SLACK * (bound * bound)
    if wide.any():
        i, j, kk = np.nonzero(wide)
        c = np.stack([cx[i], cy[j], cz[kk]], axis=-1)
        f = np.stack([fx[i], fy[j], fz[kk]], axis=-1)
        b, v = best[i, j, kk], value[i, j, kk]
        _ring_search(c, f, b, v, seed)
        value[i, j, kk] = v
    return value


# ----------------------------------------------------------------------------------------------- strata

def _strata_values(s: np.ndarray, thickness: float, seed: int) -> np.ndarray:
    layer = np.floor(s / thickness).astype(np.int64)
    return _unit24(hash_u64(layer, seed=seed, stream=_S_STRATA_VALUE))


def strata(points, thickness: float, *, normal=(0.0, 0.0, 1.0), jitter: float = 0.3, seed: int = 0) -> np.ndarray:
    """Layers of ``thickness`` (world units, measured along the unit ``normal``), one hashed value per layer.

    Layer boundaries are the planes ``p·n = m * thickness``, displaced along the normal by smooth value
    noise (features ``STRATA_NOISE_SCALE`` × thickness across) of amplitude ``jitter * thickness``.
    """
    t = _positive("strata thickness", thickness)
    n = _check_normal(normal)
    jit = _finite("strata jitter", jitter, minimum=0.0)
    seed = _seed(seed)
    p = _points(points)
    s = (p[..., 0] * n[0] + p[..., 1] * n[1]) + p[..., 2] * n[2]
    if jit > 0:
        s = s + (jit * t) * value_noise(p, STRATA_NOISE_SCALE * t, seed=seed, stream=_S_STRATA_NOISE)
    return _strata_values(s, t, seed)


# ----------------------------------------------------------------------------------------------- bricks

def bricks(points, brick_size, mortar: float, *, bond_offset: float = 0.5, seed: int = 0) -> np.ndarray:
    """Bricks in running bond with mortar joints (the paper's castle, §4.3).

    Bricks of ``brick_size = (bx, by, bz)`` (world units, centre-to-centre) tile space; course ``k``
    (``floor(z / bz)``) is shifted by ``k * bond_offset * bx`` along +x, so with 0.5 every other course
    sits half a brick over. Each brick cell keeps ``mortar / 2`` of joint on each of its six faces, so
    joints are ``mortar`` wide and the mortar fraction is ``1 - Π(1 - mortar / b)``. Mortar values lie in
    [0, 0.2) (``MORTAR_MAX``), brick values are hashed per brick in [0.2, 1).
    """
    b, m, off = _check_bricks(brick_size, mortar, bond_offset)
    seed = _seed(seed)
    p = _points(points)
    bx, by, bz = (float(v) for v in b)
    course = np.floor(p[..., 2] / bz)
    xs = p[..., 0] - course * (off * bx)
    ix = np.floor(xs / bx)
    iy = np.floor(p[..., 1] / by)
    half = 0.5 * m
    ux = xs - ix * bx
    uy = p[..., 1] - iy * by
    uz = p[..., 2] - course * bz
    joint = ((ux < half) | (ux >= bx - half) | (uy < half) | (uy >= by - half)
             | (uz < half) | (uz >= bz - half))
    h = hash_u64(ix.astype(np.int64), iy.astype(np.int64), course.astype(np.int64), seed=seed, stream=_S_BRICK)
    brick, mortar_v = _brick_and_mortar_values(h)
    return np.where(joint, mortar_v, brick).astype(np.float32, copy=False)


def _bricks_axes(xs, ys, zs, b, m: float, off: float, seed: int) -> np.ndarray:
    """bricks() on the tensor grid xs × ys × zs: per-axis joints and one hash per brick, gathered.

    Bit-identical to :func:`bricks` on the same points (the same float64 operations per coordinate)."""
    bx, by, bz = (float(v) for v in b)
    half = 0.5 * m
    course = np.floor(zs / bz)
    uz = zs - course * bz
    xsh = xs[:, None] - course[None, :] * (off * bx)          # (n_i, n_k)
    ix = np.floor(xsh / bx)
    ux = xsh - ix * bx
    iy = np.floor(ys / by)
    uy = ys - iy * by
    ix, iy, course = ix.astype(np.int64), iy.astype(np.int64), course.astype(np.int64)
    lo = [int(a.min()) for a in (ix, iy, course)]
    dims = [int(a.max()) - l + 1 for a, l in zip((ix, iy, course), lo)]
    if float(np.prod(dims, dtype=np.float64)) > 4.0 * xs.size * ys.size * zs.size + 65536:
        return bricks(_tensor_points(xs, ys, zs), b, m, bond_offset=off, seed=seed)
    axes = [np.arange(l, l + d, dtype=np.int64) for l, d in zip(lo, dims)]
    h = hash_u64(axes[0][:, None, None], axes[1][None, :, None], axes[2][None, None, :], seed=seed,
                 stream=_S_BRICK).ravel()
    brick_t, mortar_t = _brick_and_mortar_values(h)
    jx = (ux < half) | (ux >= bx - half)                      # (n_i, n_k)
    jy = (uy < half) | (uy >= by - half)                      # (n_j,)
    jz = (uz < half) | (uz >= bz - half)                      # (n_k,)
    joint = (jx | jz[None, :])[:, None, :] | jy[None, :, None]
    lin = ((ix - lo[0]) * dims[1] * dims[2] + (course - lo[2]))[:, None, :] + ((iy - lo[1]) * dims[2])[None, :, None]
    return np.where(joint, mortar_t.take(lin), brick_t.take(lin))


def _brick_and_mortar_values(h: np.ndarray):
    brick = np.float32(MORTAR_MAX) + np.float32(1.0 - MORTAR_MAX) * _unit24(h)
    np.minimum(brick, _F32_BELOW_ONE, out=brick)
    mortar = np.float32(MORTAR_MAX) * ((h & _MASK24).astype(np.float32) * np.float32(2.0 ** -24))
    np.minimum(mortar, _F32_BELOW_MORTAR, out=mortar)
    return brick, mortar


# ----------------------------------------------------------------------------------------------- noise

def _fbm_from(noise_fn, scale: float, octaves: int, seed: int):
    total = np.zeros((), dtype=np.float64)
    amp_sum = 0.0
    for o in range(octaves):
        amp = 0.5 ** o
        total = total + amp * noise_fn(scale / 2.0 ** o, seed, _S_FBM + o).astype(np.float64)
        amp_sum += amp
    v = (0.5 + 0.5 * (total / amp_sum)).astype(np.float32)
    return np.clip(v, np.float32(0.0), _F32_BELOW_ONE, out=v)


def _resolvable_octaves(scale: float, octaves: int, voxel_size: float) -> int:
    """Octaves whose feature size is at least half a voxel (finer ones would only alias)."""
    if scale < 0.5 * voxel_size:
        raise WeatheringError(
            f"noise scale {scale:g} is below half a voxel ({0.5 * voxel_size:g}); the grid cannot show "
            f"such fine noise - raise the scale or the resolution")
    n = 1
    while n < octaves and scale / 2.0 ** n >= 0.5 * voxel_size:
        n += 1
    return n


def fbm(points, scale: float, *, octaves: int = 4, seed: int = 0) -> np.ndarray:
    """Fractal value noise for a general stone: ``octaves`` of :func:`core.material.noise.value_noise`, feature size
    ``scale`` (world units) halving and amplitude halving per octave, mapped from [-1, 1] to [0, 1)."""
    sc = _positive("noise scale", scale)
    octv = _check_octaves(octaves)
    seed = _seed(seed)
    p = _points(points)
    return _fbm_from(lambda s, sd, st: value_noise(p, s, seed=sd, stream=st), sc, octv, seed)


# ----------------------------------------------------------------------------------------------- images

_LUMA = np.array([0.2126, 0.7152, 0.0722])


def _grey_slice(index: int, img) -> np.ndarray:
    a = np.asarray(img)
    if a.ndim == 3 and a.shape[2] in (1, 3, 4):
        pass
    elif a.ndim != 2:
        raise WeatheringError(
            f"image slice {index} has shape {a.shape}; each slice must be a 2-D grey image (H, W) "
            f"or a colour image (H, W, 3) / (H, W, 4)")
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise WeatheringError(f"image slice {index} is empty (shape {a.shape})")
    if a.dtype == np.uint8:
        g = a.astype(np.float64) / 255.0
    elif a.dtype == np.uint16:
        g = a.astype(np.float64) / 65535.0
    elif a.dtype == np.bool_:
        g = a.astype(np.float64)
    elif np.issubdtype(a.dtype, np.floating):
        g = a.astype(np.float64)
        if np.isnan(g).any():
            raise WeatheringError(f"image slice {index} contains NaN values; fill or remove them first")
        g = np.clip(g, 0.0, 1.0)
    else:
        raise WeatheringError(
            f"image slice {index} has pixel type {a.dtype}; use uint8, uint16 or float images")
    if g.ndim == 3:
        if g.shape[2] == 1:
            g = g[:, :, 0]
        else:
            g = g[:, :, :3] @ _LUMA  # Rec. 709 luminance; alpha is ignored
    return g


def _prepare_stack(images) -> np.ndarray:
    """(S, H, W) float32 grey stack with row 0 at the *bottom* (y grows upward)."""
    if images is None:
        raise WeatheringError("the image stack is empty: give at least one image slice")
    try:
        imgs = list(images)
    except TypeError:
        raise WeatheringError("images must be a sequence of 2-D arrays") from None
    if not imgs:
        raise WeatheringError("the image stack is empty: give at least one image slice")
    slices = []
    for s, img in enumerate(imgs):
        g = _grey_slice(s, img)
        if slices and g.shape != slices[0].shape:
            raise WeatheringError(
                f"image slice {s} is {g.shape[0]}x{g.shape[1]} pixels (H x W) but slice 0 is "
                f"{slices[0].shape[0]}x{slices[0].shape[1]}; all slices must have the same size")
        slices.append(g)
    return np.stack(slices)[:, ::-1, :].astype(np.float32)


def _grid_box(grid: Grid, box_lower, box_upper):
    h = grid.voxel_size
    o = np.asarray(grid.origin, dtype=np.float64)
    lower = o - 0.5 * h if box_lower is None else _vec3("image box lower corner", box_lower)
    upper = o + (np.asarray(grid.shape) - 0.5) * h if box_upper is None else _vec3("image box upper corner", box_upper)
    if np.any(upper <= lower):
        raise WeatheringError(
            f"image box must have positive size on every axis, got lower {tuple(lower)} upper {tuple(upper)}")
    return lower, upper


def _pixel_index(coords: np.ndarray, lo: float, hi: float, n: int) -> np.ndarray:
    i = np.floor((coords - lo) / (hi - lo) * n).astype(np.int64)
    return np.clip(i, 0, n - 1)


class _StackSampler:
    """Reads an image stack placed over a world box at voxel centres, densely or voxel by voxel, with the
    same values either way.

    Along z each voxel layer takes the nearest slice, or with ``interpolate`` a linear blend of the two
    slices whose centres bracket it (clamped beyond the outermost ones). With ``permute`` the pixels are
    shuffled per voxel layer - keyed on (seed, world lattice z index), not on the image - so a stack of
    fewer images than layers still piles up a freshly permuted slice in every layer, as the paper's
    material volume does, and the same layer gets the same permutation however the grid is cropped.
    """

    def __init__(self, stack: np.ndarray, lower, upper, voxel_size: float, *, permute: bool,
                 interpolate: bool, seed: int):
        self.stack = stack
        self.flat = stack.reshape(stack.shape[0], -1)
        self.lower, self.upper = lower, upper
        self.h = float(voxel_size)
        self.permute, self.interpolate, self.seed = permute, interpolate, seed

    def _along_z(self, zs):
        """Slice indices (s0, s1) and blend weight t (float32) of each z; t is None for the nearest slice."""
        S = self.stack.shape[0]
        if not self.interpolate:
            s0 = _pixel_index(zs, self.lower[2], self.upper[2], S)
            return s0, s0, None
        # Slice s is centred at (s + 0.5) slice thicknesses above the box's bottom.
        u = (zs - self.lower[2]) / (self.upper[2] - self.lower[2]) * S - 0.5
        s0 = np.clip(np.floor(u), 0, S - 1).astype(np.int64)
        t = np.clip(u - s0, 0.0, 1.0).astype(np.float32)
        return s0, np.minimum(s0 + 1, S - 1), t

    def _values(self, pixel, zs):
        """Values at flat pixel indices ``pixel`` of the layers at heights ``zs`` (broadcast together)."""
        s0, s1, t = self._along_z(zs)
        if self.permute:
            layer = np.rint(zs / self.h).astype(np.int64)
            pixel = permute_index(pixel, self.flat.shape[1], layer, seed=self.seed, stream=_S_PERMUTE)
        a = self.flat[s0, pixel]
        if t is None:
            return a
        b = self.flat[s1, pixel]
        # The blend of two values in [0, 1] may round a hair outside; the mineral table reads [0, 1].
        return np.clip(a + t * (b - a), np.float32(0.0), np.float32(1.0))

    def on_axes(self, xs, ys, zs) -> np.ndarray:
        S, H, W = self.stack.shape
        ci = _pixel_index(xs, self.lower[0], self.upper[0], W)
        ri = _pixel_index(ys, self.lower[1], self.upper[1], H)
        if not self.permute and not self.interpolate:
            si = _pixel_index(zs, self.lower[2], self.upper[2], S)
            sub = self.stack[si][:, ri][:, :, ci]  # (nz, ny, nx)
            return np.ascontiguousarray(sub.transpose(2, 1, 0))
        pixel = ri[None, :, None] * W + ci[:, None, None]
        return self._values(pixel, np.asarray(zs)[None, None, :])

    def at_points(self, p: np.ndarray) -> np.ndarray:
        S, H, W = self.stack.shape
        pixel = (_pixel_index(p[:, 1], self.lower[1], self.upper[1], H) * W
                 + _pixel_index(p[:, 0], self.lower[0], self.upper[0], W))
        return self._values(pixel, p[:, 2])


def image_stack(images, grid: Grid, *, box_lower=None, box_upper=None, permute: bool = False,
                interpolate: bool = False, seed: int = 0) -> np.ndarray:
    """A material volume of ``grid.shape`` from a stack of cross-section images (the paper's Fig. 7(b)).

    ``images``: 2-D arrays (H, W) grey or (H, W, 3|4) RGB(A); uint8 (/255), uint16 (/65535), bool or float
    (clipped to [0, 1]); colour becomes Rec. 709 luminance. All slices must be the same size (a mismatch
    is an error, not resampled). The stack fills the world box [box_lower, box_upper] (default: the grid's
    full extent, voxel faces included): slice s along z, rows along y, columns along x. Image row 0 is the
    *top* of a picture, so rows are flipped: the last row sits at box_lower.y. Within a slice each voxel
    centre takes the nearest pixel (the pixel cell containing it), clamped to the box. Along z a voxel
    layer takes the nearest slice, as a CT stack is read, or with ``interpolate`` the linear blend of the
    two slices whose centres bracket it. ``permute`` shuffles the pixels of every voxel layer with a
    permutation hashed from (seed, world lattice z index), as the paper piles up randomly permuted
    slices: each layer keeps the histogram of its slice, layers sharing one image are still permuted
    afresh, and a voxel's value does not depend on how the grid is cropped.
    """
    if not isinstance(grid, Grid):
        raise WeatheringError("image_stack needs a core.volume.grid.Grid to sample onto")
    seed = _seed(seed)
    lower, upper = _grid_box(grid, box_lower, box_upper)
    sampler = _StackSampler(_prepare_stack(images), lower, upper, grid.voxel_size, permute=bool(permute),
                            interpolate=bool(interpolate), seed=seed)
    out = np.empty(grid.shape, dtype=np.float32)
    step = max(1, 2_000_000 // (grid.shape[1] * grid.shape[2]))
    for s in range(0, grid.shape[0], step):
        e = min(grid.shape[0], s + step)
        out[s:e] = sampler.on_axes(*_axes(grid, s, e))
    return out


# ----------------------------------------------------------------------------------------------- volume

def _tensor_points(xs, ys, zs) -> np.ndarray:
    pts = np.empty((xs.size, ys.size, zs.size, 3), dtype=np.float64)
    pts[..., 0] = xs[:, None, None]
    pts[..., 1] = ys[None, :, None]
    pts[..., 2] = zs[None, None, :]
    return pts


def _axes(grid: Grid, start: int, stop: int):
    """World coordinates of voxel centres along each axis for slices start:stop (float64).

    On a snapped grid they are (global lattice index) * voxel_size, identical for the same world voxel in
    every grid; otherwise origin + index * voxel_size, as Grid.slab_points."""
    ranges = [np.arange(start, stop), np.arange(grid.shape[1]), np.arange(grid.shape[2])]
    return tuple(_coordinates(grid, a, ranges[a]) for a in range(3))


def _coordinates(grid: Grid, axis: int, index) -> np.ndarray:
    h = float(grid.voxel_size)
    o = np.asarray(grid.origin, dtype=np.float64)
    lat = np.rint(o / h)
    i = np.asarray(index).astype(np.float64)
    if np.allclose(lat * h, o, rtol=0.0, atol=1e-9 * max(h, 1.0)):
        return (lat[axis] + i) * h
    return o[axis] + i * h


def _index_points(grid: Grid, where) -> np.ndarray:
    """(N, 3) world centres of the voxels at index arrays ``where``, with :func:`_axes`' coordinates."""
    return np.stack([_coordinates(grid, a, where[a]) for a in range(3)], axis=-1)


def _attr(source, name):
    try:
        return getattr(source, name)
    except AttributeError:
        raise WeatheringError(f"material source has no '{name}' setting") from None


def _evaluators(grid: Grid, source, seed: int, image_box):
    """Validate a material source and return its evaluators on ``grid``: ``on_axes(xs, ys, zs)`` for a
    tensor block of voxel centres and ``at_points(p)`` for (N, 3) voxel centres, bit-identical per voxel."""
    kind = _attr(source, "kind")
    if kind not in KINDS:
        raise WeatheringError(f"unknown material kind {kind!r}; choose one of {', '.join(KINDS)}")
    if kind == "grains":
        g = _positive("grain size (scale)", _attr(source, "scale"))
        return (lambda xs, ys, zs: _grains_axes(xs, ys, zs, g, seed),
                lambda p: grains(p, g, seed=seed))
    if kind == "strata":
        t = _positive("strata thickness (scale)", _attr(source, "scale"))
        n = _check_normal(_attr(source, "normal"))
        jit = _finite("strata jitter", _attr(source, "jitter"), minimum=0.0)
        if jit > 0 and STRATA_NOISE_SCALE * t < 0.5 * grid.voxel_size:
            raise WeatheringError(
                f"strata thickness {t:g} is far below the voxel size {grid.voxel_size:g}; raise the "
                f"thickness or the resolution")

        def strata_axes(xs, ys, zs):
            s = (xs[:, None, None] * n[0] + ys[None, :, None] * n[1]) + zs[None, None, :] * n[2]
            if jit > 0:
                s = s + (jit * t) * value_noise_grid(xs, ys, zs, STRATA_NOISE_SCALE * t, seed=seed, stream=_S_STRATA_NOISE)
            return _strata_values(s, t, seed)

        return strata_axes, lambda p: strata(p, t, normal=n, jitter=jit, seed=seed)
    if kind == "bricks":
        b, m, off = _check_bricks(_attr(source, "brick_size"), _attr(source, "mortar"), _attr(source, "bond_offset"))
        return (lambda xs, ys, zs: _bricks_axes(xs, ys, zs, b, m, off, seed),
                lambda p: bricks(p, b, m, bond_offset=off, seed=seed))
    if kind == "noise":
        sc = _positive("noise scale", _attr(source, "scale"))
        octv = _resolvable_octaves(sc, _check_octaves(_attr(source, "octaves")), grid.voxel_size)
        return (lambda xs, ys, zs: _fbm_from(
                    lambda s, sd, st: value_noise_grid(xs, ys, zs, s, seed=sd, stream=st), sc, octv, seed),
                lambda p: _fbm_from(lambda s, sd, st: value_noise(p, s, seed=sd, stream=st), sc, octv, seed))
    # image_stack
    stack = _prepare_stack(_attr(source, "images"))
    if image_box is None:
        lower, upper = _grid_box(grid, None, None)
    else:
        try:
            bl, bu = image_box
        except (TypeError, ValueError):
            raise WeatheringError("image_box must be a pair (lower corner, upper corner)") from None
        lower, upper = _grid_box(grid, bl, bu)
    # Optional, so a source object written before the option existed reads the nearest slice as it did.
    sampler = _StackSampler(stack, lower, upper, grid.voxel_size, permute=bool(_attr(source, "permute")),
                            interpolate=bool(getattr(source, "interpolate", False)), seed=seed)
    return sampler.on_axes, sampler.at_points


# A voxel evaluated on its own costs a few times one in a dense block (gathers instead of separable
# passes); a slab takes the point path when its masked voxels are fewer than its rectangle / this.
_POINT_COST = 3
# Voxels evaluated one by one per task: enough for long array operations, few enough to bound memory.
_POINT_BATCH = 1 << 17


class MaterialField:
    """A material source (``core.MaterialSource`` or any object with its fields) made ready for one
    grid: validated, an image stack loaded once, so the weathering's bands and the surface attributes read
    the same field without redoing that.

    kind 'grains' (grain size ``scale``), 'strata' (thickness ``scale``, ``normal``, ``jitter``), 'bricks'
    (``brick_size``, ``mortar``, ``bond_offset``), 'noise' (fBm, feature size ``scale``, ``octaves``) or
    'image_stack' (``images``, ``permute``, ``interpolate``; placed over ``image_box = (lower, upper)`` in
    world units, default the grid's extent). For 'noise', octaves whose feature size falls below half a
    voxel are left out (they would only alias).

    ``volume(mask=None, box=None, chunk_voxels=..., on_slab=None)``: float32 values on the grid (or a box
    of it), in slabs of at most ``chunk_voxels`` along axis 0; a thin ``mask`` (the band of a shell the
    weathering reads) is evaluated voxel by voxel, with the same values. ``on_slab(fraction)`` is called
    after each slab. ``at(index)``: the values ``volume`` gives the voxels at integer ``index`` (N, 3),
    without building a volume (the surface attributes need a few thousand of them).
    """

    def __init__(self, grid: Grid, source, *, seed: int = 0, image_box=None):
        if not isinstance(grid, Grid):
            raise WeatheringError("a material field needs a core.volume.grid.Grid")
        self.grid = grid
        self._on_axes, self._at_points = _evaluators(grid, source, _seed(seed), image_box)
        # Called after each slab of every `volume` call that passes none of its own (a job's progress).
        self.on_slab = None

    def at(self, index) -> np.ndarray:
        idx = np.asarray(index)
        if idx.ndim != 2 or idx.shape[1] != 3 or not np.issubdtype(idx.dtype, np.integer):
            raise WeatheringError(f"voxel indices must be an (N, 3) integer array, got {idx.dtype} {idx.shape}")
        if len(idx) == 0:
            return np.zeros(0, dtype=np.float32)
        return self._at_points(_index_points(self.grid, idx.T)).astype(np.float32, copy=False)

    def volume(self, *, mask=None, box=None, chunk_voxels: int = 2_000_000, on_slab=None) -> np.ndarray:
        """The values on the grid, or on ``box`` (three slices of it) only; ``mask`` (the box's shape)
        limits the work further to its True voxels, the others get 0."""
        grid, on_axes, at_points = self.grid, self._on_axes, self._at_points
        on_slab = on_slab or self.on_slab
        try:
            chunk = int(chunk_voxels)
        except (TypeError, ValueError):
            raise WeatheringError(f"chunk_voxels must be a positive whole number, got {chunk_voxels!r}") from None
        if chunk < 1:
            raise WeatheringError(f"chunk_voxels must be a positive whole number, got {chunk_voxels!r}")
        box = tuple(slice(0, n) for n in grid.shape) if box is None else tuple(box)
        start = np.array([b.indices(n)[0] for b, n in zip(box, grid.shape)])
        shape = tuple(len(range(*b.indices(n))) for b, n in zip(box, grid.shape))
        if mask is not None:
            mask = np.asarray(mask)
            if mask.shape != shape:
                raise WeatheringError(f"mask shape {mask.shape} does not match the grid shape {shape}")
            mask = mask.astype(bool, copy=False)
        nx, ny, nz = shape
        out = np.zeros(shape, dtype=np.float32)
        # Several slabs per thread even on small grids, so both the threads and the mask rectangles fit well.
        step = max(1, min(chunk // max(1, ny * nz), -(-nx // (4 * _THREADS))))

        def dense(s0: int, s1: int, rect=None) -> None:
            xs, ys, zs = _axes(grid, start[0] + s0, start[0] + s1)
            ys, zs = ys[start[1]:start[1] + ny], zs[start[2]:start[2] + nz]
            if rect is None:
                out[s0:s1] = on_axes(xs, ys, zs)
                return
            j0, j1, k0, k1 = rect
            m = mask[s0:s1, j0:j1, k0:k1]
            out[s0:s1, j0:j1, k0:k1] = np.where(m, on_axes(xs, ys[j0:j1], zs[k0:k1]), np.float32(0.0))

        def sparse(slabs) -> None:
            where = []
            for s0, s1, (j0, j1, k0, k1) in slabs:
                i, j, k = np.nonzero(mask[s0:s1, j0:j1, k0:k1])
                where.append((i + s0, j + j0, k + k0))
            where = tuple(np.concatenate(w) for w in zip(*where))
            out[where] = at_points(_index_points(grid, tuple(w + o for w, o in zip(where, start))))

        # Plan: the rectangle the mask covers in each slab (the values are functions of position alone),
        # filled densely, or - where the mask is thin there - voxel by voxel. Thin slabs are batched so each
        # task's array operations are long enough to run outside the GIL.
        tasks, thin = [], []
        for s0 in range(0, nx, step):
            s1 = min(nx, s0 + step)
            if mask is None:
                tasks.append((dense, s0, s1))
                continue
            m = mask[s0:s1]
            plane = m.any(axis=0)  # one pass over the slab; the rest is on the small plane
            rows, cols = np.flatnonzero(plane.any(axis=1)), np.flatnonzero(plane.any(axis=0))
            if rows.size == 0:
                continue
            rect = (rows[0], rows[-1] + 1, cols[0], cols[-1] + 1)
            count = int(np.count_nonzero(m[:, rect[0]:rect[1], rect[2]:rect[3]]))
            if _POINT_COST * count >= (s1 - s0) * (rect[1] - rect[0]) * (rect[3] - rect[2]):
                tasks.append((dense, s0, s1, rect))
            else:
                thin.append((s0, s1, rect, count))
        # one batch per thread at least, none above _POINT_BATCH voxels
        size = min(_POINT_BATCH, -(-sum(c for *_, c in thin) // _THREADS)) if thin else 0
        batch, batched = [], 0
        for s0, s1, rect, count in thin:
            batch.append((s0, s1, rect))
            batched += count
            if batched >= size:
                tasks.append((sparse, batch))
                batch, batched = [], 0
        if batch:
            tasks.append((sparse, batch))

        with ThreadPoolExecutor(max_workers=max(1, min(_THREADS, len(tasks)))) as pool:
            pending = [pool.submit(*task) for task in tasks]
            try:
                for done, future in enumerate(as_completed(pending), 1):
                    future.result()
                    if on_slab is not None:
                        on_slab(done / len(pending))
            except BaseException:
                for future in pending:
                    future.cancel()
                raise
        return out
