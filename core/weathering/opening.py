"""The paper's weathering operator (§3.2) and its iterative application (§4.2).

    erosion_p(A)  = {x : ball(x, W(m(x)) + ε(x)) ⊂ A},   |ε(x)| ≤ s(m(x))
    weather(A)    = dilation(erosion_p(A), E) ∩ opening(A, E),   E = ball(radius)

m is the material volume, W and s the SE transfer functions given by a table of :class:`Mineral`
intervals (Fig. 5). The intersection with the opening keeps the result inside A; the stochastic erosion
eats deeper where fragile minerals sit, leaving the bumps and pits the plain opening cannot make.

Spatial coherence matters: where m and ε change independently from voxel to voxel, the dilation by E
papers over the differences and the result is almost exactly the opening. Pits need regions several
voxels wide that erode deeper together, so the material should have grains several voxels across (see
core.material) and ε is drawn from smooth noise with a ``correlation_length`` (0 = independent per voxel,
the literal reading of Eq. 1).
"""
from __future__ import annotations

from typing import Callable, Optional, Sequence

import numpy as np

from ..errors import WeatheringError, finite_number, whole_number
from ..volume.morphology import (Ellipsoid, as_volume, bounding_box, dilate_ball, dilate_ellipsoid, edt_squared,
                                 metric_distance_to_background,
                                 metric_edt_squared, near_blocks, radius_squared, squared_distance_to_background)
from ..volume.pieces import BrickPieces, pieces
from ..material.noise import hash_uniform, value_noise, value_noise_grid
from ..parallel import THREADS, map_threads
from .directing import check_intensity, surface_voxel
from .minerals import Mineral, MineralTable

# Value noise has a peaked distribution (std ≈ 0.37 on [-1, 1]); this gain brings its spread close to a
# uniform's so that `spread` means what it says, and the clip keeps |ε| ≤ s exactly.
_NOISE_GAIN = 1.55
_EPSILON_STREAM = 0x5EED0000
_SLAB_VOXELS = 1 << 21


def weather(
    shape,
    material,
    minerals: Sequence[Mineral],
    radius: float,
    *,
    seed: int = 0,
    iterations: int = 1,
    correlation_length: float = 8.0,
    lattice_origin=(0, 0, 0),
    on_iteration: Optional[Callable[[int], None]] = None,
    distance=None,
    intensity=None,
    each_step: Optional[Callable[[int, np.ndarray], None]] = None,
    anisotropy: float = 1.0,
    bedding=(0.0, 0.0, 1.0),
    redirect: Optional[Callable[[np.ndarray, np.ndarray], np.ndarray]] = None,
) -> np.ndarray:
    """The weathering operator applied `iterations` times (Fig. 9), each time with fresh ε.

    shape: 3-D bool volume A. material: float volume M of the same shape, or a ``core.material.field.MaterialField``
    on A's grid, which is evaluated only where an iteration reads it: in the band r_lo < d ≤ r_hi of distances to
    the background, between the smallest and largest W(m) ± s(m), within the stone's bounding box. minerals: the transfer-function
    table (radii and spreads in voxels). radius: the averaged SE E = ball(radius), in voxels.
    seed: picks ε; the same seed gives the same voxels. ε is keyed on (seed, lattice position, iteration
    index), so two calls with the same seed, the second on the first's result, both use iteration 0's ε
    and are not ``iterations=2`` (whose second pass draws a fresh ε); give the second call another seed,
    or ask for the iterations at once. correlation_length: size in voxels of the regions
    over which ε varies smoothly; 0 (or anything under half a voxel) draws ε independently per voxel. lattice_origin: global lattice index
    of voxel (0, 0, 0), so a volume cut from a larger one (or a neighbouring object on the same world
    lattice) sees the same ε. distance: ``squared_distance_to_background(shape)`` if the caller already
    has it (it saves one distance transform).

    Guarantees: result ⊂ opening(A, E) ⊂ A; with every spread 0 the result is exactly
    dilation(erosion_p(A), E) ∩ opening(A, E); minerals all with radius = `radius` and spread 0 give the
    opening. The inputs are never modified.

    intensity: a float volume in [0, 1] of A's shape that directs the weathering (painted, or
    ``core.weathering.exposure.directional_exposure``); None weathers everywhere, exactly as without it. The masked
    operator is a per-voxel blend between A and the unmasked result W (all iterations), ordered by depth:

        t(x) = (d_A(x) − ½) / (d_A(x) − ½ + d_W(x))         x ∈ A \\ W
        x is removed  ⇔  I(s(x)) = 1, or I(s(x)) > 0 and t(x) ≤ I(s(x))

    d_A is the distance to the air (the first distance transform, reused), d_W the distance to W read off
    the last iteration's own dilation distances (max of the distances to dilation(erosion_p) and to the
    opening, less the radius: a lower bound on the distance to their intersection, exact where one of them
    binds; no extra transform). Both measure to the surfaces between voxels (d_A is taken between voxel
    centres, hence the half; d_W already ends on the dilation's surface), so in a layer k voxels deep
    over a flat stretch of W the j-th voxel goes once I ≥ (j − ½)/k. t runs from 0 at A's surface to 1 at
    W's: as I goes from 0 to 1 the opening's rounding and the pits deepen together from nothing to W's,
    which scaling the radii would not do (the plain opening's rounding would stay at full size). Where W
    is bumpy its nearest bump sets d_W, so mid intensities eat somewhat less than that share of the
    column's depth. s(x) is where x's nearest surface is: the stone voxel nearest the air around the
    point one voxel short of x's nearest air voxel along the gradient of d_A, so a voxel deep in the
    eaten layer follows the intensity of the surface above it (an exposure is only meaningful there) and
    no cavity opens under a surface the mask spares.

    With m = max(radius, largest W(m) + s(m)) and n = iterations, every x ∈ A \\ W has d_A(x) ≤ n·m (each
    pass removes only voxels within m of its air), and s(x) lies within d_A(x) + ¾ of x.
    Hence: I = 0 everywhere gives exactly A and I = 1 everywhere exactly W; voxels farther than n·m + 1
    from every voxel with I > 0 are untouched; where I = 1 on every voxel within n·m + 1, the result
    equals W; W ⊂ result ⊂ A always; and results nest: I ≤ I' everywhere gives result(I') ⊂ result(I),
    so the depth eaten grows with the intensity.

    each_step(k, volume): called after iteration k with the stone so far, which is what ``iterations=k``
    returns (the working array: copy what you keep). With an intensity every pass then keeps its distances
    and is blended on its own, which costs one blend per iteration instead of one.

    anisotropy, bedding: every SE (E and each W(m) + ε) an ellipsoid instead of a ball
    (``core.volume.morphology.Ellipsoid``): `anisotropy` times longer along the bedding planes than across
    them, `bedding` their normal in the volume's axes; the longer semi-axis is the radius, so the reaches above
    hold. 1 is the ball, the same voxels as without it. With an intensity the blend's d_W is measured in the
    ellipsoid's metric (voxels along the bedding).

    redirect(stone, d2): with an intensity, the intensity of the next pass from the stone so far (A's shape)
    and its squared distance to the background; None keeps `intensity` for every pass (the blend above).
    Given, each pass is blended onto its own input — stone_k+1 = blend(stone_k, pass(stone_k), I_k) — so
    an intensity that follows the weathered surface (the runoff, which the grooves gather) feeds back:
    what one pass deepened draws more weathering in the next (rills). I = 1 everywhere is still W.
    """
    a = as_volume(shape)
    table = MineralTable(minerals)
    field = hasattr(material, "volume")
    if field:
        if tuple(material.grid.shape) != a.shape:
            raise WeatheringError(f"the material field's grid {tuple(material.grid.shape)} differs from the shape "
                                  f"volume's {a.shape}")
    else:
        m = check_material(material, a.shape, table)
    r2, iterations, correlation_length = check_parameters(radius, iterations, correlation_length)
    metric = None if float(anisotropy) == 1.0 else Ellipsoid(anisotropy, bedding)
    if metric is not None:
        # the ellipsoid's q is no integer: the real radius, with its slack, is the threshold
        r2 = metric.threshold(radius) if r2 else 0
    origin = np.asarray(lattice_origin, dtype=np.int64).reshape(3)

    if distance is not None and np.shape(distance) != a.shape:
        raise WeatheringError(f"the distance volume's shape {np.shape(distance)} differs from the shape volume's {a.shape}")
    if intensity is not None:
        intensity, lowest, highest = check_intensity(intensity, a.shape)
        if lowest < 1:
            if redirect is not None:
                return _weather_redirected(a, intensity, material, field, None if field else m, table, r2, seed,
                                           iterations, correlation_length, origin, on_iteration, distance,
                                           each_step, metric, redirect)
            return _weather_masked(a, intensity, highest > 0, material, field, None if field else m, table, r2,
                                   seed, iterations, correlation_length, origin, on_iteration, distance, each_step,
                                   metric)
    result = a.copy()
    # Every pass's answer is wanted on A's voxels alone (the result never grows), so its dilations may take
    # the air far from A for part of the set they dilate: their distance transforms then skip it.
    near = near_blocks(a, int(np.floor(np.sqrt(r2)))) if iterations and r2 else None
    for it in range(iterations):
        box = bounding_box(result)
        if box is None:
            break
        sub = result[box]
        offset = origin + np.array([s.start for s in box])
        # a Euclidean distance given by the caller serves the ball only
        d2 = (np.asarray(distance, dtype=np.float32)[box] if it == 0 and distance is not None and metric is None
              else None)
        if field:
            def fetch(band, box=box):
                values = material.volume(mask=band, box=box)
                table.check_covers(values[band])
                return values
        else:
            def fetch(band, box=box):
                return m[box]
        result[box] = _weather_once(sub, fetch, table, r2, seed, it, correlation_length, offset, d2,
                                    near=None if near is None else near[box], metric=metric)
        if on_iteration is not None:
            on_iteration(it + 1)
        if each_step is not None:
            each_step(it + 1, result)
    return result


def _weather_masked(a, intensity, anywhere, material, field, m, table, r2, seed, iterations, corr, origin,
                    on_iteration, distance, each_step=None, metric=None):
    """`weather` with an intensity that is not 1 everywhere (the blend of its docstring)."""
    full = bounding_box(a)
    if iterations == 0 or full is None or not anywhere:
        result = a.copy()
        for it in range(iterations):
            if on_iteration is not None:
                on_iteration(it + 1)
            if each_step is not None:
                each_step(it + 1, result)
        return result
    stone = a[full]
    d2a = (np.asarray(distance, dtype=np.float32)[full] if distance is not None
           else squared_distance_to_background(stone))
    base = origin + np.array([s.start for s in full])
    whole = tuple(slice(0, n) for n in stone.shape)
    sub = stone.copy()
    level = np.asarray(intensity)[full]
    result = np.zeros_like(a)
    for it in range(iterations):
        # A pass whose stone is handed back (the last, or each one for each_step) is blended, so it runs on
        # A's whole box (the same voxels as on the result's smaller box): its distances must cover every
        # voxel an earlier pass removed.
        last = it == iterations - 1 or each_step is not None
        box = whole if last else bounding_box(sub)
        if box is None:
            sub[...] = False
            box = whole
        offset = base + np.array([s.start for s in box])
        if field:
            def fetch(band, box=box):
                values = material.volume(mask=band, box=tuple(slice(f.start + b.start, f.start + b.stop)
                                                                for f, b in zip(full, box)))
                table.check_covers(values[band])
                return values
        else:
            def fetch(band, box=box):
                return m[full][box]
        out = _weather_once(sub[box], fetch, table, r2, seed, it, corr, offset,
                            d2a[box] if it == 0 and metric is None else None, keep_distances=last, metric=metric)
        if last:
            w, to_eroded_p, to_eroded = out
            sub = w
            result[full] = _blend(stone, w, d2a, to_eroded_p, to_eroded, r2, level)
            del to_eroded_p, to_eroded
        else:
            sub[box] = out
        if on_iteration is not None:
            on_iteration(it + 1)
        if each_step is not None:
            each_step(it + 1, result)
    return result


def _weather_redirected(a, intensity, material, field, m, table, r2, seed, iterations, corr, origin,
                        on_iteration, distance, each_step, metric, redirect):
    """`weather` with `redirect`: each pass blended onto its own input with the intensity of that input."""
    result = a.copy()
    full = bounding_box(a)
    stone = a[full] if full is not None else None
    base = origin + np.array([s.start for s in full]) if full is not None else origin
    # one distance transform a pass: it finds the surface the next intensity reads, that pass's first
    # erosion (with the ball) and its blend's d_A
    d2 = None
    if full is not None:
        d2 = (np.asarray(distance, dtype=np.float32)[full] if distance is not None
              else squared_distance_to_background(stone))
    level = np.asarray(intensity)[full] if full is not None else None

    def fetch_field(band):
        values = material.volume(mask=band, box=full)
        table.check_covers(values[band])
        return values

    for it in range(iterations):
        if stone is not None and level.max() > 0 and stone.any():
            w, to_eroded_p, to_eroded = _weather_once(stone, fetch_field if field else (lambda band: m[full]), table,
                                                      r2, seed, it, corr, base, d2 if metric is None else None,
                                                      keep_distances=True, metric=metric)
            stone = _blend(stone, w, d2, to_eroded_p, to_eroded, r2, level)
            del w, to_eroded_p, to_eroded
            result[full] = stone
            if it + 1 < iterations:
                # the next pass's intensity reads the surface this one left
                d2 = squared_distance_to_background(stone)
                whole = np.zeros(a.shape, np.float32)
                whole[full] = d2
                level = check_intensity(redirect(result, whole), a.shape)[0][full]
                del whole
        if on_iteration is not None:
            on_iteration(it + 1)
        if each_step is not None:
            each_step(it + 1, result)
    return result


def _blend(a, w, d2a, to_eroded_p, to_eroded, r2, intensity):
    """W plus the voxels of A \\ W that the intensity spares (see `weather`)."""
    d2a = np.ascontiguousarray(d2a)
    gone = a & ~w
    flat = np.flatnonzero(gone)  # one index array instead of three: a third of np.nonzero's time
    del gone
    out = w.copy()
    if flat.size == 0:
        return out
    where = np.unravel_index(flat, a.shape)
    d_air = np.sqrt(d2a.reshape(-1)[flat])
    level = intensity[surface_voxel(d2a, where, d_air)].astype(np.float32)
    depth = d_air - np.float32(0.5)
    # > 0: a voxel outside a dilation lies beyond its radius
    to_w = np.maximum(_beyond(to_eroded_p, r2, where), _beyond(to_eroded, r2, where))
    with np.errstate(invalid="ignore", over="ignore"):
        removed = (level >= 1) | ((level > 0) & (depth <= level * (depth + to_w)))
    out.reshape(-1)[flat[~removed]] = True
    return out


def check_parameters(radius, iterations, correlation_length):
    """(r², iterations, correlation length) of a `weather` call, refused with a WeatheringError unless the
    radius and correlation length are finite numbers ≥ 0 voxels and the iterations a whole number ≥ 0."""
    r2 = radius_squared(radius)
    iterations = whole_number("iterations", iterations)
    return r2, iterations, finite_number("correlation length (voxels)", correlation_length, minimum=0)


def check_fragment_fraction(min_fraction) -> float:
    """The fragment threshold of `drop_fragments`, refused unless a fraction from 0 to 1."""
    value = finite_number("drop fragments (a fraction of the stone)", min_fraction, minimum=0)
    if value > 1.0:
        raise WeatheringError(f"drop fragments is a fraction from 0 to 1, got {min_fraction!r}")
    return value


def check_material(material, shape, table: "MineralTable") -> np.ndarray:
    """The material as an array, refused unless the table covers it (what `weather` checks of an array)."""
    m = np.asarray(material)
    if m.shape != shape:
        raise WeatheringError(f"the material volume's shape {m.shape} differs from the shape volume's {shape}")
    if not np.issubdtype(m.dtype, np.number):
        raise WeatheringError(f"the material volume must hold numbers, got dtype {m.dtype}")
    table.check_covers(m)
    return m


def erosion_p(shape, material, minerals: Sequence[Mineral], *, seed: int = 0, iteration: int = 0,
              correlation_length: float = 8.0, lattice_origin=(0, 0, 0), anisotropy: float = 1.0,
              bedding=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Eq. (1): voxels x whose ball (or ellipsoid, see `weather`) of radius W(m(x)) + ε(x) lies inside A
    (the stochastic erosion alone)."""
    a = as_volume(shape)
    table = MineralTable(minerals)
    m = check_material(material, a.shape, table)
    metric = None if float(anisotropy) == 1.0 else Ellipsoid(anisotropy, bedding)
    d2 = _distance(a, metric, table, 0)
    return _erosion_p(d2, m, table, seed, iteration, float(correlation_length), np.asarray(lattice_origin, np.int64))


def _distance(a, metric, table, r2):
    """The squared distance to the background every erosion of a pass thresholds: Euclidean for the ball,
    else q under the ellipsoid's metric, exact as far as the largest radius."""
    if metric is None:
        return squared_distance_to_background(a)
    return metric_distance_to_background(a, metric, max(r2, metric.threshold(table.reach()[1])))


def _dilate(b, r2, metric, near=None):
    return dilate_ball(b, r2, near=near) if metric is None else dilate_ellipsoid(b, r2, metric, near=near)


def _weather_once(a, fetch, table, r2, seed, iteration, corr, offset, d2=None, keep_distances=False, near=None,
                  metric=None):
    """One pass of the operator on a cropped volume; with `keep_distances` also the squared distances to
    erosion_p and to the plain erosion (float32, the masked blend's d_W) that the dilations threshold.
    near: ``near_blocks`` of a superset of `a` (see ``dilate_ball``), not with `keep_distances`, whose
    distances must be exact beyond the radius too."""
    if keep_distances:
        return _weather_once_with_distances(a, fetch, table, r2, seed, iteration, corr, offset, d2, metric)
    if d2 is None:
        d2 = _distance(a, metric, table, r2)
    # One step after another, each on every core: the distance transforms hold the GIL for long stretches,
    # so the band's material on a second thread beside one of them mostly waits (0.9 s of 1 s at 512).
    eroded_p = _erosion_p_of_band(d2, fetch, table, seed, iteration, corr, offset)
    w = _dilate(d2 > r2, r2, metric, near)
    del d2
    w &= _dilate(eroded_p, r2, metric, near)
    if near is not None:
        w &= a  # the dilations are exact on a's voxels only
    return w


def _erosion_p_of_band(d2, fetch, table, seed, iteration, corr, offset):
    """A pass's erosion_p, its material fetched (``fetch(band)``) only in the band where ε decides."""
    r_lo, r_hi = table.reach()
    kept = d2 > r_hi * r_hi
    band = (d2 > r_lo * r_lo) & ~kept
    return _erosion_p(d2, fetch(band), table, seed, iteration, corr, offset, kept, band)


def _weather_once_with_distances(a, fetch, table, r2, seed, iteration, corr, offset, d2=None, metric=None):
    if d2 is None:
        d2 = _distance(a, metric, table, r2)
    # in sequence, as in _weather_once
    eroded_p = _erosion_p_of_band(d2, fetch, table, seed, iteration, corr, offset)
    to_eroded = _distance_to(d2 > r2, r2, metric)
    del d2
    to_eroded_p = _distance_to(eroded_p, r2, metric)
    w = np.zeros(a.shape, bool)
    # The same voxels as dilate_ball(eroded_p, r2) & dilate_ball(eroded, r2).
    (f1, box1), (f2, box2) = to_eroded_p, to_eroded
    if box1 is not None and box2 is not None:
        both = tuple(slice(max(p.start, q.start), min(p.stop, q.stop)) for p, q in zip(box1, box2))
        inner1 = tuple(slice(b.start - p.start, b.stop - p.start) for b, p in zip(both, box1))
        inner2 = tuple(slice(b.start - q.start, b.stop - q.start) for b, q in zip(both, box2))
        w[both] = (f1[inner1] <= r2) & (f2[inner2] <= r2)
    return w, to_eroded_p, to_eroded


def _distance_to(b, r2, metric=None):
    """(squared distances to b's voxels, the box they cover): b's box grown by the radius, which holds its
    whole dilation, as `dilate_ball` computes them. With an ellipsoid q in its metric; the brute-force path
    (a bedding off the grid's axes) measures up to twice the radius and a voxel, inf beyond (the blend then
    takes such a voxel for one far from W: it goes wherever the intensity is above 0)."""
    box = bounding_box(b, margin=int(np.floor(np.sqrt(r2))))
    if box is None:
        return None, None
    if metric is not None:
        return metric_edt_squared(~b[box], metric, black_border=False, reach2=(2 * np.sqrt(r2) + 1) ** 2), box
    return edt_squared(~b[box], black_border=False), box


def _beyond(distances, r2, where):
    """Distance from each voxel `where` to the dilation of a set by the ball of r2, from the set's squared
    distances on their box; outside the box, the distance to the box (the dilation lies inside it)."""
    field, box = distances
    if field is None:
        return np.full(where[0].shape, np.inf, np.float32)
    pos = [w - b.start for w, b in zip(where, box)]
    outside = np.zeros(where[0].shape, np.float32)
    inside = np.ones(where[0].shape, bool)
    for p, b in zip(pos, box):
        n = b.stop - b.start
        excess = np.maximum(-p, p - (n - 1)).astype(np.float32)
        outside += np.square(np.maximum(excess, 0))
        inside &= excess <= 0
    out = np.sqrt(outside)
    sel = tuple(p[inside] for p in pos)
    out[inside] = np.sqrt(field[sel]) - np.float32(np.sqrt(r2))
    return out


def _erosion_p(d2, m, table, seed, iteration, corr, offset, kept=None, band=None):
    """Keep x iff d²(x) > R(x)² with R = max(0, W(m) + ε); ε is evaluated only where the answer depends on it."""
    if kept is None:
        r_lo, r_hi = table.reach()
        kept = d2 > r_hi * r_hi
        band = (d2 > r_lo * r_lo) & ~kept
    # Slabs along axis 0 bound the memory of the index arrays and of the smooth-noise block, and run on
    # every thread (each writes only its own rows).
    n = d2.shape[0]
    step = max(1, min(_SLAB_VOXELS // max(1, d2.shape[1] * d2.shape[2]), -(-n // THREADS)))

    def slab(start):
        rows = slice(start, min(start + step, n))
        where = np.nonzero(band[rows])
        if where[0].size == 0:
            return
        pos = table.positions(m[rows][where])
        eps = _epsilon(where, (rows.start, rows.stop), d2.shape, seed, iteration, corr, offset)
        radius = table.radius[pos] + table.spread[pos] * eps
        kept[rows][where] = d2[rows][where] > np.square(np.maximum(radius, 0.0))

    map_threads(slab, range(0, n, step))
    return kept


def epsilon_at(index, seed: int, iteration: int, correlation_length: float, lattice_origin) -> np.ndarray:
    """ε / s at the voxels ``index`` (three int arrays of a volume's indices, its voxel (0, 0, 0) at global
    lattice index `lattice_origin`): the values `weather`'s pass `iteration` draws there, bit for bit, point by
    point (``value_noise`` gives ``value_noise_grid``'s float32 values), for engines that visit voxels sparsely."""
    stream = _EPSILON_STREAM + int(iteration)
    g = [np.asarray(w, dtype=np.int64) + int(o) for w, o in zip(index, np.asarray(lattice_origin).reshape(3))]
    if correlation_length < 0.5:
        return 2.0 * hash_uniform(g[0], g[1], g[2], seed=seed, stream=stream) - 1.0
    noise = value_noise(np.stack(g, axis=-1), correlation_length, seed=seed, stream=stream)
    return np.clip(_NOISE_GAIN * noise, -1.0, 1.0)


def _epsilon(where, rows, shape, seed, iteration, corr, offset) -> np.ndarray:
    """ε / s in [-1, 1] at voxels `where` of the slab `rows`, keyed on their global lattice position."""
    stream = _EPSILON_STREAM + iteration
    if corr < 0.5:  # features smaller than a voxel are independent draws anyway
        gi = where[0] + rows[0] + offset[0]
        return 2.0 * hash_uniform(gi, where[1] + offset[1], where[2] + offset[2], seed=seed, stream=stream) - 1.0
    axes = [np.arange(rows[0], rows[1]) + offset[0], np.arange(shape[1]) + offset[1], np.arange(shape[2]) + offset[2]]
    lo = [int(w.min()) for w in where[1:]]
    hi = [int(w.max()) + 1 for w in where[1:]]
    block = value_noise_grid(axes[0], axes[1][lo[0]:hi[0]], axes[2][lo[1]:hi[1]], corr, seed=seed, stream=stream)
    noise = block[where[0], where[1] - lo[0], where[2] - lo[1]]
    return np.clip(_NOISE_GAIN * noise, -1.0, 1.0)


def drop_fragments(shape, original, min_fraction: float, *, copy: bool = True) -> np.ndarray:
    """Remove pieces that broke off: connected parts of `shape` holding less than `min_fraction` of the
    voxels of the `original` part they came from. copy=False: where nothing falls, `shape` itself is returned
    (a job's own working array: a copy of a 1024³ grid is a gigabyte and a second); `shape` is never written
    (a job meshes it on another thread meanwhile, ``core.job.dense``).

    Not part of the paper's operator, which keeps whatever the morphology leaves; a real stone's loose
    fragments fall, so the product drops them by default. Separate parts of the original (several stones
    in one mesh) are judged each against itself, so a small pebble beside a big block survives.
    """
    a = as_volume(shape)
    o = as_volume(original)
    if o.shape != a.shape:
        raise WeatheringError(f"the original volume's shape {o.shape} differs from the weathered one's {a.shape}")
    min_fraction = check_fragment_fraction(min_fraction)
    if min_fraction == 0.0 or not a.any():
        return a.copy() if copy else a
    found = pieces(a)
    if found.count <= 1:
        return a.copy() if copy else a
    piece_size = found.sizes
    stone = int(np.count_nonzero(o))
    if piece_size[1:].min() >= min_fraction * stone:
        return a.copy() if copy else a  # no part is bigger than the whole original: every piece stays
    parts = pieces(o, on_bricks=isinstance(found, BrickPieces))
    # one part (what a stone mostly is): its size is the stone's, not a pass over its labels
    part_size = parts.sizes if parts.count > 1 else np.array([o.size - stone, stone])
    origin_part = found.part_of(parts)  # every piece lies inside one original part (weathering adds none)
    keep = np.zeros(found.count + 1, bool)
    keep[1:] = piece_size[1:] >= min_fraction * part_size[origin_part[1:]]
    if keep[1:].all():
        return a.copy() if copy else a
    return found.keep(keep)
