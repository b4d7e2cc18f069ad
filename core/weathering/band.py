"""The narrow-band engine of the weathering operator (issue 21): `opening.weather`'s voxels, bit for bit, with
the work on the bricks of stone within reach of the air only.

Every voxel of the result is stone, and a stone voxel x with d²(x) > T = max(r², (max W + s)²) (d: the
distance to the air, the array's border counting as air) lies in the plain erosion and in erosion_p, so in
both dilations: it is kept whatever its neighbours. Only the inner band, d² ≤ T, needs an answer, and that
answer reads the erosions within r of it, which read d² within their own reach. So a pass works on 8³ bricks:

* a brick is *air* (no stone), *deep* (stone only, its chessboard distance in bricks to a brick holding air
  more than the reach of √T and r: every voxel farther than √T + r along some axis from any air, kept
  untouched, read only as "all eroded") or *active*: the stone bricks within that reach (the band, the stone
  within r of it, every brick holding both stone and air) and the air bricks within r of them, which a
  dilation's separable passes cross (``active_bricks``). Bricks are classified from per-brick any/all
  reductions and a chessboard distance on the brick grid, a 512th of the grid's size.
* on the active bricks only (a stack of 8³ blocks), each distance is a separable transform clipped at its
  limit L (the squared distance to the nearest target voxel, exact wherever it is ≤ L, L + 1 elsewhere, which
  is all a threshold ≤ L needs): three 1-D passes of reach ⌊√L⌋, each reading the bricks beside it along its
  axis, deep and air bricks giving their constant values. Squared distances between voxels are integers, so
  the small-integer sums (uint8 up to L = 127, else uint16) and the comparisons are exact, as the dense
  transform's float32 ones are.
* erosion_p reads the material and ε only at the band's voxels (``MaterialField.at``, ``opening.epsilon_at``:
  the values the dense pass reads there), in runs of a million voxels on every thread.

Work and memory of a pass follow the active bricks (about the band), not the grid; the input and the result
are still whole arrays (the job's voxeliser and mesher are dense), and the classification reads the grid.

Cases that fall back to the dense ``weather`` (the same voxels, the dense cost): an intensity below 1 anywhere
(a painted mask, the exposure, the runoff; their blend reads distances far beyond the band) and an anisotropic
structuring element (the ellipsoid's q is not an integer, so matching the dense transform's float32 rounding
would need its order of operations). Pure numpy: no compiled kernel yet.
"""
from __future__ import annotations

from typing import Callable, Optional, Sequence

import numpy as np
from scipy import ndimage

from ..errors import WeatheringError
from ..parallel import THREADS, map_threads
from ..volume.bricks import BRICK, brick_reduce, brick_view, whole_bricks
from ..volume.morphology import as_volume
from .directing import check_intensity
from .minerals import Mineral, MineralTable
from .opening import check_material, check_parameters, epsilon_at, weather

#: Bricks per task of a pass (about 1 M voxels: long enough array operations to run outside the GIL).
_CHUNK = 2048
#: Band voxels whose material and ε are evaluated at once.
_BAND_VOXELS = 1 << 20
#: Up to this many minerals each one's verdict is tried before the material is read (a few array operations
#: a mineral, against the material's dozens).
_MINERALS_COMPARED = 8


def weather_band(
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
    stats: Optional[dict] = None,
) -> np.ndarray:
    """``opening.weather`` with the same arguments and the same voxels, its passes on the active bricks only
    (see the module's docstring); an intensity below 1 somewhere, or an anisotropy other than 1, runs the dense
    ``weather`` itself. distance: the squared distance to the air of `shape` exact up to max(r², (W + s)²) at
    least (``band_distance``, or the dense ``squared_distance_to_background``), read by the first pass
    instead of measuring it; or ``measure_distance(shape, ...)``'s ``BandDistance``, whose bricks and stack the
    first pass reads instead of classifying the grid again and gathering the volume. stats: a dict that gets ``engine`` ('band', or 'dense' where it fell back), ``bricks`` (the
    grid's bricks) and ``active`` (the bricks each pass worked on)."""
    a = as_volume(shape)
    measured = distance if isinstance(distance, BandDistance) else None
    if measured is not None:
        distance = measured.volume
    dense_args = dict(seed=seed, iterations=iterations, correlation_length=correlation_length,
                      lattice_origin=lattice_origin, on_iteration=on_iteration, distance=distance,
                      intensity=intensity, each_step=each_step, anisotropy=anisotropy, bedding=bedding)
    stats = {} if stats is None else stats
    stats["engine"] = "dense"
    if float(anisotropy) != 1.0:
        return weather(a, material, minerals, radius, **dense_args)
    if intensity is not None:
        _, lowest, _ = check_intensity(intensity, a.shape)
        if lowest < 1:
            return weather(a, material, minerals, radius, **dense_args)
    stats.update(engine="band", bricks=int(np.prod([-(-n // BRICK) for n in a.shape])), active=[])
    table = MineralTable(minerals)
    field = hasattr(material, "volume")
    if field:
        if tuple(material.grid.shape) != a.shape:
            raise WeatheringError(f"the material field's grid {tuple(material.grid.shape)} differs from the shape "
                                  f"volume's {a.shape}")
        m = None
    else:
        m = check_material(material, a.shape, table)
    r2, iterations, correlation_length = check_parameters(radius, iterations, correlation_length)
    if distance is not None and np.shape(distance) != a.shape:
        raise WeatheringError(f"the distance volume's shape {np.shape(distance)} differs from the shape volume's {a.shape}")
    origin = np.asarray(lattice_origin, dtype=np.int64).reshape(3)

    def values_at(index):
        if not field:
            return m[index]
        values = material.at(np.stack(index, axis=1))
        table.check_covers(values)
        return values

    # Where every value the material can take lies in the table (an array, checked whole above, or a field
    # in [0, 1] and a table covering it), a voxel whose verdict is the same for every mineral needs no value:
    # nothing unread could have been refused.
    covers_unit = table.contiguous and table.lower[0] <= 0.0 and table.upper[-1] >= 1.0
    bounded = not field or (bool(getattr(material, "unit_interval", False)) and covers_unit)

    result = a.copy()
    for it in range(iterations):
        if not result.any():
            break  # as the dense engine: no stone left, no more passes (nor their callbacks)
        stats["active"].append(_band_pass(result, values_at, table, r2, int(seed), it, correlation_length, origin,
                                          (measured if measured is not None else distance) if it == 0 else None,
                                          bounded=bounded))
        if on_iteration is not None:
            on_iteration(it + 1)
        if each_step is not None:
            each_step(it + 1, result)
    return result


class BandDistance:
    """``band_distance``'s volume with what measured it, for a pass on the same shape to read again:
    ``volume`` (the grid, uint8 or uint16), ``limit``, ``bricks`` (the shape's ``Bricks``), ``coords`` (the bricks
    measured) and ``stack`` (their squared distances, ``Stack.distance``'s integers)."""

    def __init__(self, volume, limit, bricks, coords, stack):
        self.volume, self.limit, self.bricks, self.coords, self.stack = volume, limit, bricks, coords, stack

    def on_bricks(self, coords: np.ndarray, limit: int, dtype) -> np.ndarray:
        """The squared distances on the bricks `coords` (stone bricks of the same grid), clipped at
        limit + 1 (limit ≤ the measured one), as `dtype`: what gathering ``volume`` there and clipping it
        gives, voxels beyond the grid 0 (air), read from the stack instead. A stone brick that was not
        measured holds no air and lies beyond the limit: limit + 1 on all of it."""
        limit = int(limit)
        if limit > self.limit:
            raise WeatheringError(f"the band distance was measured up to {self.limit}, not {limit}")
        slot = np.full(self.bricks.has_stone.shape, -1, np.int64)
        slot[tuple(self.coords.T)] = np.arange(len(self.coords))
        at = slot[tuple(coords.T)]
        out = np.full((len(coords), BRICK, BRICK, BRICK), limit + 1, dtype)
        have = np.flatnonzero(at >= 0)

        def part(bounds):
            sel = have[bounds[0]:bounds[1]]
            out[sel] = np.minimum(self.stack[at[sel]], limit + 1)

        map_threads(part, _chunks(len(have)))
        return out


def band_distance(shape, limit: int) -> np.ndarray:
    """Squared distance of each stone voxel to the air (the array's border counting as air), as
    ``morphology.squared_distance_to_background`` gives it, exact wherever it is ≤ `limit`; limit + 1 on every
    stone voxel farther in; 0 on the air. In the smallest unsigned type that holds limit + 1 (uint8 up to 254,
    then uint16): the values are small integers, and a grid of float32 would be four times the memory. Worked out on the bricks of stone within reach of the air only (the
    deep stone is filled, never measured): what the band engine's first pass and a job's depth attribute read."""
    return measure_distance(shape, limit).volume


def measure_distance(shape, limit: int) -> BandDistance:
    """``band_distance`` with the bricks it classified and the stack it measured (``BandDistance``), which
    ``weather_band``'s first pass on the same shape reads instead of doing that work again."""
    a = as_volume(shape)
    limit = int(limit)
    dtype = _distance_dtype(limit)  # refuses a limit the passes cannot hold, before the grid is allocated
    volume_dtype = np.min_scalar_type(limit + 1)  # uint8 or uint16 within that limit
    out = np.empty(a.shape, volume_dtype)
    far = volume_dtype.type(limit + 1)
    # limit + 1 on the stone, 0 on the air, in slabs on every thread (a bool times the value is either)
    map_threads(lambda b: np.multiply(a[b[0]:b[1]], far, out=out[b[0]:b[1]]), _slabs(len(a)))
    bricks = Bricks(a)
    if not a.any():
        return BandDistance(out, limit, bricks, np.zeros((0, 3), np.int64), np.zeros((0,) + (BRICK,) * 3, dtype))
    reach = int(np.floor(np.sqrt(limit)))
    coords, _ = active_bricks(bricks, bricks_within(reach), 0)
    stack = np.zeros((0,) + (BRICK,) * 3, dtype)
    if len(coords):
        bricks_stack = Stack(bricks, coords)
        stack = bricks_stack.distance(~bricks_stack.gather(a), limit, air=True, deep=False)
        bricks_stack.scatter(out, stack.astype(volume_dtype))
    return BandDistance(out, limit, bricks, coords, stack)


def pass_limit(minerals: Sequence[Mineral], radius: float) -> int:
    """The squared distance to the air up to which a pass of ``weather_band`` reads it: its `distance`
    must be exact that far (``band_distance`` with at least this limit)."""
    r2, _, _ = check_parameters(radius, 1, 0.0)
    return _pass_limit(MineralTable(minerals), r2)


def _pass_limit(table: MineralTable, r2: int) -> int:
    # every threshold the distance to the air meets is ≤ t: exact up to ⌊t⌋, anything above it is > t
    _, r_hi = table.reach()
    return int(np.floor(max(float(r2), r_hi * r_hi)))


class Bricks:
    """The 8³ bricks of a volume's grid, a ring of air bricks around it (the border counts as air): which
    hold stone, which hold air, and each brick's chessboard distance (in bricks) to a brick holding air."""

    def __init__(self, volume: np.ndarray):
        self.shape = volume.shape
        stone = brick_reduce(volume, np.logical_or)
        full = brick_reduce(volume, np.logical_and)
        self.has_stone = np.zeros(tuple(k + 2 for k in stone.shape), bool)
        self.has_stone[1:-1, 1:-1, 1:-1] = stone
        self.has_air = np.ones_like(self.has_stone)
        # a last brick cut by the grid's edge holds the air beyond it
        self.has_air[1:-1, 1:-1, 1:-1] = ~(full & whole_bricks(volume.shape))
        self.to_air = ndimage.distance_transform_cdt(~self.has_air, metric="chessboard").astype(np.int32)


def bricks_within(voxels: int) -> int:
    """The brick (chessboard) distance two voxels at most `voxels` apart along every axis can have."""
    return 0 if voxels <= 0 else (int(voxels) - 1) // BRICK + 1


def _band_pass(result, values_at, table: MineralTable, r2: int, seed: int, iteration: int, corr: float,
               origin, distance=None, *, bounded: bool = False) -> int:
    """One pass of the operator on `result`, in place: the active bricks weathered, the rest as they are;
    how many bricks were active. distance: the squared distance to the air of `result`, exact up to the
    pass's largest threshold at least (``band_distance``), read instead of measured. bounded: every value
    `values_at` could give is covered by the table (so a voxel need not be read to be refused)."""
    r_lo, r_hi = table.reach()
    t = _pass_limit(table, r2)
    reach_d = int(np.floor(np.sqrt(t)))
    r = int(np.floor(np.sqrt(r2)))
    measured = distance if isinstance(distance, BandDistance) and distance.limit >= t else None
    # a measured distance of this very shape (the first pass) brings its bricks: the grid is not read again
    bricks = measured.bricks if measured is not None else Bricks(result)
    coords, with_stone = active_bricks(bricks, bricks_within(reach_d) + bricks_within(r), bricks_within(r))
    if len(coords) == 0:
        return 0
    stack = Stack(bricks, coords)
    stone = stack.gather(result)

    # d²: the distance of each stone voxel to the air (0 on air), exact up to reach_d
    d2 = np.zeros(stone.shape, _distance_dtype(t))
    if measured is not None:
        d2[:with_stone] = measured.on_bricks(coords[:with_stone], t, d2.dtype)
    elif distance is not None:
        if isinstance(distance, BandDistance):
            distance = distance.volume
        # clipped where it exceeds t, as the measured one is: every threshold is ≤ t
        d2[:with_stone] = np.minimum(Stack(bricks, coords[:with_stone]).gather(np.asarray(distance)),
                                     np.float32(t + 1))
    else:
        d2[:with_stone] = Stack(bricks, coords[:with_stone]).distance(~stone[:with_stone], t, air=True, deep=False)
    eroded = d2 > r2
    kept = d2 > r_hi * r_hi
    band = (d2 > r_lo * r_lo) & ~kept
    flat = np.flatnonzero(band)
    del band

    # the mineral decides only between the least and the largest radius ε gives a voxel: elsewhere every
    # mineral's verdict is the same, and the material (most of a pass's time) is not read
    by_mineral = bounded and len(table.radius) <= _MINERALS_COMPARED

    def decide(bounds):
        # in runs of _BAND_VOXELS: the material's and the noise's temporaries are many times the voxels'
        where = np.unravel_index(flat[bounds[0]:bounds[1]], kept.shape)
        index = stack.voxel_index(where)
        eps = epsilon_at(index, seed, iteration, corr, origin)
        depth = d2[where]
        if not by_mineral:
            pos = table.positions(values_at(index))
            radius = table.radius[pos] + table.spread[pos] * eps
            kept[where] = depth > np.square(np.maximum(radius, 0.0))
            return
        # each mineral's verdict with the very operations the gathered one makes (its (1,) arrays promote
        # as the gathered arrays do)
        every = some = None
        for k in range(len(table.radius)):
            radius = table.radius[k:k + 1] + table.spread[k:k + 1] * eps
            verdict = depth > np.square(np.maximum(radius, 0.0))
            every = verdict if every is None else every & verdict
            some = verdict if some is None else some | verdict
        open_ = np.flatnonzero(some & ~every)
        if open_.size:
            pos = table.positions(values_at(tuple(i[open_] for i in index)))
            radius = table.radius[pos] + table.spread[pos] * eps[open_]
            every[open_] = depth[open_] > np.square(np.maximum(radius, 0.0))
        kept[where] = every

    map_threads(decide, [(lo, min(flat.size, lo + _BAND_VOXELS)) for lo in range(0, flat.size, _BAND_VOXELS)])
    # the dilations: within r of a voxel of each erosion (deep bricks are all eroded, air bricks none)
    out = stone
    for eroded_set in (eroded, kept):
        to = stack.distance(eroded_set, r2, air=False, deep=True)
        out &= to <= r2
        del to
    stack.scatter(result, out)
    return len(coords)


def active_bricks(bricks: Bricks, reach: int, through: int):
    """(coords, n): the bricks a pass works on, in the brick grid's coordinates, the n holding stone first:
    stone within `reach` bricks of a brick holding air, then the air bricks within `through` bricks of those.
    A dilation's separable passes go through the air beside the stone: the 1-D distances there are not
    constant (an air brick beside eroded stone has finite ones), so those air bricks are worked on too; a
    pass's intermediate points take each coordinate from the voxel or its target, so never beyond the grid."""
    active = bricks.has_stone & (bricks.to_air <= reach)
    air = np.zeros_like(active)
    if through:
        near = ndimage.maximum_filter(active.view(np.uint8), size=2 * through + 1, mode="constant").view(bool)
        air[1:-1, 1:-1, 1:-1] = near[1:-1, 1:-1, 1:-1] & ~bricks.has_stone[1:-1, 1:-1, 1:-1]
    stone = np.argwhere(active)
    return np.concatenate([stone, np.argwhere(air)]), len(stone)


class Stack:
    """The active bricks as an (n, 8, 8, 8) stack, and for each the slots of its neighbours along each axis."""

    def __init__(self, bricks: Bricks, coords: np.ndarray):
        self.bricks = bricks
        self.coords = coords
        n = len(coords)
        self.count = n
        slot = np.full(bricks.has_stone.shape, -1, np.int64)
        slot[tuple(coords.T)] = np.arange(n)
        # bricks off the stack: the constant ones, AIR or DEEP (their slots after the stack's)
        slot[(slot < 0) & ~bricks.has_stone] = n
        slot[(slot < 0) & bricks.has_stone] = n + 1
        self.slot = slot

    def neighbours(self, axis: int, steps: int) -> np.ndarray:
        """(2·steps + 1, n) slots of the bricks at offsets −steps..steps along `axis`."""
        out = np.empty((2 * steps + 1, self.count), np.int64)
        lim = np.array(self.slot.shape) - 1
        for k, o in enumerate(range(-steps, steps + 1)):
            c = self.coords.copy()
            c[:, axis] += o
            inside = (c[:, axis] >= 0) & (c[:, axis] <= lim[axis])
            c[:, axis] = np.clip(c[:, axis], 0, lim[axis])
            s = self.slot[tuple(c.T)]
            out[k] = np.where(inside, s, self.count)  # beyond the ring: air
        return out

    def _placed(self, volume: np.ndarray):
        """Where the stack's bricks sit in `volume`: (its shape, each brick's first voxel, whether the brick
        lies wholly inside, the volume as a grid of whole bricks, each brick's place in that grid)."""
        shape = np.array(volume.shape)
        start = (self.coords - 1) * BRICK
        whole = np.all(start + BRICK <= shape, axis=1)
        return shape, start, whole, brick_view(volume), self.coords - 1

    def gather(self, volume: np.ndarray) -> np.ndarray:
        """The stack's voxels of `volume`, 0 (False) beyond the grid."""
        out = np.zeros((self.count, BRICK, BRICK, BRICK), volume.dtype)
        shape, start, whole, view, at = self._placed(volume)

        def part(bounds):
            lo, hi = bounds
            sel = np.flatnonzero(whole[lo:hi]) + lo
            out[sel] = view[at[sel, 0], at[sel, 1], at[sel, 2]]

        map_threads(part, _chunks(self.count))
        for b in np.flatnonzero(~whole):
            s = start[b]
            e = np.minimum(s + BRICK, shape)
            out[b, :e[0] - s[0], :e[1] - s[1], :e[2] - s[2]] = volume[s[0]:e[0], s[1]:e[1], s[2]:e[2]]
        return out

    def scatter(self, volume: np.ndarray, values: np.ndarray) -> None:
        """Write the stack's voxels back into `volume` (those within the grid)."""
        shape, start, whole, view, at = self._placed(volume)

        def part(bounds):
            lo, hi = bounds
            sel = np.flatnonzero(whole[lo:hi]) + lo
            view[at[sel, 0], at[sel, 1], at[sel, 2]] = values[sel]

        # bricks never overlap, so the threads write disjoint voxels
        map_threads(part, _chunks(self.count))
        for b in np.flatnonzero(~whole):
            s = start[b]
            e = np.minimum(s + BRICK, shape)
            volume[s[0]:e[0], s[1]:e[1], s[2]:e[2]] = values[b, :e[0] - s[0], :e[1] - s[1], :e[2] - s[2]]

    def voxel_index(self, where) -> tuple:
        """Volume indices (three int64 arrays) of the stack's voxels `where` (brick, i, j, k)."""
        start = (self.coords[where[0]] - 1) * BRICK
        return tuple(start[:, axis] + where[axis + 1] for axis in range(3))

    def distance(self, targets: np.ndarray, limit: int, *, air: bool, deep: bool) -> np.ndarray:
        """Squared distance from each stack voxel to the nearest of `targets` (a bool stack), exact where it
        is ≤ `limit`, limit + 1 elsewhere; bricks off the stack are all targets or none (`air`, `deep`: whether
        an air or a deep brick is). Every offset v with |v|² ≤ limit has each |v_i| ≤ reach = ⌊√limit⌋, so the
        passes look that far. Small integers (uint8 up to limit 127): each pass clips at limit + 1, so a sum
        never exceeds 2·limit + 1, and the true value along the best path never exceeds the result, so
        nothing ≤ limit is clipped."""
        limit = int(limit)
        reach = int(np.floor(np.sqrt(limit)))
        while (reach + 1) ** 2 <= limit:
            reach += 1
        while reach * reach > limit:
            reach -= 1
        dtype = _distance_dtype(limit)
        zero, far = dtype(0), dtype(limit + 1)
        g = np.where(targets, zero, far)
        values = (far if not air else zero, far if not deep else zero)
        g = self._pass(g, 0, reach, values, far)
        g = self._pass(g, 1, reach, values, far)
        # along the bricks' last axis the slices would be 8 contiguous voxels: numpy runs far faster on
        # the brick transposed, the pass then slicing its first axis
        g = np.ascontiguousarray(np.swapaxes(g, 1, 3))
        g = self._pass(g, 2, reach, values, far, dim=1)
        return np.ascontiguousarray(np.swapaxes(g, 1, 3))

    def _pass(self, g: np.ndarray, axis: int, reach: int, values, far, dim=None) -> np.ndarray:
        """min(far, min over |s| ≤ reach of g(x + s·e_axis) + s²): the separable transform's 1-D step, the
        bricks' `axis` being the stack's dimension `dim` (axis + 1 unless transposed)."""
        dim = axis + 1 if dim is None else dim
        if reach == 0:
            return g
        steps = bricks_within(reach)
        nbr = self.neighbours(axis, steps)
        n = self.count
        out = np.empty_like(g)
        width = BRICK * (2 * steps + 1)
        centre = BRICK * steps
        dtype = g.dtype.type

        def along(start, stop):
            return (slice(None),) * dim + (slice(start, stop),)

        def part(bounds):
            lo, hi = bounds
            shape = [hi - lo, BRICK, BRICK, BRICK]
            shape[dim] = width
            line = np.empty(shape, g.dtype)
            for k in range(2 * steps + 1):
                s = nbr[k, lo:hi]
                view = line[along(k * BRICK, (k + 1) * BRICK)]
                real = s < n
                view[real] = g[s[real]]
                view[s == n] = values[0]
                view[s == n + 1] = values[1]
            res = line[along(centre, centre + BRICK)].copy()
            tmp = np.empty_like(res)
            for d in range(1, reach + 1):
                # both sides at once: they share d²
                np.minimum(line[along(centre - d, centre - d + BRICK)], line[along(centre + d, centre + d + BRICK)],
                           out=tmp)
                np.add(tmp, dtype(d * d), out=tmp)
                np.minimum(res, tmp, out=res)
            np.minimum(res, far, out=res)
            out[lo:hi] = res

        map_threads(part, _chunks(n))
        return out


def _distance_dtype(limit: int):
    """The integer type `Stack.distance` works in for squared distances up to `limit`."""
    if 2 * int(limit) + 1 <= np.iinfo(np.uint8).max:
        return np.uint8
    if 2 * int(limit) + 1 <= np.iinfo(np.uint16).max:
        return np.uint16
    raise WeatheringError(f"the band engine measures distances up to 180 voxels, not {np.sqrt(limit):.0f}")


def _slabs(n: int):
    """Row ranges along axis 0 of a volume n rows long, four a thread."""
    step = max(1, -(-n // (4 * max(1, THREADS))))
    return [(lo, min(n, lo + step)) for lo in range(0, n, step)]


def _chunks(n: int):
    step = max(1, min(_CHUNK, -(-n // max(1, THREADS))))
    return [(lo, min(n, lo + step)) for lo in range(0, n, step)]
