"""The material field of a job: a material source (any of :data:`KINDS`) made ready for one grid and
evaluated on it, densely, in a thin band, or at given voxels, with the same values per voxel.

:class:`MaterialField` evaluates a ``MaterialSource`` on a :class:`core.volume.grid.Grid`, slab by slab. It takes
voxel centres as ``(global lattice index) * voxel_size`` when the grid origin lies on the lattice (as
:meth:`Grid.around` guarantees), so the same world voxel gets bit-identical coordinates - and values -
in every grid that contains it, however the grids are cropped or shifted.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor, as_completed

import numpy as np

from .. import schema
from ..errors import WeatheringError, finite_number, positive_number
from ..parallel import THREADS
from ..volume.grid import Grid
from .coordinates import axes, check_seed, index_points
from .image_stack import StackSampler, prepare_stack, stack_box
from .joints import check_joint_sets, check_joint_value, with_joints
from .procedural import (STRATA_NOISE_SCALE, bricks, bricks_on_axes, check_bricks, check_normal, check_octaves, fbm,
                         fbm_on_axes, grains, grains_on_axes, resolvable_octaves, strata, strata_on_axes)


# The material kinds a source may name (MaterialSource.kind): the schema's material_source, in lower case.
KINDS = tuple(kind.lower() for kind in schema.setting("material_source").ids)


def _attr(source, name):
    try:
        return getattr(source, name)
    except AttributeError:
        raise WeatheringError(f"material source has no '{name}' setting") from None


def _evaluators(grid: Grid, source, seed: int, image_box):
    """Validate a material source and return its evaluators on ``grid``: ``on_axes(xs, ys, zs)`` for a
    tensor block of voxel centres and ``at_points(p)`` for (N, 3) voxel centres, bit-identical per voxel;
    with the source's joint sets laid over them (core.material.joints)."""
    on_axes, at_points = _kind_evaluators(grid, source, seed, image_box)
    # Optional, so a source object written before joints existed reads as it did.
    sets = check_joint_sets(getattr(source, "joints", ()), grid.voxel_size)
    if not sets:
        return on_axes, at_points
    return with_joints(on_axes, at_points, sets, check_joint_value(getattr(source, "joint_value", 0.95)), seed)


def _kind_evaluators(grid: Grid, source, seed: int, image_box):
    kind = _attr(source, "kind")
    if kind not in KINDS:
        raise WeatheringError(f"unknown material kind {kind!r}; choose one of {', '.join(KINDS)}")
    if kind == "grains":
        g = positive_number("grain size (scale)", _attr(source, "scale"))
        return (lambda xs, ys, zs: grains_on_axes(xs, ys, zs, g, seed),
                lambda p: grains(p, g, seed=seed))
    if kind == "strata":
        t = positive_number("strata thickness (scale)", _attr(source, "scale"))
        n = check_normal(_attr(source, "normal"))
        jit = finite_number("strata jitter", _attr(source, "jitter"), minimum=0.0)
        if jit > 0 and STRATA_NOISE_SCALE * t < 0.5 * grid.voxel_size:
            raise WeatheringError(
                f"strata thickness {t:g} is far below the voxel size {grid.voxel_size:g}; raise the "
                f"thickness or the resolution")
        return (lambda xs, ys, zs: strata_on_axes(xs, ys, zs, t, n, jit, seed),
                lambda p: strata(p, t, normal=n, jitter=jit, seed=seed))
    if kind == "bricks":
        b, m, off = check_bricks(_attr(source, "brick_size"), _attr(source, "mortar"), _attr(source, "bond_offset"))
        return (lambda xs, ys, zs: bricks_on_axes(xs, ys, zs, b, m, off, seed),
                lambda p: bricks(p, b, m, bond_offset=off, seed=seed))
    if kind == "noise":
        sc = positive_number("noise scale", _attr(source, "scale"))
        octv = resolvable_octaves(sc, check_octaves(_attr(source, "octaves")), grid.voxel_size)
        return (lambda xs, ys, zs: fbm_on_axes(xs, ys, zs, sc, octv, seed),
                lambda p: fbm(p, sc, octaves=octv, seed=seed))
    # image_stack
    stack = prepare_stack(_attr(source, "images"))
    if image_box is None:
        lower, upper = stack_box(grid, None, None)
    else:
        try:
            bl, bu = image_box
        except (TypeError, ValueError):
            raise WeatheringError("image_box must be a pair (lower corner, upper corner)") from None
        lower, upper = stack_box(grid, bl, bu)
    # Optional, so a source object written before the option existed reads the nearest slice as it did.
    sampler = StackSampler(stack, lower, upper, grid.voxel_size, permute=bool(_attr(source, "permute")),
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
    without building a volume (the surface attributes need a few thousand of them). ``unit_interval``: every
    value is a finite number in [0, 1] (the procedural kinds, not an image stack).
    """

    def __init__(self, grid: Grid, source, *, seed: int = 0, image_box=None):
        if not isinstance(grid, Grid):
            raise WeatheringError("a material field needs a core.volume.grid.Grid")
        self.grid = grid
        self._on_axes, self._at_points = _evaluators(grid, source, check_seed(seed), image_box)
        # The procedural kinds give finite values in [0, 1) (joints a checked value in [0, 1]); an image
        # stack's floats are only clipped, so a NaN pixel stays one.
        self.unit_interval = _attr(source, "kind") != "image_stack"
        # Called after each slab of every `volume` call that passes none of its own (a job's progress).
        self.on_slab = None

    def at(self, index) -> np.ndarray:
        idx = np.asarray(index)
        if idx.ndim != 2 or idx.shape[1] != 3 or not np.issubdtype(idx.dtype, np.integer):
            raise WeatheringError(f"voxel indices must be an (N, 3) integer array, got {idx.dtype} {idx.shape}")
        if len(idx) == 0:
            return np.zeros(0, dtype=np.float32)
        return self._at_points(index_points(self.grid, idx.T)).astype(np.float32, copy=False)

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
        step = max(1, min(chunk // max(1, ny * nz), -(-nx // (4 * THREADS))))

        def dense(s0: int, s1: int, rect=None) -> None:
            xs, ys, zs = axes(grid, start[0] + s0, start[0] + s1)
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
            out[where] = at_points(index_points(grid, tuple(w + o for w, o in zip(where, start))))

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
        size = min(_POINT_BATCH, -(-sum(c for *_, c in thin) // THREADS)) if thin else 0
        batch, batched = [], 0
        for s0, s1, rect, count in thin:
            batch.append((s0, s1, rect))
            batched += count
            if batched >= size:
                tasks.append((sparse, batch))
                batch, batched = [], 0
        if batch:
            tasks.append((sparse, batch))

        with ThreadPoolExecutor(max_workers=max(1, min(THREADS, len(tasks)))) as pool:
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
