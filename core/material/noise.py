"""Deterministic randomness keyed on integer lattice coordinates.

The paper (§5) suggests hash-based access to pre-computed random numbers instead of calling a random
generator per voxel. A hash of (seed, stream, lattice coordinates) gives the same value for a voxel however
the volume is cropped, chunked or ordered, so results reproduce from their settings alone and neighbouring
objects on the same world lattice see the same field.
"""
from __future__ import annotations

import numpy as np

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def _mix(h: np.ndarray) -> np.ndarray:
    # splitmix64 finaliser: every input bit affects every output bit.
    h = h ^ (h >> np.uint64(30))
    h = h * _M1
    h = h ^ (h >> np.uint64(27))
    h = h * _M2
    return h ^ (h >> np.uint64(31))


def hash_u64(*keys, seed: int = 0, stream: int = 0) -> np.ndarray:
    """A 64-bit hash of integer arrays (broadcast together), a seed and a stream id."""
    with np.errstate(over="ignore"):
        h = _mix(np.uint64(seed & 0xFFFFFFFFFFFFFFFF) * _GOLDEN + np.uint64(stream & 0xFFFFFFFF))
        for key in keys:
            k = np.asarray(key).astype(np.int64).view(np.uint64)
            h = _mix(h ^ (k + _GOLDEN + (h << np.uint64(6)) + (h >> np.uint64(2))))
    return h


def hash_uniform(*keys, seed: int = 0, stream: int = 0) -> np.ndarray:
    """Uniform float64 values in [0, 1) from integer keys; see :func:`hash_u64`."""
    return (hash_u64(*keys, seed=seed, stream=stream) >> np.uint64(11)).astype(np.float64) * (1.0 / 2**53)


_PERMUTE_ROUNDS = 4  # Luby-Rackoff: four Feistel rounds of a pseudo-random function make a pseudo-random permutation
# Elements per pass: the rounds' temporaries then stay in cache, which measured 2.5x faster than whole arrays.
_PERMUTE_CHUNK = 1 << 15


def permute_index(index, n: int, key, *, seed: int = 0, stream: int = 0) -> np.ndarray:
    """π_key(index): a hashed random permutation of [0, n), one per integer ``key``, evaluated pointwise.

    ``index`` (ints in [0, n)) and ``key`` broadcast together. A whole permutation never has to be built
    or sorted, so a caller reads only the entries it needs, and ``π_key`` depends on nothing but
    (seed, stream, key, n) however the reads are ordered or split up. Built as a Feistel network on the
    smallest power of two ≥ n (a bijection for any round function), restricted to [0, n) by cycle walking:
    an image that lands at n or beyond is mapped again until it falls inside, which stays a bijection.
    """
    n = int(n)
    if n < 1:
        raise ValueError(f"a permutation needs n ≥ 1 elements, got {n}")
    index, key = np.asarray(index, dtype=np.int64), np.asarray(key, dtype=np.int64)
    shape = np.broadcast_shapes(index.shape, key.shape)
    out = np.zeros(shape, dtype=np.int64)
    if n == 1 or out.size == 0:
        return out
    bits = (n - 1).bit_length()
    flat_index = np.broadcast_to(index, shape).ravel()
    flat_key = np.broadcast_to(key, shape).ravel()
    # Callers key on a voxel layer: few distinct keys in a narrow range, so each round's keys are hashed
    # once into a table and gathered; a wide range is hashed per element.
    low, high = int(key.min()), int(key.max())
    tables = None
    if high - low < (1 << 16):
        keys = np.arange(low, high + 1, dtype=np.int64)
        tables = [hash_u64(keys, seed=seed, stream=stream + r) for r in range(_PERMUTE_ROUNDS)]
    flat_out = out.reshape(-1)
    for start in range(0, flat_out.size, _PERMUTE_CHUNK):
        part = slice(start, start + _PERMUTE_CHUNK)
        k = flat_key[part]
        if tables is None:
            round_keys = [hash_u64(k, seed=seed, stream=stream + r) for r in range(_PERMUTE_ROUNDS)]
        else:
            k = k - low
            round_keys = [t[k] for t in tables]
        x = _feistel(flat_index[part].astype(np.uint64), round_keys, bits)
        walk = np.flatnonzero(x >= np.uint64(n))
        while walk.size:  # fewer than half of them each time, as 2**bits < 2n
            y = _feistel(x[walk], [rk[walk] for rk in round_keys], bits)
            x[walk] = y
            walk = walk[y >= np.uint64(n)]
        flat_out[part] = x.astype(np.int64)
    return out


def _feistel(x: np.ndarray, round_keys, bits: int) -> np.ndarray:
    """A bijection of [0, 2**bits): unbalanced Feistel rounds, the two halves' widths swapping each round."""
    hi_bits, lo_bits = bits // 2, bits - bits // 2
    with np.errstate(over="ignore"):
        for rk in round_keys:
            lo = x & np.uint64((1 << lo_bits) - 1)
            f = _mix(lo ^ rk)
            f &= np.uint64((1 << hi_bits) - 1)
            x >>= np.uint64(lo_bits)
            x ^= f
            lo <<= np.uint64(hi_bits)
            x |= lo
            hi_bits, lo_bits = lo_bits, hi_bits
    return x


def value_noise(points: np.ndarray, scale: float, *, seed: int = 0, stream: int = 0) -> np.ndarray:
    """Smooth noise in [-1, 1] with features about `scale` across, at points (..., 3) in lattice units.

    Random values on the integer lattice of spacing `scale`, blended with a C¹ smoothstep. Values stay
    within the range of the lattice values, so |noise| <= 1 holds exactly. Dense points gather from the
    lattice hashed once over their bounding box; sparse ones over a wide box hash their own corners.
    """
    p = np.asarray(points, dtype=np.float64) / float(scale)
    out_shape = p.shape[:-1]
    p = p.reshape(-1, 3)
    if len(p) == 0:
        return np.zeros(out_shape, dtype=np.float32)
    base = np.floor(p)
    f = (p - base).astype(np.float32)  # float32 weights: plenty for noise, half the memory traffic
    w = f * f * (np.float32(3.0) - np.float32(2.0) * f)
    b = base.astype(np.int64)
    lo = b.min(axis=0)
    extent = b.max(axis=0) - lo + 2
    if np.prod(extent.astype(np.float64)) <= 8 * len(p) + 4096:
        axes = [np.arange(n) + o for n, o in zip(extent, lo)]
        flat = (2.0 * hash_uniform(axes[0][:, None, None], axes[1][None, :, None], axes[2][None, None, :],
                                   seed=seed, stream=stream) - 1.0).astype(np.float32).ravel()
        sj, si = extent[2], extent[1] * extent[2]
        idx = (b[:, 0] - lo[0]) * si + (b[:, 1] - lo[1]) * sj + (b[:, 2] - lo[2])

        def corner(dx, dy, dz):
            return flat[idx + (dx * si + dy * sj + dz)]
    else:
        def corner(dx, dy, dz):
            h = hash_uniform(b[:, 0] + dx, b[:, 1] + dy, b[:, 2] + dz, seed=seed, stream=stream)
            return (2.0 * h - 1.0).astype(np.float32)

    # The same float32 operations in the same order as value_noise_grid (blend along z, then y, then x),
    # so a voxel gets bit-identical noise whether its slab is evaluated densely or point by point.
    one = np.float32(1.0)
    wx, wy, wz = w[:, 0], w[:, 1], w[:, 2]
    along_y = []
    for dx in (0, 1):
        along_z = [corner(dx, dy, 0) * (one - wz) + corner(dx, dy, 1) * wz for dy in (0, 1)]
        along_y.append(along_z[0] * (one - wy) + along_z[1] * wy)
    out = along_y[0] * (one - wx)
    out += along_y[1] * wx
    return out.reshape(out_shape)


def value_noise_grid(xs, ys, zs, scale: float, *, seed: int = 0, stream: int = 0) -> np.ndarray:
    """:func:`value_noise` on the tensor grid xs × ys × zs (lattice units), shape (len(xs), len(ys), len(zs)).

    Same lattice values and weights, computed separably (blend along z, then y, then x), which costs a few
    operations per voxel instead of eight gathers per point. float32, bit-identical to value_noise.
    """
    parts = []
    for a in (xs, ys, zs):
        p = np.asarray(a, dtype=np.float64) / float(scale)
        base = np.floor(p)
        f = (p - base).astype(np.float32)
        parts.append((base.astype(np.int64), f * f * (np.float32(3.0) - np.float32(2.0) * f)))
    (bx, wx), (by, wy), (bz, wz) = parts
    lo = [int(b.min()) for b in (bx, by, bz)]
    axes = [np.arange(low, int(b.max()) + 2, dtype=np.int64) for low, b in zip(lo, (bx, by, bz))]
    lat = (2.0 * hash_uniform(axes[0][:, None, None], axes[1][None, :, None], axes[2][None, None, :],
                              seed=seed, stream=stream) - 1.0).astype(np.float32)
    rx, ry, rz = bx - lo[0], by - lo[1], bz - lo[2]
    one = np.float32(1.0)
    a = lat[:, :, rz] * (one - wz) + lat[:, :, rz + 1] * wz
    b = a[:, ry, :] * (one - wy)[None, :, None] + a[:, ry + 1, :] * wy[None, :, None]
    out = b[rx] * (one - wx)[:, None, None]
    out += b[rx + 1] * wx[:, None, None]
    return out
