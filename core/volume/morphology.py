"""The paper's 3-D digital morphology (§3.1), exactly as set definitions, with a fast path for balls.

A volume is a 3-D bool array; a structuring element (SE) is an (n, 3) int array of offsets (i, j, k)
along axes 0, 1, 2. Voxels outside the array are background.

    dilation(A, E) = ∪_{e∈E} trans(A; e)          erosion(A, E) = ∩_{e∈E} trans(A; −e)
    opening(A, E)  = dilation(erosion(A, E), E)

The generic path follows the definitions literally (one shifted copy per offset). When the SE is a
digital ball — every integer offset with |v| ≤ r, as :func:`ball` makes — larger than a few offsets,
the same voxels come from one squared Euclidean distance transform, so the cost does not grow with the
radius:

    x ∈ erosion(A, ball(r))  ⇔  |x − b|² > r² for every background voxel b
    x ∈ dilation(B, ball(r)) ⇔  |x − b|² ≤ r² for some b ∈ B

Squared distances between voxels are integers, so the comparisons are exact.
"""
from __future__ import annotations


import numpy as np
from scipy import ndimage

from ..errors import WeatheringError
from .bricks import brick_runs
from ..parallel import THREADS as _THREADS

try:  # a multi-threaded exact EDT, about 3x faster than scipy's and far lighter on memory
    import edt as _edt
except ImportError:  # the extension still works with scipy alone
    _edt = None
try:  # connected components about 3x faster than scipy's label, from the same maintainers as edt
    import cc3d as _cc3d
except ImportError:
    _cc3d = None

# Up to this many offsets (balls of radius < 1.6) shifting copies is cheaper than a distance transform.
SHIFT_LIMIT = 19


def ball(radius: float) -> np.ndarray:
    """Every integer offset v with |v| ≤ radius, as an (n, 3) int array. ``ball(0)`` is the origin alone."""
    r2 = radius_squared(radius)
    r = int(np.floor(np.sqrt(r2)))
    axis = np.arange(-r, r + 1)
    i, j, k = np.meshgrid(axis, axis, axis, indexing="ij")
    inside = i * i + j * j + k * k <= r2
    return np.stack([i[inside], j[inside], k[inside]], axis=1).astype(np.int64)


def radius_squared(radius: float) -> int:
    """The largest integer |v|² that a ball of this radius contains (a tiny tolerance absorbs rounding)."""
    radius = float(radius)
    if not np.isfinite(radius) or radius < 0:
        raise WeatheringError(f"a ball's radius must be a finite number ≥ 0, got {radius!r}")
    return int(np.floor(radius * radius + 1e-9))


def dilation(volume, se) -> np.ndarray:
    """∪_{e∈E} trans(A; e): voxels x with x − e ∈ A for some e ∈ E."""
    a = as_volume(volume)
    offsets = _as_se(se)
    r2 = _ball_radius_squared(offsets)
    if r2 is not None and len(offsets) > SHIFT_LIMIT:
        return dilate_ball(a, r2)
    out = np.zeros_like(a)
    for e in offsets:
        dst, src = _shift(a.shape, -e)
        if dst is not None:
            out[dst] |= a[src]
    return out


def erosion(volume, se) -> np.ndarray:
    """∩_{e∈E} trans(A; −e): voxels x with x + e ∈ A for every e ∈ E (outside the array is background).

    An empty SE gives the whole array, as the intersection of no sets is the universe.
    """
    a = as_volume(volume)
    offsets = _as_se(se)
    r2 = _ball_radius_squared(offsets)
    if r2 is not None and len(offsets) > SHIFT_LIMIT:
        return squared_distance_to_background(a) > r2
    out = np.ones_like(a)
    for e in offsets:
        dst, src = _shift(a.shape, e)
        if dst is None:
            return np.zeros_like(a)
        # Voxels whose x + e falls outside the array meet background there.
        hit = np.zeros_like(a)
        hit[dst] = a[src]
        out &= hit
    return out


def opening(volume, se) -> np.ndarray:
    """dilation(erosion(A, E), E): rounds corners, removes protrusions and parts thinner than E.

    The sets are unbounded, as in the paper: when E lacks the origin, erosion(A, E) may hold voxels
    outside the array whose dilation lands inside it, so the erosion is taken on an array grown by E's
    reach. An SE holding the origin (every ball) erodes A into itself and needs no margin.
    """
    a = as_volume(volume)
    offsets = _as_se(se)
    if len(offsets) == 0 or np.any(np.all(offsets == 0, axis=1)):
        return dilation(erosion(a, offsets), offsets)
    # x ∈ erosion(A, E) needs x + e ∈ A, so x lies within [−max e, n − 1 − min e] along each axis.
    before = np.maximum(offsets.max(axis=0), 0)
    after = np.maximum(-offsets.min(axis=0), 0)
    grown = np.pad(a, tuple(zip(before, after)), constant_values=False)
    opened = dilation(erosion(grown, offsets), offsets)
    return opened[tuple(slice(b, b + n) for b, n in zip(before, a.shape))]


def squared_distance_to_background(volume: np.ndarray) -> np.ndarray:
    """float32 |x − b|² to the nearest background voxel b for voxels of A (0 elsewhere).

    The array border counts as background, so a voxel on the edge of the array is at distance 1.
    Computed on A's bounding box only.
    """
    a = as_volume(volume)
    out = np.zeros(a.shape, dtype=np.float32)
    box = bounding_box(a)
    if box is None:
        return out
    out[box] = edt_squared(a[box], black_border=True)
    return out


def dilate_ball(volume: np.ndarray, r2: int, *, near=None) -> np.ndarray:
    """dilation(B, ball) for the ball of all offsets with |v|² ≤ r2, via one distance transform.

    near: a :func:`near_blocks` volume (B's shape) made for the voxels whose answer the caller wants (the
    stone a dilation is intersected with, say) and a reach of at least ``floor(√r2)``. The result is then
    exact on those voxels only, and may be True anywhere else: voxels outside `near` are taken for voxels
    of B, which cannot change the answer within reach of it, and the distance transform, whose cost grows
    with the voxels it measures from, skips the air far from the stone.
    """
    b = np.asarray(volume, dtype=bool)
    out = np.zeros(b.shape, dtype=bool)
    box = bounding_box(b, margin=int(np.floor(np.sqrt(r2))))
    if box is None:
        return out
    if r2 == 0:
        out[box] = b[box]
        return out
    # Distance from every voxel to the nearest voxel of B: the EDT of B's complement, no border seeds.
    measured = ~b[box]
    if near is not None:
        measured &= near[box]
    np.less_equal(edt_squared(measured, black_border=False), r2, out=out[box])
    return out


def near_blocks(volume: np.ndarray, reach: int, block: int = 4) -> np.ndarray:
    """Every voxel within `reach` voxels along each axis of a True voxel of `volume` (so every voxel
    within Euclidean distance `reach`), and more: whole blocks of ``block``³ voxels, those within
    ``ceil(reach / block)`` blocks of a block holding a True voxel (two voxels `reach` apart lie at most that
    many blocks apart). A few passes over the volume at block resolution instead of a distance transform."""
    a = np.asarray(volume, dtype=bool)
    if a.size == 0:
        return a.copy()
    coarse = a
    for axis in range(3):
        coarse = brick_runs(coarse, axis, np.logical_or, block)
    steps = -(-int(reach) // block)
    if steps:
        coarse = ndimage.maximum_filter(coarse.view(np.uint8), size=2 * steps + 1, mode="constant").view(bool)
    for axis in range(3):
        coarse = np.take(coarse, np.arange(a.shape[axis]) // block, axis=axis)
    return coarse


def bounding_box(volume: np.ndarray, margin: int = 0):
    """Slices of the smallest box holding every True voxel, grown by `margin` and clipped; None if empty."""
    plane = volume.any(axis=0)  # two passes over the volume instead of one per axis
    any_ = [np.flatnonzero(volume.any(axis=(1, 2))), np.flatnonzero(plane.any(axis=1)),
            np.flatnonzero(plane.any(axis=0))]
    if any(len(x) == 0 for x in any_):
        return None
    return tuple(
        slice(max(0, int(x[0]) - margin), min(n, int(x[-1]) + 1 + margin)) for x, n in zip(any_, volume.shape)
    )


def edt_squared(mask: np.ndarray, *, black_border: bool) -> np.ndarray:
    """Squared distance from each True voxel of `mask` to the nearest False one (float32, exact integers)."""
    if not mask.all() or black_border:
        if _edt is not None:
            # edt's uint8 path is about twice as fast as its bool path, for the same distances.
            labels = np.ascontiguousarray(mask).view(np.uint8)
            return _edt.edtsq(labels, black_border=black_border, parallel=_THREADS)
        if black_border:
            padded = np.pad(mask, 1, constant_values=False)
            d = ndimage.distance_transform_edt(padded)[1:-1, 1:-1, 1:-1]
        else:
            d = ndimage.distance_transform_edt(mask)
        return np.rint(np.square(d)).astype(np.float32)
    # No False voxel anywhere and no border seeds: nothing is within reach.
    return np.full(mask.shape, np.inf, dtype=np.float32)


def label_pieces(volume: np.ndarray):
    """(labels, count): 26-connected pieces of a bool volume numbered 1..count (0 = background), so
    pieces touching at an edge or a corner count as one."""
    a = np.ascontiguousarray(as_volume(volume))
    if _cc3d is not None:
        labels, count = _cc3d.connected_components(a, connectivity=26, return_N=True)
        # cc3d gives an empty volume's labels as bool, which would index as a mask
        return labels.astype(np.uint32, copy=False), int(count)
    return ndimage.label(a, structure=np.ones((3, 3, 3), bool))


def label_sizes(labels: np.ndarray, count: int) -> np.ndarray:
    """Voxels per label (index 0 = background) of a ``label_pieces`` volume or a box of one: what
    ``np.bincount(labels.ravel(), minlength=count + 1)`` gives, without turning every voxel into a 64-bit
    index (bincount's cost, most of a fragment pass): the few big pieces, which hold nearly every voxel,
    are counted one by one, and only the voxels of the rest go through bincount."""
    labels = np.asarray(labels)
    sizes = np.zeros(count + 1, np.int64)
    if count <= _COUNTED_ONE_BY_ONE:
        big = np.arange(1, count + 1)
    else:
        sample = np.bincount(labels[::4, ::4, ::4].reshape(-1), minlength=count + 1)
        sample[0] = 0
        big = np.argsort(sample)[::-1][:_COUNTED_ONE_BY_ONE // 4]
        big = big[sample[big] > 0]
    rest = labels != 0
    for k in big:
        here = labels == k
        sizes[k] = np.count_nonzero(here)
        if len(big) < count:
            rest &= ~here
    if len(big) < count:
        sizes += np.bincount(labels[rest], minlength=count + 1)
    sizes[0] = labels.size - int(sizes[1:].sum())
    return sizes


#: Up to this many labels, each is counted by a comparison over the volume (a few ms on 17 M voxels).
_COUNTED_ONE_BY_ONE = 16


def keep_labels(labels: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """``keep[labels]`` (keep: one bool per label, index 0 False) without a 64-bit index per voxel: the
    smaller of the kept and the dropped sets is compared voxel by voxel when it is small."""
    labels = np.asarray(labels)
    kept = np.flatnonzero(keep)
    dropped = np.flatnonzero(~keep[1:]) + 1
    if len(kept) <= _COUNTED_ONE_BY_ONE:
        out = np.zeros(labels.shape, bool)
        for k in kept:
            out |= labels == k
        return out
    if len(dropped) <= _COUNTED_ONE_BY_ONE:
        out = labels != 0
        for k in dropped:
            out &= labels != k
        return out
    return keep[labels]


def _ball_radius_squared(offsets: np.ndarray):
    """r² if the SE is exactly the digital ball of that radius, else None."""
    if len(offsets) == 0:
        return None
    n2 = np.einsum("ij,ij->i", offsets, offsets)
    r2 = int(n2.max())
    if len(ball(np.sqrt(r2))) != len(offsets):
        return None
    if len(np.unique(offsets, axis=0)) != len(offsets):
        return None
    return r2


def _shift(shape, d):
    """Slices (dst, src) with dst index x reading src index x + d, or (None, None) if none overlap."""
    dst, src = [], []
    for n, di in zip(shape, d):
        di = int(di)
        if abs(di) >= n:
            return None, None
        dst.append(slice(max(0, -di), n - max(0, di)))
        src.append(slice(max(0, di), n + min(0, di)))
    return tuple(dst), tuple(src)


def as_volume(volume) -> np.ndarray:
    """A shape volume as a 3-D bool array (0/1 numbers accepted), refused with a WeatheringError otherwise."""
    a = np.asarray(volume)
    if a.ndim != 3:
        raise WeatheringError(f"a volume must be a 3-D array, got {a.ndim}-D with shape {a.shape}")
    if a.dtype != bool:
        if not np.isin(a, (0, 1)).all():
            raise WeatheringError("a shape volume must hold only True/False (or 0/1) voxels")
        a = a.astype(bool)
    return a


def _as_se(se) -> np.ndarray:
    offsets = np.asarray(se)
    if offsets.ndim != 2 or offsets.shape[1] != 3:
        raise WeatheringError(f"a structuring element must be an (n, 3) array of offsets, got shape {offsets.shape}")
    if offsets.size and not np.all(np.asarray(offsets) == np.round(offsets)):
        raise WeatheringError("a structuring element's offsets must be whole voxels")
    return offsets.astype(np.int64)


# --- Anisotropic structuring elements (issue 24): an ellipsoid elongated along the bedding planes ---------

#: The largest anisotropy accepted either way (an ellipsoid up to 8 times longer along the bedding than
#: across it, or across than along).
MAX_ANISOTROPY = 8.0
#: Relative slack on the squared radius of an ellipsoid: its squared lengths are not integers, and the
#: distance transform's float32 sums must not flip an offset lying on the surface.
_ELLIPSOID_SLACK = 1e-5


class Ellipsoid:
    """The metric of an ellipsoidal SE: q(v) = w_along² |v|² + (w_across² − w_along²)(v·n)², n the bedding
    normal in the volume's axes (i, j, k). The SE of scale R is {v : q(v) ≤ R²}: semi-axes R / w_along along
    the bedding planes and R / w_across across them. ``anisotropy`` is how many times longer the SE reaches
    along the bedding than across it; the longer semi-axis is always R (the weights' smaller one is 1), so a
    radius keeps its reach and every halo sized by the radius covers the ellipsoid.

    ``axes``: the per-axis weights when n is a grid axis (the distance transform with scaled spacing is then
    exact), else None (the brute-force transform over the SE's offsets, exact too, slower).
    """

    def __init__(self, anisotropy: float, bedding=(0.0, 0.0, 1.0)):
        a = float(anisotropy)
        if not (np.isfinite(a) and 1.0 / MAX_ANISOTROPY - 1e-12 <= a <= MAX_ANISOTROPY + 1e-12):
            raise WeatheringError(f"anisotropy must be a number from {1 / MAX_ANISOTROPY:g} to {MAX_ANISOTROPY:g} "
                                  f"(1 = a ball), got {anisotropy!r}")
        n = np.asarray(bedding, dtype=np.float64).reshape(-1)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) < 1e-9:
            raise WeatheringError(f"the bedding direction must be three finite numbers, not all 0, got {bedding!r}")
        self.anisotropy = a
        self.normal = n / np.linalg.norm(n)
        self.along, self.across = (1.0, a) if a >= 1 else (1.0 / a, 1.0)
        axis = int(np.argmax(np.abs(self.normal)))
        self.axes = None
        if abs(abs(self.normal[axis]) - 1.0) < 1e-9:
            w = [self.along] * 3
            w[axis] = self.across
            self.axes = tuple(w)

    def q(self, offsets) -> np.ndarray:
        """q(v) for an (n, 3) array of offsets, float64."""
        v = np.asarray(offsets, dtype=np.float64)
        along = np.einsum("ij,ij->i", v, v)
        across = v @ self.normal
        return self.along ** 2 * along + (self.across ** 2 - self.along ** 2) * across * across

    def threshold(self, radius: float) -> float:
        """R² with the slack that keeps offsets on the surface inside."""
        r2 = float(radius) ** 2
        return r2 + _ELLIPSOID_SLACK * max(1.0, r2)

    def offsets(self, radius: float) -> np.ndarray:
        """The SE of scale `radius`: every integer offset with q(v) ≤ R², as an (n, 3) int array."""
        r = int(np.floor(np.sqrt(self.threshold(radius)))) + 1
        axis = np.arange(-r, r + 1)
        grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
        return grid[self.q(grid) <= self.threshold(radius)].astype(np.int64)


def ellipsoid(radius: float, anisotropy: float, bedding=(0.0, 0.0, 1.0)) -> np.ndarray:
    """The ellipsoidal SE as offsets, for :func:`erosion`, :func:`dilation` and :func:`opening`."""
    return Ellipsoid(anisotropy, bedding).offsets(radius)


def metric_edt_squared(mask: np.ndarray, metric: Ellipsoid, *, black_border: bool, reach2: float) -> np.ndarray:
    """q of the offset from each True voxel of `mask` to the nearest False one under the ellipsoid's metric
    (float32), exact up to `reach2` (the brute-force path gives inf beyond it; the axis path is exact everywhere)."""
    mask = np.asarray(mask, dtype=bool)
    if metric.axes is not None:
        if mask.all() and not black_border:
            return np.full(mask.shape, np.inf, dtype=np.float32)
        if _edt is not None:
            labels = np.ascontiguousarray(mask).view(np.uint8)
            return _edt.edtsq(labels, anisotropy=metric.axes, black_border=black_border, parallel=_THREADS)
        m = np.pad(mask, 1, constant_values=False) if black_border else mask
        d = ndimage.distance_transform_edt(m, sampling=metric.axes)
        if black_border:
            d = d[1:-1, 1:-1, 1:-1]
        return np.square(d).astype(np.float32)
    # Any other direction: the nearest False voxel found offset by offset, nearest first (the SE's own
    # definition, so exact): one pass over the volume per offset within reach.
    offs = metric.offsets(np.sqrt(reach2))
    qs = metric.q(offs)
    order = np.argsort(qs, kind="stable")
    offs, qs = offs[order], qs[order].astype(np.float32)
    r = int(np.abs(offs).max()) if len(offs) else 0
    padded = np.pad(~mask, r, constant_values=black_border)
    out = np.full(mask.shape, np.inf, dtype=np.float32)
    n0, n1, n2 = mask.shape
    for (i, j, k), qv in zip(offs, qs):
        hit = padded[r + i:r + i + n0, r + j:r + j + n1, r + k:r + k + n2]
        np.putmask(out, hit & (out == np.inf), qv)
    return out


def metric_distance_to_background(volume: np.ndarray, metric: Ellipsoid, reach2: float) -> np.ndarray:
    """:func:`squared_distance_to_background` under the ellipsoid's metric: float32 q to the nearest
    background voxel (the array border counts as background), exact up to `reach2`; 0 off the stone."""
    a = as_volume(volume)
    out = np.zeros(a.shape, dtype=np.float32)
    box = bounding_box(a)
    if box is None:
        return out
    out[box] = metric_edt_squared(a[box], metric, black_border=True, reach2=reach2)
    out[~a] = 0  # the brute-force path measures from every voxel
    return out


def dilate_ellipsoid(volume: np.ndarray, threshold: float, metric: Ellipsoid, *, near=None) -> np.ndarray:
    """:func:`dilate_ball` for the ellipsoid {v : q(v) ≤ threshold}; its Euclidean reach is √threshold
    (the longer semi-axis), so `near` and the box margin are those of the ball of that radius."""
    b = np.asarray(volume, dtype=bool)
    out = np.zeros(b.shape, dtype=bool)
    box = bounding_box(b, margin=int(np.floor(np.sqrt(threshold))))
    if box is None:
        return out
    measured = ~b[box]
    if near is not None:
        measured &= near[box]
    np.less_equal(metric_edt_squared(measured, metric, black_border=False, reach2=threshold), threshold,
                  out=out[box])
    return out
