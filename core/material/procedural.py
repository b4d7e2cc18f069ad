"""Procedural material fields: which mineral sits where (the paper's §4, §4.3 castle, §5 "joints").

Every field here is a deterministic function of *world* position and a seed, built on the integer hashes
of :mod:`core.material.noise` (no random generator, no state). Two objects weathered separately at the same voxel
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

``grains``, ``strata``, ``bricks`` and ``fbm`` return values in [0, 1).

Point functions take world points ``(..., 3)`` float64 and return ``(...)`` float32; the ``*_on_axes``
functions give the same values, bit for bit, on a tensor grid of coordinates (a block of voxel centres).
"""
from __future__ import annotations

import itertools
import numbers

import numpy as np

from ..errors import WeatheringError, finite_number, positive_number
from ..volume.grid import point_bounds
from .coordinates import check_points, check_seed, vector3
from .noise import hash_u64, value_noise, value_noise_grid


#: Mortar values lie in [0, MORTAR_MAX); brick values in [MORTAR_MAX, 1).
MORTAR_MAX = 0.2

# Hash streams: distinct per field so equal seeds do not correlate different kinds.
_S_GRAIN_JITTER = 0x4D01
_S_GRAIN_VALUE = 0x4D02
_S_STRATA_VALUE = 0x4D11
_S_STRATA_NOISE = 0x4D12
_S_BRICK = 0x4D21
_S_FBM = 0x4D30  # + octave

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


def _unit24(h: np.ndarray) -> np.ndarray:
    """float32 uniform in [0, 1) from the top 24 bits of a hash: exact, never rounds up to 1."""
    return (h >> np.uint64(40)).astype(np.float32) * np.float32(2.0 ** -24)


def check_normal(normal) -> np.ndarray:
    """The strata normal as a unit vector, refused when it is not three finite numbers or is zero."""
    n = vector3("strata normal", normal)
    length = float(np.sqrt(np.dot(n, n)))
    if length == 0.0:
        raise WeatheringError("strata normal must not be the zero vector; e.g. (0, 0, 1) for horizontal layers")
    return n / length


def check_bricks(brick_size, mortar, bond_offset):
    """(brick size (3,), mortar width, bond offset) checked: positive sizes, a mortar narrower than a brick."""
    b = vector3("brick size", brick_size)
    if np.any(b <= 0):
        raise WeatheringError(f"brick size must be three positive lengths, got {tuple(brick_size)!r}")
    m = finite_number("mortar width", mortar, minimum=0.0)
    if m >= float(b.min()):
        raise WeatheringError(
            f"mortar width {m:g} must be smaller than the smallest brick dimension {float(b.min()):g}")
    off = finite_number("bond offset", bond_offset)
    return b, m, off


def check_octaves(octaves) -> int:
    """The noise octaves as an int from 1 to 16, refused otherwise."""
    if isinstance(octaves, bool) or not isinstance(octaves, numbers.Integral) or not 1 <= int(octaves) <= 16:
        raise WeatheringError(f"noise octaves must be a whole number from 1 to 16, got {octaves!r}")
    return int(octaves)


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
    g = positive_number("grain size", grain_size)
    seed = check_seed(seed)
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
    g = positive_number("grain size", grain_size)
    seed = check_seed(seed)
    p = check_points(points)
    flat = p.reshape(-1, 3)
    out = np.empty(flat.shape[0], dtype=np.float32)
    step = 1 << 20
    for s in range(0, flat.shape[0], step):
        c, f = _split(flat[s:s + step], g)
        out[s:s + step] = _grains_flat(c, f, seed)
    return out.reshape(p.shape[:-1])


def grains_on_axes(xs, ys, zs, g: float, seed: int) -> np.ndarray:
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


def _strata_values(s: np.ndarray, thickness: float, seed: int) -> np.ndarray:
    layer = np.floor(s / thickness).astype(np.int64)
    return _unit24(hash_u64(layer, seed=seed, stream=_S_STRATA_VALUE))


def strata(points, thickness: float, *, normal=(0.0, 0.0, 1.0), jitter: float = 0.3, seed: int = 0) -> np.ndarray:
    """Layers of ``thickness`` (world units, measured along the unit ``normal``), one hashed value per layer.

    Layer boundaries are the planes ``p·n = m * thickness``, displaced along the normal by smooth value
    noise (features ``STRATA_NOISE_SCALE`` × thickness across) of amplitude ``jitter * thickness``.
    """
    t = positive_number("strata thickness", thickness)
    n = check_normal(normal)
    jit = finite_number("strata jitter", jitter, minimum=0.0)
    seed = check_seed(seed)
    p = check_points(points)
    s = (p[..., 0] * n[0] + p[..., 1] * n[1]) + p[..., 2] * n[2]
    if jit > 0:
        s = s + (jit * t) * value_noise(p, STRATA_NOISE_SCALE * t, seed=seed, stream=_S_STRATA_NOISE)
    return _strata_values(s, t, seed)


def strata_on_axes(xs, ys, zs, thickness: float, normal, jitter: float, seed: int) -> np.ndarray:
    """strata() on the tensor grid xs × ys × zs, for a unit ``normal`` (as :func:`check_normal` gives) and
    checked numbers: the same float64 operations per point."""
    n, t = normal, thickness
    s = (xs[:, None, None] * n[0] + ys[None, :, None] * n[1]) + zs[None, None, :] * n[2]
    if jitter > 0:
        s = s + (jitter * t) * value_noise_grid(xs, ys, zs, STRATA_NOISE_SCALE * t, seed=seed, stream=_S_STRATA_NOISE)
    return _strata_values(s, t, seed)


def bricks(points, brick_size, mortar: float, *, bond_offset: float = 0.5, seed: int = 0) -> np.ndarray:
    """Bricks in running bond with mortar joints (the paper's castle, §4.3).

    Bricks of ``brick_size = (bx, by, bz)`` (world units, centre-to-centre) tile space; course ``k``
    (``floor(z / bz)``) is shifted by ``k * bond_offset * bx`` along +x, so with 0.5 every other course
    sits half a brick over. Each brick cell keeps ``mortar / 2`` of joint on each of its six faces, so
    joints are ``mortar`` wide and the mortar fraction is ``1 - Π(1 - mortar / b)``. Mortar values lie in
    [0, 0.2) (``MORTAR_MAX``), brick values are hashed per brick in [0.2, 1).
    """
    b, m, off = check_bricks(brick_size, mortar, bond_offset)
    seed = check_seed(seed)
    p = check_points(points)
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


def bricks_on_axes(xs, ys, zs, b, m: float, off: float, seed: int) -> np.ndarray:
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


def _fbm_from(noise_fn, scale: float, octaves: int, seed: int):
    total = np.zeros((), dtype=np.float64)
    amp_sum = 0.0
    for o in range(octaves):
        amp = 0.5 ** o
        total = total + amp * noise_fn(scale / 2.0 ** o, seed, _S_FBM + o).astype(np.float64)
        amp_sum += amp
    v = (0.5 + 0.5 * (total / amp_sum)).astype(np.float32)
    return np.clip(v, np.float32(0.0), _F32_BELOW_ONE, out=v)


def resolvable_octaves(scale: float, octaves: int, voxel_size: float) -> int:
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
    sc = positive_number("noise scale", scale)
    octv = check_octaves(octaves)
    seed = check_seed(seed)
    p = check_points(points)
    return _fbm_from(lambda s, sd, st: value_noise(p, s, seed=sd, stream=st), sc, octv, seed)


def fbm_on_axes(xs, ys, zs, scale: float, octaves: int, seed: int) -> np.ndarray:
    """fbm() on the tensor grid xs × ys × zs, for checked numbers: the same octaves summed the same way."""
    return _fbm_from(lambda s, sd, st: value_noise_grid(xs, ys, zs, s, seed=sd, stream=st), scale, octaves, seed)


def _tensor_points(xs, ys, zs) -> np.ndarray:
    """The points of the tensor grid xs × ys × zs, (nx, ny, nz, 3) float64."""
    pts = np.empty((xs.size, ys.size, zs.size, 3), dtype=np.float64)
    pts[..., 0] = xs[:, None, None]
    pts[..., 1] = ys[None, :, None]
    pts[..., 2] = zs[None, None, :]
    return pts
