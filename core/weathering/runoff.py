"""Rain that runs down the stone (issue 24): flow accumulation on the surface voxels, drip lines, wetness.

Rain lands on the surface voxels the weather reaches (``exposure.directional_exposure``: sheltered faces get
none), then runs downhill along gravity, the volume's −k axis (the world's −z: grids are axis-aligned with
the world). Each surface voxel (stone with a face-neighbour of air, or on the array's border) passes all its
water on:

* **downhill**, to the 26-neighbours on the surface whose height is lower along the steepest descent
  (height drop over the step's length); neighbours equally steep (within a relative 1e-4) share it equally,
  so the flow keeps the stone's symmetries. The height is the voxel centre's projection onto the smoothed
  surface (one Newton step on a Gaussian of σ = 1 voxel of the stone), not the voxel's row, so a gentle slope
  whose voxels make flat terraces still runs smoothly down;
* **off a lip**: a surface voxel with air straight below drips. Its water falls down the column onto the first
  stone below (or leaves the stone), and such a voxel takes water only from the one straight above it: a
  drip line forms where the surface turns under, and the underside beyond it stays dry.
* **through a hollow**: the heights are first filled to where each hollow's water spills over (``_fill``),
  so water that runs into a pit leaves over its lowest rim instead of stopping in it.

``surface_flow(..., spread=σ)`` then averages the flow over the surface within about σ voxels, the width
running water wears; the runoff-directed weathering reads that, over its 99th percentile
(``runoff_wetness``), each pass of the job on the surface the last pass left (rills, ``core.weathering.opening``'s
``redirect``).

Water is conserved (except what drips off the stone or runs off the array), so on a plane the flow grows
linearly with the distance from the crest and, on a face of width w, the water leaving it is the rain on it.
The accumulation is one sweep in topological order (``_accumulate``): a voxel passes its water on once all
that runs into it has arrived, each route visited once (a downhill route can't loop: every step lowers the
height, and a drop lowers the row by at least two voxels).

:func:`wetness` maps the flow to [0, 1] relative to the stone's own runoff (the flow over its 95th percentile
on wet voxels, capped at 1), so it reads the same at any resolution; ``runoff_factor`` turns it into the
weathering intensity's factor (``directing``): 1 − s + s · wetness for a runoff strength s.
"""
from __future__ import annotations

from typing import Optional

import numpy as np
from scipy import ndimage

from ..errors import WeatheringError, finite_number
from ..parallel import THREADS, map_threads
from ..volume.morphology import as_volume, bounding_box

#: Relative slope difference within which two descents count as a tie (the water is split between them).
_TIE = 1e-4
#: The rise (voxels) per step across a filled hollow, which lets its water find the rim it spills over.
_FILL_STEP = 1e-3
#: The share of wet voxels whose flow is below the level that reads as fully wet (the wetness attribute).
_WET_PERCENTILE = 95.0
#: What the runoff-directed weathering reads (``runoff_wetness``): the flow spread over this σ (voxels,
#: ``surface_flow``'s spread), the width running water wets, and read against this percentile.
RILL_SPREAD = 1.0
RILL_PERCENTILE = 99.0


def check_runoff(strength) -> float:
    """A runoff strength, refused unless a number from 0 to 1."""
    value = finite_number("runoff", strength, minimum=0)
    if value > 1:
        raise WeatheringError(f"runoff must be a number from 0 (the rain does not run) to 1, got {strength!r}")
    return value


def surface_voxels(shape) -> np.ndarray:
    """Stone voxels with a face-neighbour of air (the array's border counts as air)."""
    a = as_volume(shape)
    inner = ndimage.binary_erosion(a, structure=ndimage.generate_binary_structure(3, 1), border_value=0)
    return a & ~inner


def surface_flow(shape, *, rain=None, rain_direction=(0.0, 0.0, 1.0), distance=None, spread: float = 0.0) -> np.ndarray:
    """float32 volume: the water each surface voxel carries (its own rain plus all that runs into it), 0 off
    the surface. rain: the water landing per voxel (a volume of A's shape, read on the surface voxels; or a
    callable giving it, called once the routes are made, so that the caller can compute it meanwhile), or
    None for the exposure to rain coming from `rain_direction` (``directional_exposure``). distance:
    ``squared_distance_to_background(shape)`` if the caller has it (its 1s are the surface voxels).
    spread: σ (voxels) over which the flow is then averaged on the surface (0: not), the width running
    water wets and wears: a binomial kernel on the surface voxels and their 26-neighbours, 2σ² passes of
    [1, 2, 1]/4 along each axis (σ = 1: two passes), each normalised by the weights of the neighbours on
    the surface, so a voxel between a rill and a dry face reads between them."""
    a = as_volume(shape)
    out = np.zeros(a.shape, np.float32)
    if bounding_box(a) is None:
        return out
    if rain is None:
        from .exposure import directional_exposure

        rain = directional_exposure(a, rain_direction)
    if not callable(rain) and np.shape(rain) != a.shape:
        raise WeatheringError(f"the rain volume's shape {np.shape(rain)} differs from the shape volume's {a.shape}")
    if distance is None:
        surf = surface_voxels(a)
    elif np.shape(distance) != a.shape:
        raise WeatheringError(f"the distance volume's shape {np.shape(distance)} differs from the shape volume's {a.shape}")
    else:
        surf = a & (np.asarray(distance) == 1)  # nearest air a face away (the border counts as air)
    where = np.flatnonzero(surf)
    del surf
    def rain_at():
        volume = rain() if callable(rain) else rain
        if np.shape(volume) != a.shape:
            raise WeatheringError(f"the rain volume's shape {np.shape(volume)} differs from the shape volume's "
                                  f"{a.shape}")
        return np.asarray(volume).reshape(-1)[where]

    total = _flow(a, rain_at, where, passes=int(round(2 * float(spread) ** 2)), lookup=out.view(np.int32))
    out.reshape(-1)[where] = total  # the lookup's only non-zero entries
    return out


_OFFSETS = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)])


def _flow(occ, rain, where, passes=0, lookup=None):
    """The water carried by the surface voxels at the (sorted) flat indices `where`, given their rain (a
    callable giving it there, asked for once the routes are made); then
    `passes` passes of the surface's binomial average (``surface_flow``'s spread). lookup: an int32 volume
    of occ's shape, all 0, to work in (``surface_flow`` lends its output); left 0 but at `where`."""
    shape = occ.shape
    n = where.size
    idx = np.unravel_index(where, shape)
    flat = occ.reshape(-1)
    height = _height(occ, idx)
    # air straight below (or the array's floor): this voxel drips
    drips = idx[2] == 0
    drips[~drips] = ~flat[where[~drips] - 1]
    stride = np.array([shape[1] * shape[2], shape[2], 1])

    # Downhill: the steepest lower neighbours, ties shared. A neighbour with air below takes water only
    # from straight above (it is on an underside). Neighbours are found among the sorted surface indices.
    # one row per offset, each contiguous
    valid = np.zeros((len(_OFFSETS), n), bool)
    near = np.zeros((len(_OFFSETS), n), bool) if passes else None
    target = np.zeros((len(_OFFSETS), n), np.int32)  # n < 2³¹: a volume's int32 numbers them
    # each surface voxel's place among `where` + 1 (0: not on the surface), a volume's worth of int32: one
    # gather a neighbour instead of a binary search
    number = np.zeros(flat.size, np.int32) if lookup is None else lookup.reshape(-1)
    number[where] = np.arange(1, n + 1, dtype=np.int32)
    dry = ~drips
    border = any(int(x.min()) == 0 or int(x.max()) == m - 1 for x, m in zip(idx, shape))
    for c, off in enumerate(_OFFSETS):
        if border:
            inside = np.ones(n, bool)
            for axis in range(3):
                if off[axis] < 0:
                    inside &= idx[axis] > 0
                elif off[axis] > 0:
                    inside &= idx[axis] < shape[axis] - 1
            pos = number[np.where(inside, where + int(off @ stride), 0)] - 1
            found = inside & (pos >= 0)
        else:
            pos = number[where + int(off @ stride)] - 1
            found = pos >= 0
        np.maximum(pos, 0, out=pos)
        if passes:
            near[c] = found
        ok = found & dry
        if not (off[0] == 0 and off[1] == 0 and off[2] == -1):
            ok &= dry[pos]
        valid[c] = ok
        target[c] = pos
    # the routes a voxel may pass water along, grouped by that voxel
    cols, rows = np.nonzero(valid)
    order = np.argsort(rows, kind="stable")
    rows, cols = rows[order], cols[order]
    down = target[cols, rows]
    del order
    height = _fill(height, rows, down, drips)
    length = np.linalg.norm(_OFFSETS, axis=1).astype(np.float32)
    drop = height[rows] - height[down]
    keep = drop > 0
    rows, cols, down = rows[keep], cols[keep], down[keep]
    slope = np.full((len(_OFFSETS), n), -np.inf, np.float32)
    slope[cols, rows] = drop[keep] / length[cols]
    del valid, drop, keep
    best = slope.max(axis=0)
    runs = np.isfinite(best) & ~drips
    # the routes as steep as the steepest (ties shared); `rows` is sorted, so the edges stay grouped by voxel
    chosen = (slope[cols, rows] >= best[rows] * np.float32(1 - _TIE)) & runs[rows]
    src, down = rows[chosen], down[chosen]
    count = np.bincount(src, minlength=n)
    rows, cols, weights = [down], [src], [1.0 / count[src]]
    del slope, chosen

    # Off a lip: down the column onto the first stone below, if any (the voxel there has air above: it is
    # on the surface).
    dripping = np.flatnonzero(drips & (idx[2] > 0))
    if dripping.size:
        i, j, kk = (x[dripping] for x in idx)
        columns = occ[i, j, :]  # (drips, rows of the column)
        below = columns & (np.arange(shape[2])[None, :] < (kk - 1)[:, None])
        hit = below.any(axis=1)
        land = shape[2] - 1 - np.argmax(below[:, ::-1], axis=1)
        key = i[hit] * stride[0] + j[hit] * stride[1] + land[hit]
        pos = number[key].astype(np.int64) - 1
        found = pos >= 0
        rows.append(pos[found])
        cols.append(dripping[hit][found])
        weights.append(np.ones(int(found.sum())))
    total = _accumulate(np.concatenate(cols), np.concatenate(rows), np.concatenate(weights),
                        np.asarray(rain(), np.float64))
    weight = np.float64(2.0) ** (3 - np.abs(_OFFSETS).sum(axis=1))  # [1, 2, 1] along each axis, the centre 8
    for _ in range(passes):
        num = 8.0 * total
        den = np.full(n, 8.0)
        for c in range(len(_OFFSETS)):
            num += weight[c] * np.where(near[c], total[target[c]], 0.0)
            den += weight[c] * near[c]
        total = num / den
    return total.astype(np.float32)


def _accumulate(src, dst, share, rain):
    """Each node's rain plus all the water routed into it along the edges src → dst (each passing `share` of
    what src carries), the graph being acyclic (every route goes down). One sweep in topological order:
    a node passes its water on once everything upstream of it has arrived, so each edge is visited once,
    level by level (the sources first), instead of routing the whole surface's water again until none moves."""
    n = rain.size
    total = rain.copy()
    order = np.argsort(src, kind="stable")
    src, dst, share = src[order], dst[order], share[order]
    start = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(src, minlength=n), out=start[1:])
    waiting = np.bincount(dst, minlength=n)  # edges still to arrive at each node
    front = np.flatnonzero(waiting == 0)
    while front.size:
        count = start[front + 1] - start[front]
        front = front[count > 0]
        count = count[count > 0]
        if not front.size:
            break
        # the edges leaving the front, gathered as consecutive runs
        first = np.repeat(start[front] - np.cumsum(count) + count, count)
        edges = first + np.arange(first.size)
        to = dst[edges]
        np.add.at(total, to, total[src[edges]] * share[edges])
        np.subtract.at(waiting, to, 1)
        front = np.unique(to[waiting[to] == 0])
    return total


def _fill(height, rows, down, outlets):
    """The heights with every hollow filled to the level where its water spills over (Planchon and Darboux's
    depression filling on the surface graph): the least W ≥ height with W = height at the outlets (the
    drips) and, elsewhere, W ≥ W(lowest neighbour it may pass water to) + a small step. Water that runs into
    a hollow fills it and leaves over its lowest rim, instead of stopping there; where the surface already
    descends (by more than the step) W is the height itself. rows → down: the routes a voxel may pass water
    along, sorted by rows. Settled from the outlets uphill, updating only the voxels next to those that
    changed, so a stone without hollows costs about one pass over its surface; the fixed point is unique,
    so the result does not depend on the order."""
    n = height.size
    filled = np.where(outlets, height, np.inf)
    start = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(rows, minlength=n), out=start[1:])
    # who may pass water to each voxel (reached when that voxel's level changes), grouped by that voxel
    order = np.argsort(down, kind="stable")
    upstream = rows[order]
    first = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(down, minlength=n), out=first[1:])
    del order
    front = np.flatnonzero(outlets)
    while front.size:
        ask = np.unique(upstream[_runs(first, front)])  # each has a route to the front: none is empty
        count = start[ask + 1] - start[ask]
        below = np.minimum.reduceat(filled[down[_runs(start, ask, count)]], np.cumsum(count) - count)
        level = np.maximum(height[ask], below + _FILL_STEP)
        lower = level < filled[ask]
        front = ask[lower]
        filled[front] = level[lower]
    # a voxel no outlet drains (none on a stone resting on the array's floor): its own height
    return np.where(np.isfinite(filled), filled, height)


def _runs(start, nodes, count=None):
    """The positions start[v] ≤ p < start[v + 1] of every v in `nodes`, run after run."""
    if count is None:
        count = start[nodes + 1] - start[nodes]
    return np.repeat(start[nodes] - np.cumsum(count) + count, count) + np.arange(int(count.sum()))


def _height(occ, idx):
    """Each surface voxel's height: its centre's row moved onto the smoothed surface (level ½ of a Gaussian
    of σ = 1 voxel of the stone) by one Newton step along the gradient."""
    lo = [max(0, int(x.min()) - 3) for x in idx]
    hi = [min(n, int(x.max()) + 4) for x, n in zip(idx, occ.shape)]
    region = np.pad(occ[tuple(slice(p, q) for p, q in zip(lo, hi))].view(np.uint8), 1)  # beyond the array: air
    f = np.empty(region.shape, np.float32)
    halo = 3

    def slab(rows):
        # slabs along axis 0 on every thread (scipy's filters release the GIL), each with the blur's reach
        a0, a1 = max(0, rows[0] - halo), min(region.shape[0], rows[-1] + 1 + halo)
        part = ndimage.gaussian_filter(region[a0:a1], 1.0, mode="constant", truncate=2.0, output=np.float32)
        f[rows[0]:rows[-1] + 1] = part[rows[0] - a0:rows[-1] + 1 - a0]

    map_threads(slab, [r for r in np.array_split(np.arange(region.shape[0]), THREADS) if r.size])
    at = tuple(x - p + 1 for x, p in zip(idx, lo))
    # central differences at the surface voxels only
    g = []
    for axis in range(3):
        up = list(at)
        down = list(at)
        up[axis] = at[axis] + 1
        down[axis] = at[axis] - 1
        g.append((f[tuple(up)] - f[tuple(down)]) * np.float32(0.5))
    g2 = g[0] * g[0] + g[1] * g[1] + g[2] * g[2]
    with np.errstate(invalid="ignore", divide="ignore"):
        step = np.where(g2 > 1e-8, (f[at] - np.float32(0.5)) / g2, 0).astype(np.float32)
    step = np.clip(step, -1.5, 1.5)  # within the voxel's reach of the surface, however thin the feature
    return (idx[2].astype(np.float32) - step * g[2]).astype(np.float64)


def wetness(flow, *, reference: Optional[float] = None, percentile: float = _WET_PERCENTILE) -> np.ndarray:
    """[0, 1] float32 of a :func:`surface_flow` volume: flow over `reference` (default its `percentile`-th
    percentile on the wet voxels, 95), capped at 1; 0 where no water runs."""
    f = np.asarray(flow, dtype=np.float32)
    wet = f[f > 0]
    if wet.size == 0:
        return np.zeros(f.shape, np.float32)
    ref = float(np.percentile(wet, percentile)) if reference is None else float(reference)
    return np.minimum(f / np.float32(max(ref, 1e-12)), 1.0).astype(np.float32)


def runoff_wetness(flow) -> np.ndarray:
    """The wetness the runoff-directed weathering reads, of a flow spread over the width running water wears
    (``surface_flow(..., spread=RILL_SPREAD)``): over its ``RILL_PERCENTILE``-th percentile. The high
    percentile keeps the contrast between a rill and the faces beside it: over the 95th the water of a whole
    band of the face reads 1, and a band worn alike grows no rills."""
    return wetness(flow, percentile=RILL_PERCENTILE)


def runoff_factor(wet, strength: float) -> np.ndarray:
    """The weathering intensity's runoff factor: 1 − s + s · wetness (s = 0: 1 everywhere)."""
    s = np.float32(check_runoff(strength))
    return (np.float32(1) - s) + s * np.asarray(wet, np.float32)
