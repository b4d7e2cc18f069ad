"""The settings of a weathering job, their limits and their checks: what every adapter hands the engine.

Everything here is in world units except where a name says voxels. Minerals are given *relative* to the
averaged radius (``radius_scale`` 1.0 = the average SE), the way the paper describes its experiments ("the
averaged size of the used SE is the same as in the opening"), so a preset keeps its character when the
artist turns the overall radius up or down. Every default and limit is core.schema's. Imports no scipy at
module level: Blender's start-up reads it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import numpy as np

from . import schema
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
    radius_scale: float = schema.mineral_field("radius_scale").default
    spread_scale: float = schema.mineral_field("spread_scale").default
    colour: tuple[float, float, float] = schema.mineral_field("colour").default


@dataclass(frozen=True)
class JointSet:
    """A family of parallel joints (fractures) laid over the material (core.material.joints): planes with
    unit `normal` (world), `spacing` apart (world units), each shifted by up to ±jitter/2 of the spacing,
    `width` wide (world units, at least a voxel); `seed` is added to the job's seed for this set."""

    normal: tuple[float, float, float] = (1.0, 0.0, 0.0)
    spacing: float = 0.5
    jitter: float = 0.3
    width: float = 0.03
    seed: int = 0


def standard_joints(count: int, *, strike: float = 0.0, spacing: float = 0.5, width: float = 0.03,
                    jitter: float = 0.3, bedding=(0.0, 0.0, 1.0)) -> tuple:
    """The panel's joint sets: up to three families as jointed rock usually has them, the first two across
    the bedding and at right angles to each other (the first's normal turned `strike` degrees from world X
    about the bedding normal), the third along the bedding planes; one spacing, width and jitter for all,
    each set its own seed (1, 2, 3) so their jitter differs."""
    count = whole_number("joint sets", count, minimum=0)
    if count > 3:
        raise WeatheringError(f"joint sets are 0 to 3 families, got {count}")
    n = np.asarray(bedding, dtype=np.float64)
    if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) == 0:
        raise WeatheringError(f"the bedding direction must be three finite numbers, not all 0, got {bedding!r}")
    n = n / np.linalg.norm(n)
    # a direction in the bedding plane: world X projected onto it (world Y when X is the normal)
    ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = ref - n * (ref @ n)
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    a = np.radians(finite_number("joint strike (degrees)", strike))
    first = np.cos(a) * u + np.sin(a) * v
    normals = (first, np.cross(n, first), n)
    return tuple(JointSet(tuple(float(x) for x in normals[i]), spacing, jitter, width, i + 1) for i in range(count))


@dataclass(frozen=True)
class MaterialSource:
    """Which mineral sits where. Sizes are world units; values produced lie in [0, 1].

    kind: 'grains' (Voronoi mineral grains of size ``scale``), 'strata' (layers of thickness ``scale``
    along ``normal`` with ``jitter``), 'bricks' (``brick_size`` bricks in running bond, ``mortar`` wide
    joints, ``bond_offset`` shift per course), 'noise' (fBm of feature size ``scale``), or 'image_stack'
    (``images``: 2-D grey or RGB arrays stacked along z over the object's bounds, optionally with the
    paper's per-slice random pixel permutation ``permute``).
    """

    kind: str = schema.default("material_source").lower()
    scale: float = schema.default("scale")
    normal: tuple[float, float, float] = schema.default("normal")
    jitter: float = schema.default("jitter")
    brick_size: tuple[float, float, float] = schema.default("brick_size")
    mortar: float = schema.default("mortar")
    bond_offset: float = schema.default("bond_offset")
    octaves: int = schema.default("octaves")
    images: Optional[Sequence[np.ndarray]] = None
    permute: bool = schema.default("permute")
    # Blend the two nearest slices along z instead of taking the nearest.
    interpolate: bool = schema.default("interpolate")
    # Up to three joint sets over any kind; their voxels take `joint_value` (weak, like mortar: give it to
    # the fragile mineral's interval).
    joints: tuple[JointSet, ...] = ()
    joint_value: float = schema.default("joint_value")


DEFAULT_MINERALS = tuple(MineralSpec(**row) for row in schema.DEFAULT_MINERALS)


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

    resolution: int = schema.default("resolution")
    voxel_size: Optional[float] = None
    radius: float = schema.default("radius")
    iterations: int = schema.default("iterations")
    seed: int = schema.default("seed")
    minerals: tuple[MineralSpec, ...] = DEFAULT_MINERALS
    material: MaterialSource = field(default_factory=MaterialSource)
    correlation_length: Optional[float] = None
    smoothing: float = schema.default("smoothing")
    drop_fragments: float = schema.default("drop_fragments")
    # Also hand back the stone after each of iterations 1 … n − 1 (WeatheredMesh.steps), each exactly what
    # that many iterations give, from the one weathering pass (the aging sequence).
    keep_steps: bool = schema.default("sequence")
    # How the stone wears: the paper's operator ('morphological'), or Jones et al.'s curvature-driven
    # 'spheroidal' (rounding) and 'cavernous' (tafoni) weathering, `steps` steps with a ball of
    # `bubble_radius` voxels; those two use the mineral table as durability, not radius and iterations.
    mode: str = schema.default("mode").lower()
    steps: int = schema.default("steps")
    bubble_radius: float = schema.default("bubble_radius")
    # Rain and wind from `exposure_direction` (world; (0, 0, 1) is from above): 0 weathers every surface
    # alike, 1 weathers each as much as it is exposed (core.exposure.directional_exposure).
    exposure_direction: tuple[float, float, float] = schema.default("exposure_direction")
    exposure_strength: float = schema.default("exposure_strength")
    # weather_mesh's point_mask read the other way round: 1 − mask.
    invert_mask: bool = schema.default("invert_mask")
    # Per result vertex, the radius (world units) of the largest air ball touching the surface there
    # (WeatheredMesh.accessibility; the paper's §4.3: moss and dirt in what rain cannot reach).
    accessibility: bool = schema.default("accessibility")
    # Voxels along a tile's edge: the job in cubes with halos (core.tiles), equal to the dense job in memory
    # bounded by the tile; 0 picks for itself: dense while the dense job fits the memory available, tiles
    # beyond (with a tile size that fits it), and tiles too where the stone fills so little of its grid
    # that the tiles near its faces are much less work (tiles.sparse_plan).
    tile_size: int = schema.default("tile_size")
    # Bedding (issue 24): every SE an ellipsoid `anisotropy` times longer along the bedding planes than
    # across them (1 = the paper's ball); the planes' normal is `bedding` (world) with bedding_source
    # 'direction', or the strata material's own normal with 'strata'.
    anisotropy: float = schema.default("anisotropy")
    bedding: tuple[float, float, float] = schema.default("bedding")
    bedding_source: str = schema.default("bedding_source").lower()
    # Rain that runs (issue 24): the rain from exposure_direction runs down the surface, and the weathering
    # grows with the water each place carries: intensity × (1 − runoff + runoff · wetness).
    runoff: float = schema.default("runoff")
    # Per result vertex, the wetness in [0, 1] of the water running on the weathered surface
    # (WeatheredMesh.wetness, for the material to streak and darken).
    wetness: bool = schema.default("wetness")


#: Where the bedding planes' normal comes from (WeatherSettings.bedding_source).
BEDDING_SOURCES = tuple(c.lower() for c in schema.setting("bedding_source").ids)


def bedding_normal(settings: "WeatherSettings"):
    """The bedding planes' normal (world = the grid's axes) the settings name."""
    if settings.bedding_source == "strata":
        return tuple(float(v) for v in settings.material.normal)
    return tuple(float(v) for v in settings.bedding)


def settings_from_dict(data: dict) -> WeatherSettings:
    """The inverse of ``dataclasses.asdict(settings)``: settings rebuilt from plain data (e.g. in another
    process)."""
    data = dict(data)
    data["minerals"] = tuple(MineralSpec(**{**m, "colour": tuple(m["colour"])}) for m in data["minerals"])
    material = dict(data["material"])
    material["normal"] = tuple(material["normal"])
    material["brick_size"] = tuple(material["brick_size"])
    material["joints"] = tuple(JointSet(**{**j, "normal": tuple(j["normal"])}) for j in material.get("joints", ()))
    data["material"] = MaterialSource(**material)
    for name in ("exposure_direction", "bedding"):
        if name in data:
            data[name] = tuple(data[name])
    return WeatherSettings(**data)


MIN_RESOLUTION = schema.setting("resolution").min
MAX_RESOLUTION = schema.setting("resolution").max
MIN_TILE = schema.MIN_TILE
MODES = tuple(mode.lower() for mode in schema.setting("mode").ids)


# Accessibility is measured up to this radius in voxels: a face more open than that reads as open.
ACCESSIBILITY_VOXELS = 16.0


def check_settings(settings: WeatherSettings) -> None:
    """Refuse settings that cannot work, before any voxel is allocated (the adapters call this first).

    Each value goes through the check the engine makes when it uses it; only the resolution's range, the
    minerals' relative radii and the table's coverage of 0–1 are the pipeline's own.
    """
    from .volume import meshing, voxelise
    from .weathering import exposure, opening, tafoni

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
    from .weathering import runoff
    from .volume.morphology import Ellipsoid

    if strength > 0 or runoff.check_runoff(settings.runoff) > 0 or settings.wetness:
        exposure.check_direction(settings.exposure_direction)
    if settings.bedding_source not in BEDDING_SOURCES:
        raise WeatheringError(f"bedding source must be one of {', '.join(BEDDING_SOURCES)}, "
                              f"got {settings.bedding_source!r}")
    Ellipsoid(settings.anisotropy, bedding_normal(settings))
    if settings.mode != "morphological" and float(settings.anisotropy) != 1.0:
        raise WeatheringError(f"anisotropy shapes the morphological operator's structuring elements; the "
                              f"{settings.mode} mode grows its own bubbles: set Anisotropy to 1 or use Morphological")
    from .material.joints import check_joint_sets, check_joint_value

    check_joint_sets(getattr(settings.material, "joints", ()))
    check_joint_value(getattr(settings.material, "joint_value", 0.95))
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
    opening.check_parameters(settings.radius, settings.iterations, settings.correlation_length or 0.0)
    tile = whole_number("tile size (voxels)", settings.tile_size, minimum=0)
    if 0 < tile < MIN_TILE:
        raise WeatheringError(f"tile size must be 0 (automatic) or at least {MIN_TILE} voxels, got {tile}")
    meshing.check_smoothing(settings.smoothing)
    opening.check_fragment_fraction(settings.drop_fragments)
    if not settings.minerals:
        raise WeatheringError("the mineral table is empty; add at least one mineral")
    for m in settings.minerals:  # relative to the averaged radius: the pipeline's own values
        finite_number(f"mineral {m.name!r}: radius ×", m.radius_scale, minimum=0)
        finite_number(f"mineral {m.name!r}: spread ×", m.spread_scale, minimum=0)
    check_mineral_table(settings.minerals)


def check_mineral_table(minerals: Sequence[MineralSpec]) -> None:
    """Every material source yields values in [0, 1], so the table must cover it without gaps or overlaps."""
    from .weathering.minerals import Mineral, mineral_index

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
