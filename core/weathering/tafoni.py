"""Spheroidal and cavernous weathering (Jones et al. 2010, "Directable Weathering of Concave Rock Using
Curvature Estimation"), on voxels.

Each step, every surface voxel x (a stone voxel with an air 6-neighbour) measures c(x), the fraction of
air in the ball of ``bubble_radius`` around it: high on convex places (an edge ≈ 0.65, a corner ≈ 0.79 for
radius 4), about 0.4 on a flat face (the ball's middle plane is stone), low in hollows. It is the voxel-
count curvature estimate (Garboczi's local curvature counting): one convolution of the solid with the
ball per step, by FFT. Each stone voxel carries an erosion budget that starts at 1; a surface voxel spends

    f(u) / durability(x) · (1 + jitter · ξ(x))   per step,   u = c (spheroidal) or u = 1 − c (cavernous)

    f(u) = clip(flat_rate + (1 − flat_rate) · (u − u_flat) / (1 − u_flat), 0, 1)

where u_flat is u on a flat face for this ball (counted exactly), so a flat face spends ``flat_rate``
per step and the most convex (spheroidal) or most enclosed (cavernous) places spend 1; ξ(x) ∈ [−1, 1)
is a hash of (seed, the voxel's lattice position), the grain-to-grain scatter that lets hollows start
on a flat face. A voxel whose budget is spent is removed, and the voxels it uncovers start spending theirs.
Spheroidal weathering rounds a block towards a sphere; cavernous weathering deepens what is already
hollow, which is how tafoni and honeycombs grow.

Left out: the fallen grains (colluvium, "debris") that Jones et al. pile up at the foot of the rock and
that shelter it there; removed voxels simply vanish, as in the paper's operator.
"""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np
import scipy.fft

from ..errors import WeatheringError, finite_number, whole_number
from ..volume.morphology import as_volume, ball, bounding_box
from ..material.noise import hash_uniform
from ..parallel import THREADS
from .directing import check_intensity, surface_voxel
from .minerals import MineralTable, mineral_index

MODES = ("spheroidal", "cavernous")
_JITTER_STREAM = 0x7AF0


def check_parameters(mode: str, steps, bubble_radius) -> tuple[str, int, float]:
    """(mode, steps, bubble radius) checked, or a WeatheringError naming the one that cannot work."""
    if mode not in MODES:
        raise WeatheringError(f"tafoni mode must be one of {', '.join(MODES)}, got {mode!r}")
    return mode, whole_number("steps", steps), finite_number("bubble radius (voxels)", bubble_radius, minimum=1)


def tafoni(shape, durability, *, mode: str, steps: int, bubble_radius: float, seed: int = 0,
           flat_rate: float = 0.05, jitter: float = 0.2, lattice_origin=(0, 0, 0), intensity=None,
           distance=None, each_step=None) -> np.ndarray:
    """`steps` steps of spheroidal or cavernous weathering (see the module's docstring); bool volume ⊂ shape.

    durability: a positive number, or a volume of them on the shape's grid (``inf`` never erodes), e.g.
    from :func:`durability_from_minerals`; a voxel of durability D spends f/D of its budget per step.
    bubble_radius: the ball's radius in voxels (≥ 1); features about its size are what the curvature
    sees. flat_rate: what a flat face spends per step, relative to the most exposed place (0 leaves flat
    faces alone). jitter: the scatter of the rate from voxel to voxel (0 to 1), keyed on seed and
    `lattice_origin` (the lattice index of voxel (0, 0, 0)) so crops and neighbours agree.

    intensity: a [0, 1] volume on the shape's grid that directs it (a painted mask, exposure), read, as
    ``opening.weather`` reads it, at each voxel's nearest place on the original surface: a voxel spends
    its rate times that value, so 0 leaves the stone untouched there and 1 changes nothing. distance:
    ``squared_distance_to_background(shape)`` if the caller has it. each_step(k, volume): hears the stone
    after step k (what ``steps=k`` returns; the working array of the stone's box placed in a full volume
    on request, so copy what you keep).
    """
    a = as_volume(shape)
    mode, steps, bubble_radius = check_parameters(mode, steps, bubble_radius)
    flat_rate = finite_number("flat rate", flat_rate, minimum=0)
    jitter = finite_number("jitter", jitter, minimum=0)
    if flat_rate > 1 or jitter > 1:
        raise WeatheringError(f"flat rate and jitter are fractions from 0 to 1, got {flat_rate:g} and {jitter:g}")
    strength = _check_durability(durability, a.shape)
    origin = np.asarray(lattice_origin, dtype=np.int64).reshape(3)
    result = a.copy()
    box = bounding_box(a)
    if box is None or steps == 0:
        return result

    solid = a[box].copy()
    inverse = 1.0 / strength[box] if strength.ndim else np.float32(1.0 / strength)
    offset = origin + np.array([s.start for s in box])
    kernel = _BallCounter(solid.shape, bubble_radius)
    u_flat = kernel.flat_air if mode == "spheroidal" else 1.0 - kernel.flat_air
    budget = np.ones(solid.shape, np.float32)
    level = d2a = None
    if intensity is not None:
        level = np.ascontiguousarray(check_intensity(intensity, a.shape)[0][box], dtype=np.float32)
        if distance is None:
            from ..volume.morphology import squared_distance_to_background

            d2a = squared_distance_to_background(a[box])
        else:
            d2a = np.asarray(distance, np.float32)[box]
        d2a = np.ascontiguousarray(d2a)
    for step in range(steps):
        surface = np.flatnonzero(_surface(solid))
        if surface.size == 0:
            break
        c = kernel.air_fraction(solid, surface)
        u = c if mode == "spheroidal" else 1.0 - c
        spend = np.clip(flat_rate + (1.0 - flat_rate) * (u - u_flat) / (1.0 - u_flat), 0.0, 1.0)
        where = np.unravel_index(surface, solid.shape)
        if jitter:
            xi = 2.0 * hash_uniform(*(w + o for w, o in zip(where, offset)), seed=seed, stream=_JITTER_STREAM) - 1.0
            spend = spend * (1.0 + jitter * xi)
        spend = spend * (inverse[where] if np.ndim(inverse) else inverse)
        if level is not None:
            spend = spend * level[surface_voxel(d2a, where, np.sqrt(d2a.reshape(-1)[surface]))]
        left = budget.reshape(-1)[surface] - spend.astype(np.float32)
        budget.reshape(-1)[surface] = left
        solid.reshape(-1)[surface[left <= 0]] = False
        if each_step is not None:
            result[box] = solid
            each_step(step + 1, result)
    result[box] = solid
    return result


def _check_durability(durability, shape):
    if np.ndim(durability) == 0:
        try:
            value = float(durability)
        except (TypeError, ValueError):
            value = float("nan")
        if not value > 0:  # NaN fails too
            raise WeatheringError(f"durability must be a positive number (inf: never erodes), got {durability!r}")
        return np.float32(value)
    d = np.asarray(durability)
    if d.shape != shape:
        raise WeatheringError(f"the durability volume's shape {d.shape} differs from the shape volume's {shape}")
    if not np.issubdtype(d.dtype, np.number) or d.dtype == bool:
        raise WeatheringError(f"the durability volume must hold numbers, got dtype {d.dtype}")
    d = d.astype(np.float32, copy=False)
    if d.size and not (np.nanmin(d) > 0 and not np.isnan(d).any()):
        raise WeatheringError("the durability volume holds values ≤ 0 or NaN; every voxel needs a positive "
                              "durability (inf: never erodes)")
    return d


def _surface(solid):
    """Stone voxels with an air 6-neighbour (beyond the array is air)."""
    inner = solid.copy()
    for axis in range(3):
        n = solid.shape[axis]
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(0, n - 1), slice(1, n)
        inner[tuple(lo)] &= solid[tuple(hi)]
        inner[tuple(hi)] &= solid[tuple(lo)]
        edge = [slice(None)] * 3
        for end in (0, n - 1):
            edge[axis] = end
            inner[tuple(edge)] = False
    return solid & ~inner


class _BallCounter:
    """Counts the stone voxels in the ball around chosen voxels with one FFT convolution per call (the
    ball's transform is made once); exact after rounding, as every count is a whole number far below
    float32's 2²⁴."""

    def __init__(self, shape, radius):
        offsets = ball(radius)
        self.size = len(offsets)
        reach = int(np.abs(offsets).max())
        # circular convolution without wrap-around needs n + reach samples per axis
        self.padded = tuple(scipy.fft.next_fast_len(n + reach, real=True) for n in shape)
        k = np.zeros(self.padded, np.float32)
        k[tuple((offsets % np.array(self.padded)).T)] = 1.0
        self.kernel = scipy.fft.rfftn(k, workers=THREADS)
        self.shape = tuple(shape)
        # the voxel itself and its plane are stone on a flat face; the half above is air
        self.flat_air = float(np.count_nonzero(offsets[:, 2] > 0)) / self.size

    def air_fraction(self, solid, flat_index):
        spectrum = scipy.fft.rfftn(solid.astype(np.float32), s=self.padded, workers=THREADS)
        spectrum *= self.kernel
        counts = scipy.fft.irfftn(spectrum, s=self.padded, workers=THREADS)
        counts = counts[: self.shape[0], : self.shape[1], : self.shape[2]]
        stone = np.rint(counts[np.unravel_index(flat_index, self.shape)])
        return 1.0 - stone / self.size


def durability_from_minerals(material, minerals: Sequence, *, durabilities: Optional[Sequence[float]] = None,
                             height_curve: Optional[Sequence[Sequence[float]]] = None, shape=None) -> np.ndarray:
    """float32 durability volume for :func:`tafoni` from a material volume and a mineral table.

    material: a float volume (or a ``core.material.field.MaterialField``) whose values the table's intervals
    cover; minerals: ``core.weathering.minerals.Mineral`` entries. Each mineral's durability is ``durabilities[i]``
    if given (in the table's order; inf never erodes), else the table's mean radius over its own W(m): a
    mineral the weathering operator erodes with a larger SE is that much less durable, and one of radius 0
    never erodes. height_curve: optional ``[(height, multiplier), ...]`` with heights from 0 (the bottom of
    `shape`, or of the volume if no shape is given) to 1 (its top) along axis k (world z), increasing; the
    durability is multiplied by the piecewise-linear curve through them (held flat beyond its ends), the
    artist's durability graph over height of Jones et al.
    """
    values = material.volume() if hasattr(material, "volume") else np.asarray(material)
    if values.ndim != 3:
        raise WeatheringError(f"the material must be a 3-D volume, got shape {values.shape}")
    table = MineralTable(minerals)
    table.check_covers(values)
    radii = np.array([m.radius for m in minerals], dtype=np.float64)
    if durabilities is None:
        positive = radii[radii > 0]
        mean = float(positive.mean()) if positive.size else 1.0
        with np.errstate(divide="ignore"):
            per = np.where(radii > 0, mean / np.where(radii > 0, radii, 1.0), np.inf)
    else:
        per = np.array([float(x) for x in durabilities], dtype=np.float64)
        if per.shape != radii.shape:
            raise WeatheringError(f"give one durability per mineral: {len(radii)} minerals, {per.size} durabilities")
        if np.isnan(per).any() or not np.all(per > 0):
            raise WeatheringError(f"durabilities must be positive numbers (inf: never erodes), got {list(durabilities)}")
    out = per.astype(np.float32)[mineral_index(values, minerals)]
    if height_curve is not None:
        out *= _height_multiplier(height_curve, values.shape, shape)[None, None, :]
    return out


def _height_multiplier(curve, volume_shape, shape):
    points = np.asarray(curve, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2 or len(points) == 0:
        raise WeatheringError("the height curve must be a list of (height, multiplier) pairs, heights from 0 to 1")
    h, m = points[:, 0], points[:, 1]
    if not (np.all(np.isfinite(points)) and np.all(np.diff(h) > 0) and h[0] >= 0 and h[-1] <= 1):
        raise WeatheringError(f"the height curve's heights must increase from 0 to 1, got {h.tolist()}")
    if not np.all(m > 0):
        raise WeatheringError(f"the height curve's multipliers must be positive, got {m.tolist()}")
    n = volume_shape[2]
    bottom, top = 0, n - 1
    if shape is not None:
        s = as_volume(shape)
        if s.shape != tuple(volume_shape):
            raise WeatheringError(f"the shape's size {s.shape} differs from the material's {tuple(volume_shape)}")
        box = bounding_box(s)
        if box is not None:
            bottom, top = box[2].start, box[2].stop - 1
    z = (np.arange(n) - bottom) / max(1, top - bottom)
    return np.interp(z, h, m).astype(np.float32)

