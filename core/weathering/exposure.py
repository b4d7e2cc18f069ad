"""Where the weather reaches the stone: exposure to rain and wind, and accessibility (§4.3, Miller 1994).

Both are volumes on the shape's grid, meant as inputs to the directable operator
(``opening.weather(..., intensity=...)``) or as surface attributes (moss in the hollows).

**Directional exposure.** Rain and wind come from one direction d. A surface point gets

    exposure = clip(n·d, 0, 1) · T,    T = exp(−τ / shelter)

with n the outward normal from the gradient of the smoothed volume and τ the length of stone (voxels)
that the line from the point towards d crosses, so T is the share of the weather that gets through. T
comes from one scan over the grid along lines of d, slice by slice along the axis closest to d: each
slice takes the previous slice's shadow, resampled at the offset the oblique line moves by per slice (a
shear done one slice at a time), and darkens it by the stone it holds. No ray is marched per voxel. Both
factors are soft, so the result has no voxel stair-steps:

* the normal comes from a Gaussian of ``smoothing`` voxels, and the facing term fades out where the
  gradient is weaker than half a flat face's (deep inside the stone and far in the air it is 0);
* the stone that casts the shadow is the volume's block average, and each slice of the scan also spreads
  the shadow across the line by a fixed variance of ¼ (coarse voxel)², so shadows get a penumbra that
  widens with the square root of the distance from the edge that casts them, the same along every
  direction (a shear alone would blur oblique shadows and leave axis-aligned ones sharp); spreading the
  light that gets through, not the depth of stone, mixes neighbouring lines as a cone of directions
  would, so a dark shadow does not bleed far;
* T is read 1.5 coarse voxels out along the normal, so a surface does not shade itself.

The work runs on a grid ``floor(smoothing)`` times coarser than the shape's (capped at 4; nothing finer
than the smoothing survives it) and is interpolated back trilinearly, which keeps it at a fraction of a
weathering pass. A gap between two faces narrower than that lift plus the smoothing (≈ 5 voxels with the
defaults) is not resolved: its faces read as one.

**Accessibility** (Miller 1994): the radius of the largest ball that touches the surface at a point
without entering the stone. From one distance transform of the air: the ball tangent at the surface
behind an air voxel x has its centre on the line from x along the surface normal (from the blurred
stone), and the balls along that line are nested, so the largest is found by walking the line one voxel
at a time until the distance at the centre falls short of the radius (then refined by bisection). It is
the max-ball radius of the air's opening restricted to the balls that touch the surface at that point.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage

from ..errors import WeatheringError, positive_number
from ..volume.grid import Grid
from ..volume.morphology import as_volume, bounding_box, edt_squared
from ..parallel import THREADS, map_threads

#: Variance (coarse voxels²) each slice of the shadow scan spreads the running sum by, across the line.
_PENUMBRA_VARIANCE = 0.25
#: How far out along the normal (coarse voxels) the shadow is read, so a surface does not shade itself.
_LIFT = 1.5
_MAX_FACTOR = 4


def directional_exposure(shape, direction, *, smoothing: float = 2.0, shelter: float = 1.0) -> np.ndarray:
    """float32 volume in [0, 1]: how much of the weather coming FROM `direction` reaches each surface voxel.

    direction: (x, y, z) along the volume's axes i, j, k, the way the weather comes from; (0, 0, 1) is rain
    from above. Surface voxels facing it with nothing of the stone between them and the open get 1;
    faces turned away get 0, sheltered ones ``exp(−τ / shelter)`` with τ the voxels of stone in the way.
    smoothing: the Gaussian (voxels) of the normals and the scale of the soft falloff; shelter: the voxels
    of stone that let through 1/e of the weather. Values are meaningful on the surface (within about
    `smoothing` voxels of it) and 0 deep inside the stone and far out in the air.
    """
    a = as_volume(shape)
    d = check_direction(direction)
    smoothing = positive_number("exposure smoothing (voxels)", smoothing)
    shelter = positive_number("shelter (voxels of stone)", shelter)
    out = np.zeros(a.shape, np.float32)
    box = bounding_box(a)
    if box is None:
        return out
    f = int(min(_MAX_FACTOR, max(1, np.floor(smoothing))))
    sigma = smoothing / f
    margin = int(np.ceil(2 * sigma)) + 2  # coarse voxels of air around the stone: the blur's reach (2σ), the lift
    lo = [b.start - margin * f for b in box]
    hi = [b.stop + margin * f for b in box]
    hi = [h + (-(h - lo_) % f) for lo_, h in zip(lo, hi)]
    region = _crop(a, lo, hi)

    occ = _block_mean(region, f)  # coarse stone fraction
    del region
    exposure = np.zeros(occ.shape, np.float32)
    # Slabs along axis 0 on every thread (scipy's filters and numpy's large operations release the GIL);
    # each reads a halo wide enough for the blur and the central differences, so the voxels are the same.
    halo = int(2.0 * sigma + 0.5) + 2
    rows = [r for r in np.array_split(np.arange(occ.shape[0]), THREADS) if r.size]
    parts = map_threads(lambda r: _facing(occ, r[0], r[-1] + 1, halo, sigma, d), rows)
    where = np.concatenate([p[0] for p in parts])
    if where.size:
        facing = np.concatenate([p[1] for p in parts])
        points = [np.concatenate([p[2][axis] for p in parts]) for axis in range(3)]
        del parts
        shade = _shadow(occ, d, float(f), shelter)
        chunks = [c for c in np.array_split(np.arange(where.size), THREADS) if c.size]
        light = map_threads(lambda c: ndimage.map_coordinates(shade, [p[c[0]:c[-1] + 1] for p in points], order=1,
                                                              mode="nearest"), chunks)
        exposure.reshape(-1)[where] = facing * (1 - np.concatenate(light))
    lit = bounding_box(exposure > 0, margin=1)  # interpolation reaches one coarse voxel; the rest stays 0
    if lit is None:
        return out
    # facing and light both lie in [0, 1], and interpolation keeps them there
    lo = [l_ + s.start * f for l_, s in zip(lo, lit)]
    if f == 1:
        hi = [l_ + (s.stop - s.start) for l_, s in zip(lo, lit)]
        dst = tuple(slice(max(0, l_), min(n, h)) for l_, h, n in zip(lo, hi, a.shape))
        out[dst] = exposure[lit][tuple(slice(s.start - l_, s.stop - l_) for s, l_ in zip(dst, lo))]
    else:
        _upsample_into(exposure[lit], f, lo, out)
    return out


def _facing(occ, start, stop, halo, sigma, d):
    """For the coarse rows start ≤ i < stop: (flat indices of the voxels whose smoothed normal faces d,
    clip(n·d) there faded where the gradient is weaker than half a flat face's, and the points _LIFT out
    along n where the shadow is read)."""
    a0, a1 = max(0, start - halo), min(occ.shape[0], stop + halo)
    smooth = ndimage.gaussian_filter(occ[a0:a1], sigma, mode="constant", truncate=2.0)
    grad = [x[start - a0:stop - a0] for x in np.gradient(smooth)]
    del smooth
    toward = -(grad[0] * np.float32(d[0]) + grad[1] * np.float32(d[1]) + grad[2] * np.float32(d[2]))
    where = np.flatnonzero(toward > 0)  # faces turned away get nothing
    g = [x.reshape(-1).take(where) for x in grad]
    norm = np.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2])
    # A flat face's gradient peaks at 1 / (σ √(2π)); half of it bounds the band where a normal is sound.
    strength = np.minimum(norm * np.float32(2.0 * sigma * np.sqrt(2.0 * np.pi)), 1.0)
    facing = np.minimum(toward.reshape(-1).take(where) / norm, 1.0) * strength
    lift = np.float32(_LIFT) / norm
    index = np.unravel_index(where, toward.shape)
    points = [w + (start if axis == 0 else 0) - lift * x for axis, (w, x) in enumerate(zip(index, g))]
    return where + start * occ.shape[1] * occ.shape[2], facing, points


def check_direction(direction) -> np.ndarray:
    """The weather's direction as a unit vector, refused unless three finite numbers, not all 0."""
    try:
        d = np.asarray(direction, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise WeatheringError(f"the weather's direction must be three numbers (x, y, z), got {direction!r}") from None
    if d.shape != (3,) or not np.all(np.isfinite(d)):
        raise WeatheringError(f"the weather's direction must be three finite numbers (x, y, z), got {direction!r}")
    length = float(np.sqrt(d @ d))
    if length == 0:
        raise WeatheringError("the weather's direction is (0, 0, 0); give the way it comes from, e.g. (0, 0, 1) "
                              "for rain from above")
    return d / length


def _crop(a, lo, hi):
    """a[lo:hi] along each axis, with False beyond the array's edges."""
    out = np.zeros([h - l_ for l_, h in zip(lo, hi)], bool)
    dst = tuple(slice(max(0, -l_), min(h, n) - l_) for l_, h, n in zip(lo, hi, a.shape))
    src = tuple(slice(max(0, l_), min(h, n)) for l_, h, n in zip(lo, hi, a.shape))
    out[dst] = a[src]
    return out


def _block_mean(region, f):
    """float32 mean of f×f×f blocks (every side of `region` is a multiple of f)."""
    x = region.view(np.uint8)  # f³ ≤ 64 stone voxels per block fit a byte
    for axis in range(3 if f > 1 else 0):
        index = [slice(None)] * 3
        index[axis] = slice(0, None, f)
        total = x[tuple(index)].copy()
        for i in range(1, f):
            index[axis] = slice(i, None, f)
            total += x[tuple(index)]
        x = total
    return x.astype(np.float32) * np.float32(1.0 / f ** 3)


def _shadow(occ, d, voxel, shelter):
    """1 − the fraction of the weather that reaches each coarse voxel through the stone strictly upstream
    of it on the line towards d (Beer–Lambert: 1/e per `shelter` fine voxels of stone, `voxel` fine voxels
    per coarse one): a running product slice by slice along the axis nearest d, resampled each slice at
    the line's offset and spread by the penumbra variance. Spreading what gets through (not the depth of
    stone) mixes neighbouring lines the way a cone of directions would: a dark shadow does not bleed far."""
    k = int(np.argmax(np.abs(d)))
    a_, b_ = [i for i in range(3) if i != k]
    vol = np.moveaxis(occ, k, 0)
    if d[k] > 0:  # the weather comes from the high end of axis k: scan from there
        vol = vol[::-1]
    shift = (d[a_] / abs(d[k]), d[b_] / abs(d[k]))  # where the line is one slice upstream
    absorb = np.float32(-voxel / abs(d[k]) / shelter)
    shade = np.empty(vol.shape, np.float32)
    shade[0] = 0.0
    # the shadow, not the light, is carried: the open sky beyond the edges is then the resampling's zeros
    carry = np.zeros(vol.shape[1:], np.float32)
    for i in range(1, vol.shape[0]):
        carry = 1 - (1 - carry) * np.exp(absorb * vol[i - 1])
        carry = _resample(_resample(carry, shift[0], 0), shift[1], 1)
        shade[i] = carry
    if d[k] > 0:
        shade = shade[::-1]
    return np.moveaxis(shade, 0, k)


def _resample(x, s, axis):
    """out[p] = x[p + s] along `axis` (linear, zero beyond the edges), spread so that the variance it adds
    is the penumbra's whatever the fraction of s (linear interpolation alone adds t(1 − t))."""
    q = int(np.floor(s))
    t = s - q
    e = max(0.0, _PENUMBRA_VARIANCE - t * (1 - t))
    taps = {q - 1: (1 - t) * e / 2, q: (1 - t) * (1 - e) + t * e / 2, q + 1: (1 - t) * e / 2 + t * (1 - e),
            q + 2: t * e / 2}
    out = np.zeros_like(x)
    n = x.shape[axis]
    for off, w in taps.items():
        if w <= 0 or abs(off) >= n:
            continue
        dst = [slice(None)] * 2
        src = [slice(None)] * 2
        dst[axis] = slice(max(0, -off), n - max(0, off))
        src[axis] = slice(max(0, off), n + min(0, off))
        out[tuple(dst)] += np.float32(w) * x[tuple(src)]
    return out


def _upsample_into(c, f, lo, out):
    """out[lo + j] = the trilinear interpolation of `c` onto the grid f times finer (voxel centres aligned,
    edge values held) at fine index j, wherever lo + j lies in `out`. One axis
    at a time, the innermost first so that the last and largest pass writes whole planes straight into
    `out`, in slabs on every thread; only the window inside `out` is computed."""
    window = [(max(0, -l_), min(n * f, size - l_)) for l_, n, size in zip(lo, c.shape, out.shape)]
    if any(j0 >= j1 for j0, j1 in window):
        return
    x = c
    for axis in (2, 1):
        fine = list(x.shape)
        fine[axis] = window[axis][1] - window[axis][0]
        y = np.empty(fine, np.float32)
        rows = [r for r in np.array_split(np.arange(x.shape[0]), THREADS) if r.size]
        map_threads(lambda r: _upsample_window(x[r[0]:r[-1] + 1], f, axis, *window[axis], out=y[r[0]:r[-1] + 1]),
                    rows)
        x = y
    (j0, j1), (k0, k1), (m0, m1) = window
    dst = out[lo[0] + j0:lo[0] + j1, lo[1] + k0:lo[1] + k1, lo[2] + m0:lo[2] + m1]
    cols = [c_ for c_ in np.array_split(np.arange(x.shape[1]), THREADS) if c_.size]
    map_threads(lambda c_: _upsample_rows(x[:, c_[0]:c_[-1] + 1], f, j0, j1, dst[:, c_[0]:c_[-1] + 1]), cols)


def _upsample_window(x, f, axis, j0, j1, out):
    """Fine indices j0 ≤ j < j1 of the upsampling of x along `axis` (1 or 2), into `out`."""
    n = x.shape[axis]
    i0, i1 = j0 // f, (j1 - 1) // f  # the coarse voxels whose blocks hold the window
    a0, a1 = max(i0 - 1, 0), min(i1 + 2, n)  # and their neighbours, which the interpolation reads
    index = [slice(None)] * 3
    index[axis] = slice(a0, a1)
    part = x[tuple(index)]
    shape = list(part.shape)
    shape[axis] *= f
    fine = np.empty(shape, np.float32)
    _upsample_axis(part, f, axis, fine)
    index[axis] = slice(j0 - a0 * f, j1 - a0 * f)
    out[...] = fine[tuple(index)]


def _upsample_rows(x, f, j0, j1, dst):
    """dst[j − j0] = the upsampling of x along axis 0 at fine row j, for j0 ≤ j < j1."""
    n = x.shape[0]
    for r in range(f):
        u = (r + 0.5) / f - 0.5  # where fine row r of each block sits, in coarse voxels from the centre
        w = np.float32(abs(u))
        first, last = -(-(j0 - r) // f), (j1 - 1 - r) // f  # coarse rows whose phase-r fine row is wanted
        if first > last:
            continue
        rows = dst[first * f + r - j0:last * f + r - j0 + 1:f]
        np.multiply(x[first:last + 1], np.float32(1) - w, out=rows)
        if not w:
            continue
        step = -1 if u < 0 else 1  # the neighbour it leans towards; the edge rows hold their value
        lo_, hi_ = max(first, -step), min(last, n - 1 - step)
        if lo_ <= hi_:
            rows[lo_ - first:hi_ - first + 1] += w * x[lo_ + step:hi_ + step + 1]
        for i in {first, last}:
            if lo_ <= i <= hi_:
                continue
            rows[i - first] += w * x[i]


def _upsample_axis(x, f, axis, out):
    def part(a, sl):
        index = [slice(None)] * 3
        index[axis] = sl
        return a[tuple(index)]

    for r in range(f):
        u = (r + 0.5) / f - 0.5  # where fine voxel r of each block sits, in coarse voxels from the centre
        w = np.float32(abs(u))
        dst = part(out, slice(r, None, f))
        np.multiply(x, np.float32(1) - w, out=dst)
        if not w:
            continue
        if u < 0:  # between this coarse voxel and the previous one (the first holds its value)
            part(dst, slice(1, None))[...] += w * part(x, slice(None, -1))
            part(dst, slice(0, 1))[...] += w * part(x, slice(0, 1))
        else:
            part(dst, slice(None, -1))[...] += w * part(x, slice(1, None))
            part(dst, slice(-1, None))[...] += w * part(x, slice(-1, None))


def accessibility(shape, *, max_radius: float = 16.0) -> np.ndarray:
    """float32 volume: for each air voxel within 2 voxels of the stone, the radius (voxels) of the largest
    ball that touches the stone's surface there without entering it, up to `max_radius`; 0 elsewhere
    (stone, and air farther out). Surfaces lie half a voxel from the stone voxels' centres; the air goes on
    beyond the array's edges.

    Open faces get `max_radius`; a slot g voxels wide gets g / 2; in a V-groove of half-angle α a point
    s from the apex along a face gets s · tan α (measured, like the slot, to the voxels' surface): a
    hollow is as accessible as the largest probe that reaches into it. Typical error: ¼ voxel.
    """
    a = as_volume(shape)
    max_radius = positive_number("max radius (voxels)", max_radius)
    out = np.zeros(a.shape, np.float32)
    box = bounding_box(a)
    if box is None:
        return out
    margin = int(np.ceil(max_radius)) + 3
    lo = [b.start - margin for b in box]
    hi = [b.stop + margin for b in box]
    stone = _crop(a, lo, hi)
    dist = np.sqrt(edt_squared(~stone, black_border=False))  # air: distance to the nearest stone voxel
    where = np.nonzero(~stone & (dist <= 2.0))
    pos = np.stack(where, axis=1).astype(np.float32)
    # The normal from the blurred stone, not from the distance transform, whose gradient on a stair-
    # stepped face snaps to the axes.
    normal = -_unit_gradient(ndimage.gaussian_filter(stone.astype(np.float32), 1.5, truncate=3.0), where)
    start = dist[where]
    # The ball whose centre lies t out along the normal and touches the surface behind x has radius
    # t + b − ½, b the offset of the line from the stone's centres: d(x) on a face along the axes, less on
    # a stair-stepped oblique one, read as min(d(x), d(x + n) − 1). While nothing but that surface binds,
    # the distance at the centre keeps up with t + b; the opposite side of a hollow stops it. Balls along
    # the line are nested, so the walk (a voxel at a time, then bisection) stops at the first centre whose
    # distance falls short, by more than a trilinear read of the distance errs between voxel centres.
    _, ahead = _fits(dist, pos, normal, start, np.ones_like(start), start)
    offset = np.minimum(start, ahead - 1)
    limit = np.float32(2 * max_radius + 4)
    t_ok = np.zeros(start.shape, np.float32)
    t_bad = np.full(start.shape, np.inf, np.float32)
    active = np.flatnonzero(offset - 0.5 < max_radius)
    step = 0
    while active.size:
        step += 1
        t = np.full(active.size, np.float32(step))
        ok, _ = _fits(dist, pos[active], normal[active], start[active], t, offset[active])
        t_ok[active[ok]] = t[ok]
        t_bad[active[~ok]] = t[~ok]
        active = active[ok & (t + offset[active] - 0.5 < max_radius) & (t < limit)]
    refine = np.flatnonzero(np.isfinite(t_bad))
    lo_t, hi_t = t_ok[refine], t_bad[refine]
    for _ in range(4):  # to 1/16 voxel
        mid = (lo_t + hi_t) / 2
        ok, _ = _fits(dist, pos[refine], normal[refine], start[refine], mid, offset[refine])
        lo_t = np.where(ok, mid, lo_t)
        hi_t = np.where(ok, hi_t, mid)
    t_ok[refine] = lo_t
    radius = t_ok + offset
    full = np.zeros(stone.shape, np.float32)
    full[where] = np.clip(radius - np.float32(0.5), 0.5, np.float32(max_radius))
    dst = tuple(slice(max(0, l_), min(h, n)) for l_, h, n in zip(lo, hi, a.shape))
    src = tuple(slice(s.start - l_, s.stop - l_) for s, l_ in zip(dst, lo))
    out[dst] = full[src]
    return out


_FIT_TOLERANCE = 0.25  # voxels: trilinear reads of the distance between voxel centres


def _fits(dist, pos, normal, start, t, offset):
    """(whether the ball centred t out along the normal from each voxel still touches only the surface
    behind it, the distance at that centre)."""
    centre = pos + normal * t[:, None]
    dc = ndimage.map_coordinates(dist, centre.T, order=1, mode="nearest")
    return dc >= offset + t - np.float32(_FIT_TOLERANCE), dc


def _unit_gradient(field, where):
    """Unit central-difference gradient of `field` at voxels `where` (zero where it vanishes)."""
    shape = field.shape
    grad = np.zeros((where[0].size, 3), np.float32)
    for axis in range(3):
        up = [w for w in where]
        down = [w for w in where]
        up[axis] = np.minimum(where[axis] + 1, shape[axis] - 1)
        down[axis] = np.maximum(where[axis] - 1, 0)
        grad[:, axis] = (field[tuple(up)] - field[tuple(down)]) * 0.5
    norm = np.sqrt(np.einsum("ij,ij->i", grad, grad))
    ok = norm > 0
    grad[ok] /= norm[ok, None]
    return grad


def accessibility_at(vertices, volume, grid: Grid) -> np.ndarray:
    """Accessibility at mesh vertices in world units: (V,) float32, from an :func:`accessibility` volume on
    `grid`: :func:`values_at` times the voxel size.
    """
    return (values_at(vertices, volume, grid, name="accessibility") * float(grid.voxel_size)).astype(np.float32)


def values_at(vertices, volume, grid: Grid, *, name: str = "surface", defined=None) -> np.ndarray:
    """A surface volume at mesh vertices, (V,) float64: each vertex averages the voxels around it that carry
    a value (trilinear weights over its cell, or over the 4×4×4 voxels around it when its cell holds none); 0
    where none does. defined: the voxels that carry a value (a bool volume; default those > 0), so a value of
    0 can be one (a dry voxel of the surface, say)."""
    vol = np.asarray(volume, dtype=np.float32)
    carries = None if defined is None else np.asarray(defined, dtype=bool)
    if carries is not None and carries.shape != vol.shape:
        raise WeatheringError(f"the {name} volume's defined voxels have shape {carries.shape}, not {vol.shape}")
    if vol.shape != tuple(grid.shape):
        raise WeatheringError(f"the {name} volume has shape {vol.shape} but the grid is {tuple(grid.shape)}")
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise WeatheringError(f"vertices must be an (n, 3) array of world positions, got shape {v.shape}")
    u = (v - np.asarray(grid.origin, np.float64)) / float(grid.voxel_size)
    total = np.zeros(len(u))
    weight = np.zeros(len(u))
    base = np.floor(u).astype(np.int64)
    frac = u - base
    for reach in (1, 2):
        todo = np.flatnonzero(weight == 0)
        if todo.size == 0:
            break
        offsets = range(1 - reach, 1 + reach)
        for di in offsets:
            wi = _tent(frac[todo, 0] - di, reach)
            for dj in offsets:
                wj = wi * _tent(frac[todo, 1] - dj, reach)
                for dk in offsets:
                    w = wj * _tent(frac[todo, 2] - dk, reach)
                    idx = base[todo] + (di, dj, dk)
                    inside = np.all((idx >= 0) & (idx < vol.shape), axis=1)
                    val = np.zeros(todo.size, np.float32)
                    val[inside] = vol[tuple(idx[inside].T)]
                    if carries is None:
                        w = np.where(val > 0, w, 0.0)
                    else:
                        has = np.zeros(todo.size, bool)
                        has[inside] = carries[tuple(idx[inside].T)]
                        w = np.where(has, w, 0.0)
                    total[todo] += w * val
                    weight[todo] += w
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(weight > 0, total / weight, 0.0)


def _tent(x, reach):
    return np.maximum(0.0, 1.0 - np.abs(x) / reach)

