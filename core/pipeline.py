"""Mesh in, weathered mesh out: the one plain function the Blender operator and the file command call.

Everything here is in world units except where a name says voxels. Minerals in the settings are given
*relative* to the averaged radius (``radius_scale`` 1.0 = the average SE), the way the paper describes its
experiments ("the averaged size of the used SE is the same as in the opening"), so a preset keeps its
character when the artist turns the overall radius up or down.
"""
from __future__ import annotations

import dataclasses
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import numpy as np

from .errors import WeatheringError, distinct, finite_number, whole_number

ProgressFn = Callable[[float, str], None]


@dataclass(frozen=True)
class MineralSpec:
    """One row of the mineral table as an artist edits it.

    Material values in [lower, upper) belong to this mineral. Its SE radius is ``radius_scale`` times the
    averaged radius, perturbed by up to ``spread_scale`` times the averaged radius (the paper's W(m), s(m)).
    ``colour`` is linear RGB in [0, 1].
    """

    name: str
    lower: float
    upper: float
    radius_scale: float = 1.0
    spread_scale: float = 0.33
    colour: tuple[float, float, float] = (0.5, 0.5, 0.5)


@dataclass(frozen=True)
class MaterialSource:
    """Which mineral sits where. Sizes are world units; values produced lie in [0, 1].

    kind: 'grains' (Voronoi mineral grains of size ``scale``), 'strata' (layers of thickness ``scale``
    along ``normal`` with ``jitter``), 'bricks' (``brick_size`` bricks in running bond, ``mortar`` wide
    joints, ``bond_offset`` shift per course), 'noise' (fBm of feature size ``scale``), or 'image_stack'
    (``images``: 2-D grey or RGB arrays stacked along z over the object's bounds, optionally with the
    paper's per-slice random pixel permutation ``permute``).
    """

    kind: str = "grains"
    scale: float = 0.08
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    jitter: float = 0.3
    brick_size: tuple[float, float, float] = (0.4, 0.2, 0.15)
    mortar: float = 0.03
    bond_offset: float = 0.5
    octaves: int = 4
    images: Optional[Sequence[np.ndarray]] = None
    permute: bool = False
    interpolate: bool = False  # blend the two nearest slices along z instead of taking the nearest


DEFAULT_MINERALS = (
    MineralSpec("hard", 0.0, 0.45, 0.9, 0.33, (0.55, 0.52, 0.47)),
    MineralSpec("medium", 0.45, 0.8, 1.0, 0.33, (0.45, 0.40, 0.34)),
    MineralSpec("fragile", 0.8, 1.0, 1.5, 0.33, (0.30, 0.27, 0.23)),
)


@dataclass(frozen=True)
class WeatherSettings:
    """What the operator's properties say. ``radius`` 0 means no erosion: the voxelised, remeshed original.

    resolution: voxels along the object's longest axis (ignored when ``voxel_size`` is given).
    correlation_length: size of the random perturbation's blobs in voxels; None follows the material's
    feature size (0 = independent per voxel, the paper's literal reading, which the dilation papers over).
    smoothing: Gaussian sigma in voxels applied to weathered surfaces when meshing; 0 keeps the voxels.
    drop_fragments: pieces that broke off with less than this fraction of their part's voxels are removed
    (0 keeps every piece, as the paper's operator does).
    """

    resolution: int = 128
    voxel_size: Optional[float] = None
    radius: float = 4.0
    iterations: int = 1
    seed: int = 0
    minerals: tuple[MineralSpec, ...] = DEFAULT_MINERALS
    material: MaterialSource = field(default_factory=MaterialSource)
    correlation_length: Optional[float] = None
    smoothing: float = 1.0
    drop_fragments: float = 0.01
    # Also hand back the stone after each of iterations 1 … n − 1 (WeatheredMesh.steps), each exactly what
    # that many iterations give, from the one weathering pass (the aging sequence).
    keep_steps: bool = False
    # How the stone wears: the paper's operator ('morphological'), or Jones et al.'s curvature-driven
    # 'spheroidal' (rounding) and 'cavernous' (tafoni) weathering, `steps` steps with a ball of
    # `bubble_radius` voxels; those two use the mineral table as durability, not radius and iterations.
    mode: str = "morphological"
    steps: int = 30
    bubble_radius: float = 4.0
    # Rain and wind from `exposure_direction` (world; (0, 0, 1) is from above): 0 weathers every surface
    # alike, 1 weathers each as much as it is exposed (core.exposure.directional_exposure).
    exposure_direction: tuple[float, float, float] = (0.0, 0.0, 1.0)
    exposure_strength: float = 0.0
    # weather_mesh's point_mask read the other way round: 1 − mask.
    invert_mask: bool = False
    # Per result vertex, the radius (world units) of the largest air ball touching the surface there
    # (WeatheredMesh.accessibility; the paper's §4.3: moss and dirt in what rain cannot reach).
    accessibility: bool = False
    # Voxels along a tile's edge: the job in cubes with halos (core.tiles), equal to the dense job in memory
    # bounded by the tile; 0 picks for itself: dense while the dense job fits the memory available, tiles
    # beyond (with a tile size that fits it), and tiles too where the stone fills so little of its grid
    # that the tiles near its faces are much less work (tiles.sparse_plan).
    tile_size: int = 0


def settings_from_dict(data: dict) -> WeatherSettings:
    """The inverse of ``dataclasses.asdict(settings)``: settings rebuilt from plain data (e.g. in another
    process)."""
    data = dict(data)
    data["minerals"] = tuple(MineralSpec(**{**m, "colour": tuple(m["colour"])}) for m in data["minerals"])
    material = dict(data["material"])
    material["normal"] = tuple(material["normal"])
    material["brick_size"] = tuple(material["brick_size"])
    data["material"] = MaterialSource(**material)
    if "exposure_direction" in data:
        data["exposure_direction"] = tuple(data["exposure_direction"])
    return WeatherSettings(**data)


@dataclass(frozen=True)
class Estimate:
    grid_shape: tuple[int, int, int]
    voxel_size: float
    peak_bytes: int
    seconds: float


@dataclass
class WeatheredMesh:
    """Result in world space. colours are linear RGBA per vertex; depth is how far the surface receded
    from the original, in world units (0 on untouched surface)."""

    vertices: np.ndarray
    faces: np.ndarray
    mineral_index: np.ndarray
    colours: np.ndarray
    depth: np.ndarray
    mineral_names: tuple[str, ...]
    stats: dict
    steps: tuple = ()  # with settings.keep_steps: the results of 1 … iterations − 1 iterations
    accessibility: Optional[np.ndarray] = None  # with settings.accessibility: (V,) float32, world units


# Peak memory of a job: bytes per voxel of the grid (occupancy, sub-voxel distance, the distance transform,
# the weathering working set, the meshing field) plus a fixed part. Measured with VmHWM on Suzanne from 127
# to 407 voxels along its length, 1 and 3 iterations: 26-32 B/voxel; 48 keeps the refusal on the safe side.
BYTES_PER_VOXEL = 48
FIXED_BYTES = 64 * 2**20
# Seconds per voxel on the reference 2-core machine: voxelise, meshing and the first distance transform
# once, then per iteration (the remeshed Suzanne of bench_operator: 1.2 s for 8 M voxels and one
# iteration, 5.0 s for 30 M and three, 4.5 s for 62 M and one, 12.3 s for 62 M and three).
SECONDS_PER_VOXEL = 6e-8
SECONDS_PER_VOXEL_ITERATION = 6e-8
# A spheroidal or cavernous step is one FFT convolution of the stone's box (bench_tafoni: 30 steps on
# 128³ in 0.6-0.9 s).
SECONDS_PER_VOXEL_STEP = 2e-8
MIN_RESOLUTION = 8
MIN_TILE = 8
MAX_RESOLUTION = 2048
MODES = ("morphological", "spheroidal", "cavernous")
# Accessibility is measured up to this radius in voxels: a face more open than that reads as open.
ACCESSIBILITY_VOXELS = 16.0


def check_settings(settings: WeatherSettings) -> None:
    """Refuse settings that cannot work, before any voxel is allocated (the adapters call this first).

    Each value goes through the check the engine makes when it uses it; only the resolution's range, the
    minerals' relative radii and the table's coverage of 0–1 are the pipeline's own.
    """
    from . import exposure, meshing, tafoni, voxelise, weathering

    if settings.mode not in MODES:
        raise WeatheringError(f"mode must be one of {', '.join(MODES)}, got {settings.mode!r}")
    if settings.mode != "morphological":
        tafoni.check_parameters(settings.mode, settings.steps, settings.bubble_radius)
        if settings.keep_steps:
            raise WeatheringError(f"the aging sequence follows iterations, which {settings.mode} weathering does "
                                  "not use (it runs its steps); turn Aging Sequence off or use Morphological")
    strength = finite_number("exposure strength", settings.exposure_strength, minimum=0)
    if strength > 1:
        raise WeatheringError(f"exposure strength must be a number from 0 to 1, got {strength:g}")
    if strength > 0:
        exposure.check_direction(settings.exposure_direction)
    if settings.voxel_size is None:
        # The operator's resolution has no hard range (a script's 100000 would be clamped without a word):
        # this is where it is refused, in the file command's terms.
        in_range = (f"resolution must be a whole number from {MIN_RESOLUTION} to {MAX_RESOLUTION} voxels, "
                    f"got {settings.resolution!r}")
        try:
            resolution = whole_number("resolution", settings.resolution, minimum=MIN_RESOLUTION)
        except WeatheringError:
            raise WeatheringError(in_range) from None
        if resolution > MAX_RESOLUTION:
            raise WeatheringError(in_range)
    else:
        voxelise.check_voxel_size(settings.voxel_size)
    weathering.check_parameters(settings.radius, settings.iterations, settings.correlation_length or 0.0)
    tile = whole_number("tile size (voxels)", settings.tile_size, minimum=0)
    if 0 < tile < MIN_TILE:
        raise WeatheringError(f"tile size must be 0 (automatic) or at least {MIN_TILE} voxels, got {tile}")
    meshing.check_smoothing(settings.smoothing)
    weathering.check_fragment_fraction(settings.drop_fragments)
    if not settings.minerals:
        raise WeatheringError("the mineral table is empty; add at least one mineral")
    for m in settings.minerals:  # relative to the averaged radius: the pipeline's own values
        finite_number(f"mineral {m.name!r}: radius ×", m.radius_scale, minimum=0)
        finite_number(f"mineral {m.name!r}: spread ×", m.spread_scale, minimum=0)
    check_mineral_table(settings.minerals)


def check_mineral_table(minerals: Sequence[MineralSpec]) -> None:
    """Every material source yields values in [0, 1], so the table must cover it without gaps or overlaps."""
    from .weathering import Mineral, mineral_index

    table = [Mineral(m.name, m.lower, m.upper, 0.0) for m in minerals]  # empty intervals raise here
    mineral_index(np.zeros(1), table)  # overlaps raise here
    previous, reached = None, 0.0
    for mineral in sorted(minerals, key=lambda m: m.lower):
        if mineral.lower > reached + 1e-9:
            _gap(previous, mineral, reached, mineral.lower)
        previous, reached = mineral, max(reached, mineral.upper)
    if reached < 1.0 - 1e-9:
        _gap(previous, None, reached, 1.0)


def _gap(before, after, lower, upper):
    where = (f"between {before.name!r} and {after.name!r}" if before and after
             else f"below {after.name!r}" if after else f"above {before.name!r}")
    low, high = distinct(lower, upper)
    raise WeatheringError(
        f"the mineral table has a gap {where}: material values from {low} to {high} belong to no "
        "mineral; make the intervals meet so they cover 0 to 1")


def face_bounds(vertices, triangles) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) world bounds of the vertices the faces use (`triangles`: their corner indices, in
    any shape).

    Loose vertices (construction points, strays left by modelling, importers' extras) are never voxelised,
    so they must not size the grid either: one far away would make every voxel too coarse.
    """
    from .voxelise import check_indexed

    v, t = check_indexed(vertices, triangles)
    used = np.zeros(len(v), dtype=bool)
    used[t.ravel()] = True
    points = v[used]
    bad = int(np.count_nonzero(~np.isfinite(points).all(axis=1)))
    if bad:
        raise WeatheringError(
            f"the mesh has non-finite vertex coordinates (NaN or infinity) at {bad} of the {len(points)} "
            "vertices its faces use; delete or fix them, or the modifier or transform that made them")
    return points.min(axis=0), points.max(axis=0)


def voxel_size_for(lower, upper, settings: WeatherSettings) -> float:
    if settings.voxel_size is not None:
        return float(settings.voxel_size)
    extent = float(np.max(np.asarray(upper, float) - np.asarray(lower, float)))
    if not np.isfinite(extent):
        raise WeatheringError("the mesh is too large: its size is not a finite number; scale it down")
    if extent <= 0:
        raise WeatheringError("the mesh has no size: its bounding box is a point")
    return extent / int(settings.resolution)


def estimate(lower, upper, settings: WeatherSettings, *, budget: Optional[int] = None,
             directed: bool = False) -> Estimate:
    """Grid size, peak memory and time of a job from the mesh bounds alone, before anything is allocated:
    of the plan ``weather_mesh`` runs with this memory budget in bytes (default the memory available), the
    tiled figures when it runs in tiles (``tiled_plan``). directed: a painted mask is given (it runs dense)."""
    check_settings(settings)
    from .voxelise import grid_for

    h = voxel_size_for(lower, upper, settings)
    grid = grid_for(lower, upper, h, 0)
    dense = _dense_estimate(grid, h, settings)
    tiled = tiled_plan(grid, settings, budget, directed=directed, dense=dense)
    return dense if tiled is None else Estimate(grid.shape, h, tiled.peak_bytes, tiled.seconds)


def _dense_estimate(grid, h: float, settings: WeatherSettings) -> Estimate:
    n = grid.voxel_count
    if settings.mode == "morphological":
        work = SECONDS_PER_VOXEL_ITERATION * (int(settings.iterations) if settings.radius > 0 else 0)
    else:
        work = SECONDS_PER_VOXEL_STEP * int(settings.steps)
    seconds = n * (SECONDS_PER_VOXEL + work)
    # Each kept step holds its stone as bits until it is meshed.
    kept = n * (int(settings.iterations) - 1) // 8 if settings.keep_steps else 0
    return Estimate(grid.shape, h, int(n * BYTES_PER_VOXEL + FIXED_BYTES + kept), float(seconds))


def tiled_plan(grid, settings: WeatherSettings, budget: Optional[int] = None, *, directed: bool = False,
               dense: Optional[Estimate] = None):
    """The tiled estimate (``core.tiles.TiledEstimate``) when the job on `grid` runs in tiles, None when it
    runs dense: what ``estimate`` reports and ``weather_mesh`` runs.

    In tiles when ``core.tiles.use_tiles`` says so (an explicit tile size, or automatic and the dense job
    would not fit the budget), except that automatic keeps a job dense that the tiles would need more
    memory for than it (a small grid under a budget below the fixed part, where halos and the tiles' own
    machinery cost more than they save): either is refused then, and the refusal quotes the smaller.
    """
    from . import tiles
    from .voxelise import MAX_VOXELS

    if not tiles.use_tiles(grid.shape, settings, budget, directed=directed):
        return None
    tiled = tiles.estimate_tiled(grid, settings, tile_size=int(settings.tile_size), budget=budget)
    dense = _dense_estimate(grid, grid.voxel_size, settings) if dense is None else dense
    if not int(settings.tile_size) and grid.voxel_count <= MAX_VOXELS and tiled.peak_bytes >= dense.peak_bytes:
        return None
    return tiled


def _worn_away(settings: WeatherSettings, sdf, distance) -> str:
    """Why weathering removed everything, and what to change.

    An opening removes every part thinner than its ball. When the whole stone is that thin, fewer
    iterations cannot help, and for a stone under a voxel thick no radius that erodes at all can: the
    resolution is the limit, and the message says by how much it must at least grow.
    """
    from .voxelise import SDF_BAND

    deepest = float(-sdf.min())  # depth of the deepest voxel centre, exact within the band
    if deepest >= SDF_BAND - 0.5:
        deepest = float(np.sqrt(distance.max())) - 0.5
    if settings.mode != "morphological":
        return _worn_away_by_steps(settings, deepest)
    radius = float(settings.radius)
    if deepest >= radius:
        return f"weathering removed the whole object; {worn_advice(settings.mode)}, or raise the resolution"
    # The surface may lie up to half a voxel beyond the deepest centre (a slab whose faces lie on voxel
    # centres reads 0 deep), so half the thickness is at most deepest + 0.5: the factor is a lower bound.
    half = deepest + 0.5
    factor = max(2, int(np.floor(radius / half)) + 1)
    advice = f"raise the resolution at least {factor}×"
    if settings.resolution * factor > MAX_RESOLUTION:
        advice = f"even the highest resolution ({MAX_RESOLUTION}) is too coarse; give it thickness (Solidify)"
    if deepest >= 1.0:
        advice += f", or lower the radius below {deepest:.2g}"
    return (f"weathering removed the whole object: it is at most about {2 * half:.2g} voxels thick, and an "
            f"erosion radius of {radius:g} voxels wears away anything thinner than {2 * radius:g}; {advice}")


# What wears a stone less in the spheroidal and cavernous modes, whose durability is the mineral table's
# mean radius × over each mineral's.
STEPS_WEAR = "make its minerals more durable (a lower radius ×)"


def worn_advice(mode: str) -> str:
    """What to lower when a mode's weathering took too much (mode: pipeline's, or the operator's in capitals)."""
    if mode.lower() == "morphological":
        return "lower the radius or the iterations"
    return f"lower the steps or {STEPS_WEAR}"


def _worn_away_by_steps(settings: WeatherSettings, deepest: float) -> str:
    """_worn_away for the spheroidal and cavernous modes, in their terms: steps, durability, bubble radius.

    A step removes at most the surface layer (voxels with an air face-neighbour), so a voxel k layers in
    (k ≥ its distance to the air) outlasts k − 1 steps: fewer steps than the deepest voxel's depth always
    leave it, and at k× the resolution the stone is at most k times as many voxels thick.
    """
    steps, mode = int(settings.steps), settings.mode
    half = deepest + 0.5  # at most half the thickness, as in _worn_away
    durable = STEPS_WEAR
    if steps < np.ceil(deepest):
        # Its core outlasted the steps: what is left broke into pieces too small to keep.
        return (f"weathering removed the whole object: its {steps} {mode} steps left only pieces smaller than "
                f"Drop Fragments ({float(settings.drop_fragments):g} of the stone), which were dropped; lower the "
                f"steps or Drop Fragments, or {durable}")
    factor = max(2, int(np.floor(steps / half)) + 1)
    advice = [f"raise the resolution at least {factor}×"]
    if settings.resolution * factor > MAX_RESOLUTION:
        advice = [f"even the highest resolution ({MAX_RESOLUTION}) is too coarse; give it thickness (Solidify)"]
    if np.ceil(deepest) >= 2:
        advice.append(f"lower the steps below {int(np.ceil(deepest))}")
    advice.append(durable)
    if mode == "spheroidal" and half <= float(settings.bubble_radius):
        advice.append(f"lower the bubble radius ({float(settings.bubble_radius):g} voxels: a ball as wide as the "
                      "stone finds every place of it convex)")
    return (f"weathering removed the whole object: it is at most about {2 * half:.2g} voxels thick, and {steps} "
            f"{mode} steps wear up to {steps} voxel layers from every side; " + ", ".join(advice[:-1])
            + f", or {advice[-1]}")


def core_minerals(settings: WeatherSettings):
    """The artist's relative mineral table as the engine's transfer functions, in voxels."""
    from .weathering import Mineral

    r = float(settings.radius)
    return [Mineral(m.name, m.lower, m.upper, m.radius_scale * r, m.spread_scale * r) for m in settings.minerals]


def correlation_voxels(settings: WeatherSettings, voxel_size: float) -> float:
    """ε's correlation length: the caller's, or the material's feature size (never below the radius)."""
    if settings.correlation_length is not None:
        return float(settings.correlation_length)
    src = settings.material
    if src.kind == "bricks":
        feature = float(min(src.brick_size)) / voxel_size
    elif src.kind == "image_stack":
        feature = 0.0
    else:
        feature = float(src.scale) / voxel_size
    return max(feature, float(settings.radius), 1.0)


def check_point_mask(point_mask, vertex_count: int) -> Optional[np.ndarray]:
    """The per-vertex mask as float32 in [0, 1] (values outside are clipped: a painted attribute may
    overshoot), or None for "everywhere"; refused when it does not match the vertices or is not finite."""
    if point_mask is None:
        return None
    mask = np.asarray(point_mask)
    if mask.dtype == bool:
        mask = mask.astype(np.float32)
    if mask.shape != (vertex_count,) or not np.issubdtype(mask.dtype, np.number):
        raise WeatheringError(f"the mask needs one number per vertex ({vertex_count}), got an array of shape "
                              f"{mask.shape}")
    mask = mask.astype(np.float32)
    if not np.isfinite(mask).all():
        raise WeatheringError("the mask holds NaN or infinite values; repaint or recompute it")
    return np.clip(mask, 0.0, 1.0)


# The surface voxels the directed operators read the intensity at (weathering._surface_voxel's choice: a
# stone voxel next to the air, the nearest of a cell's corners where the gradient leaves none) lie within
# this squared distance of the air.
_SURFACE_D2 = 4


def directing_intensity(occupancy, distance, grid, vertices, triangles, mask, settings: WeatherSettings):
    """The [0, 1] intensity volume the mask and the exposure give, on the stone's surface voxels (the only
    ones the directed operators read), or None when nothing directs the weathering.

    intensity = mask · (1 − strength + strength · exposure): the painted mask says where, the exposure how
    much. The mask is carried to each surface voxel's centre from the nearest point of the mesh.
    """
    strength = float(settings.exposure_strength)
    if mask is not None and settings.invert_mask:
        mask = 1.0 - mask
    if mask is not None and mask.min() >= 1.0:
        mask = None  # everywhere: the same as no mask, without the surface query
    if mask is None and strength <= 0:
        return None
    surface = np.flatnonzero(occupancy.reshape(-1) & (distance.reshape(-1) <= _SURFACE_D2))
    level = np.ones(surface.size, np.float32)
    if mask is not None and mask.max() <= 0:
        level[:] = 0.0
    elif mask is not None:
        from .transfer import SurfaceIndex

        # A painted mask varies over many voxels: it is read once per 2×2×2 block of the surface layer (at
        # the block's centre, within √3/2 voxel of each of its voxels), a quarter of the queries.
        half = tuple((n + 1) // 2 for n in occupancy.shape)
        keys, which = np.unique(np.ravel_multi_index([i // 2 for i in np.unravel_index(surface, occupancy.shape)],
                                                     half), return_inverse=True)
        blocks = np.stack(np.unravel_index(keys, half), axis=1)
        centres = np.asarray(grid.origin, np.float64) + (2 * blocks + 0.5) * float(grid.voxel_size)
        found = SurfaceIndex.for_voxels(vertices, triangles, grid.voxel_size).nearest(centres)
        values = np.einsum("vk,vk->v", found.weights, mask[np.asarray(triangles)[found.triangle]])
        level = values.astype(np.float32)[which.reshape(-1)]
    if strength > 0 and level.max() > 0:
        from .exposure import directional_exposure

        exposed = directional_exposure(occupancy, settings.exposure_direction).reshape(-1)[surface]
        level *= np.float32(1.0 - strength) + np.float32(strength) * exposed
    intensity = np.zeros(occupancy.shape, np.float32)
    intensity.reshape(-1)[surface] = np.clip(level, 0.0, 1.0)
    return intensity


def weather_mesh(vertices, triangles, settings: WeatherSettings, progress: Optional[ProgressFn] = None, *,
                 point_mask=None, executor=None, memory_budget: Optional[int] = None) -> WeatheredMesh:
    """Voxelise a world-space triangle mesh, weather it, mesh it back with mineral colours and depth.

    In tiles (core.tiles) when ``settings.tile_size`` says so, or with 0 when the dense job would not fit
    ``memory_budget`` (bytes; default the memory available) and the tiles need less (``tiled_plan``, which
    ``estimate`` reports): the same result. executor: any
    ``concurrent.futures.Executor`` the tiles run on (default: threads in this process).

    point_mask: (V,) numbers from 0 to 1, one per vertex (a painted vertex group), saying where the stone
    may weather: each surface voxel takes the value at its nearest point of the mesh; None weathers
    everywhere. With ``settings.invert_mask`` it is read as 1 − mask.
    """
    import time

    from . import materials, meshing, voxelise, weathering

    check_settings(settings)
    report = progress or (lambda fraction, message: None)
    timings = {}
    clock = [time.perf_counter()]

    def step(name, fraction):
        now = time.perf_counter()
        timings[name] = now - clock[0]
        clock[0] = now
        report(fraction, name)

    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles)
    lower, upper = face_bounds(v, t)
    mask = check_point_mask(point_mask, len(v))
    h = voxel_size_for(lower, upper, settings)
    from . import tiles

    if tiled_plan(voxelise.grid_for(lower, upper, h, 0), settings, memory_budget,
                  directed=mask is not None) is not None:
        return tiles.weather_tiled(v, t, settings, progress, executor=executor, tile_size=int(settings.tile_size),
                                   budget=memory_budget)
    # Automatic, and dense (it fits, or tiles would need more): still tiles where the stone fills little of
    # its grid.
    plan = tiles.sparse_plan(v, t, h, settings) if mask is None and not int(settings.tile_size) else None
    if plan is not None:
        return tiles.weather_tiled(v, t, settings, progress, executor=executor, budget=memory_budget, plan=plan)
    report(0.0, "voxelising")
    # No padding beyond the voxeliser's own: the morphology counts the array border as background and
    # the weathering never grows the stone, so extra background would only cost work.
    occupancy, grid, signed_distance = voxelise.solid(v, t, voxel_size=h)
    step("voxelise", 0.15)

    minerals = core_minerals(settings)
    iterations = int(settings.iterations)
    morphological = settings.mode == "morphological"
    weathers = settings.radius > 0 and iterations > 0 if morphological else int(settings.steps) > 0
    from .morphology import squared_distance_to_background

    # The sub-voxel distance is only needed for meshing: it is computed beside the weathering.
    with ThreadPoolExecutor(max_workers=1) as pool:
        sdf = pool.submit(signed_distance, False)
        # One distance transform serves the weathering's first erosion and the depth of deep hollows.
        distance = squared_distance_to_background(occupancy)
        # An image stack spans the object's bounds, as the paper stacks its slices.
        material_field = materials.MaterialField(grid, settings.material, seed=int(settings.seed),
                                        image_box=(lower, upper))
        kept = {}
        intensity = directing_intensity(occupancy, distance, grid, v, t, mask, settings) if weathers else None
        if weathers and not morphological:
            shape = _tafoni(occupancy, distance, grid, material_field, intensity, settings, report)
            shape = weathering.drop_fragments(shape, occupancy, float(settings.drop_fragments))
        elif weathers:
            done = [0]

            def on_iteration(k):
                done[0] = k
                report(0.15 + 0.6 * k / iterations, f"weathering {min(k + 1, iterations)}/{iterations}")

            # The band's material is the slow part of an iteration: its slabs move the bar on big grids.
            material_field.on_slab = lambda f: report(0.15 + 0.6 * (done[0] + 0.5 * f) / iterations,
                                                      f"weathering {done[0] + 1}/{iterations}: material")

            shape = weathering.weather(
                occupancy, material_field, minerals, float(settings.radius), seed=int(settings.seed),
                iterations=iterations, correlation_length=correlation_voxels(settings, h),
                lattice_origin=grid.lattice_origin, on_iteration=on_iteration, distance=distance,
                intensity=intensity, each_step=(lambda k, stone: kept.__setitem__(k, np.packbits(stone)) if k < iterations else None)
                if settings.keep_steps else None)
            shape = weathering.drop_fragments(shape, occupancy, float(settings.drop_fragments))
        else:
            shape = occupancy
        del intensity
        sdf = sdf.result()
    step("weather", 0.75)
    if not shape.any():
        raise WeatheringError(_worn_away(settings, sdf, distance))

    def finish(shape, fraction):
        # Each step is meshed on its own, so its surface is exactly what a run with that many iterations makes.
        start = 0.75 + 0.25 * fraction[0]
        span = 0.25 * (fraction[1] - fraction[0])
        verts, faces, normals = meshing.mesh_volume(shape, grid, original_sdf=sdf,
                                                    smoothing=float(settings.smoothing), normals=True)
        step("mesh", start + 0.6 * span)
        index, depth = meshing.surface_attributes(verts, grid, material_field, minerals, sdf, normals=normals,
                                                  distance=distance)
        colours = meshing.mineral_colours(index, [m.colour for m in settings.minerals])
        reach = None
        if settings.accessibility:
            from .exposure import accessibility, accessibility_at

            reach = accessibility_at(verts, accessibility(shape, max_radius=ACCESSIBILITY_VOXELS), grid)
        step("attributes", start + span)
        stats = {
            "grid_shape": grid.shape,
            "voxel_size": h,
            "voxels_before": int(occupancy.sum()),
            "voxels_after": int(shape.sum()),
            "timings": dict(timings),
        }
        return WeatheredMesh(verts, faces, index, colours, depth, tuple(m.name for m in settings.minerals), stats,
                             accessibility=reach)

    earlier = []
    if settings.keep_steps and iterations > 1:
        for k in range(1, iterations):
            if not weathers:
                break
            # Every step is a superset of the last, which is not empty: none of them is.
            stone = np.unpackbits(kept.pop(k), count=occupancy.size).reshape(occupancy.shape).view(bool)
            stone = weathering.drop_fragments(stone, occupancy, float(settings.drop_fragments))
            earlier.append(finish(stone, ((k - 1) / iterations, k / iterations)))
    result = finish(shape, ((iterations - 1) / iterations if earlier else 0.0, 1.0))
    if settings.keep_steps and iterations > 1 and not weathers:
        earlier = [result] * (iterations - 1)  # nothing erodes: every step is the remeshed original
    result.steps = tuple(earlier)
    return result


def _tafoni(occupancy, distance, grid, material_field, intensity, settings: WeatherSettings, report):
    """Spheroidal or cavernous weathering of the voxelised stone, its durability from the mineral table."""
    from .tafoni import durability_from_minerals, tafoni

    steps = int(settings.steps)
    # A step removes at most the surface layer, so only voxels within `steps` of the air can go: only their
    # material is evaluated. The radii are relative (durability is the table's mean radius over each
    # mineral's), so radius 0 does not make the stone everlasting.
    reach = occupancy & (distance <= (steps + 1) ** 2)
    unit = [dataclasses.replace(m, radius=float(spec.radius_scale))
            for m, spec in zip(core_minerals(settings), settings.minerals)]
    durability = durability_from_minerals(material_field.volume(mask=reach), unit)
    del reach
    return tafoni(occupancy, durability, mode=settings.mode, steps=steps, bubble_radius=float(settings.bubble_radius),
                  seed=int(settings.seed), lattice_origin=grid.lattice_origin, intensity=intensity, distance=distance,
                  each_step=lambda k, _stone: report(0.15 + 0.6 * k / steps, f"{settings.mode} step {k}/{steps}"))
