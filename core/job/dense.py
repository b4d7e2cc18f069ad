"""The dense job: voxelise the whole grid, weather it, mesh it back with its attributes (and, with the
aging sequence, every step)."""
from __future__ import annotations

import dataclasses
import math
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Optional

import numpy as np

from ..errors import WeatheringError
from ..settings import ACCESSIBILITY_VOXELS, ProgressFn, WeatherSettings, bedding_normal
from ..weathering.directing import directing_intensity
from .result import WeatheredMesh
from .units import core_minerals, correlation_voxels
from .worn_away import worn_away_message

#: The band job's first distance to the air is exact this far at least (voxels²): the largest the band's
#: uint8 passes hold, reach 11, past the depth of most hollows a pass at radius ≤ 10 leaves.
NARROW_LIMIT = 127


def weather_dense(vertices, triangles, settings: WeatherSettings, progress: Optional[ProgressFn] = None, *,
                  bounds, voxel_size: float, point_mask: Optional[np.ndarray] = None,
                  engine: Optional[str] = None) -> WeatheredMesh:
    """``weather_mesh`` on the whole grid at once: the world-space mesh (`vertices` float64, `triangles`)
    within `bounds` (``units.face_bounds``) at `voxel_size`, the settings checked; `point_mask` the checked
    per-vertex mask (``directing.check_point_mask``) or None. engine: 'dense', 'band' or None (automatic,
    ``plan.weathering_engine``): the band engine weathers on the bricks near the air and measures the
    distance to the air there only (``band.band_distance``, exact as far as the depth attribute reads it),
    the same result; ``stats['engine']`` says which ran."""
    from ..material.field import MaterialField
    from ..volume import meshing, sdf_bricks, voxelise
    from ..weathering.band import weather_band
    from ..weathering.opening import drop_fragments, weather
    from .plan import weathering_engine

    report = progress or (lambda fraction, message: None)
    timings = {}
    clock = [time.perf_counter()]

    def step(name, fraction):
        now = time.perf_counter()
        timings[name] = now - clock[0]
        clock[0] = now
        report(fraction, name)

    v, t = vertices, triangles
    lower, upper = bounds
    h = voxel_size
    report(0.0, "voxelising")
    # No padding beyond the voxeliser's own: the morphology counts the array border as background and
    # the weathering never grows the stone, so extra background would only cost work.
    occupancy, grid, signed_distance = voxelise.solid(v, t, voxel_size=h)
    step("voxelise", 0.15)
    engine = weathering_engine(grid.shape, settings, directed=point_mask is not None, engine=engine)

    minerals = core_minerals(settings)
    iterations = int(settings.iterations)
    morphological = settings.mode == "morphological"
    weathers = settings.radius > 0 and iterations > 0 if morphological else int(settings.steps) > 0
    # The sub-voxel distance is only needed for meshing: it is computed beside the weathering.
    with ThreadPoolExecutor(max_workers=1) as pool:
        sdf = pool.submit(signed_distance, False, grid.voxel_count >= sdf_bricks.ON_BRICKS_FROM)
        measured, distance, depth_options = first_distance(occupancy, settings, engine)
        # An image stack spans the object's bounds, as the paper stacks its slices.
        material_field = MaterialField(grid, settings.material, seed=int(settings.seed), image_box=(lower, upper))
        kept = {}
        band_stats = {}
        intensity = directing_intensity(occupancy, distance, grid, v, t, point_mask, settings) if weathers else None
        if weathers and not morphological:
            shape = _tafoni(occupancy, distance, grid, material_field, intensity, settings, report)
        elif weathers:
            done = [0]

            def on_iteration(k):
                done[0] = k
                report(0.15 + 0.6 * k / iterations, f"weathering {min(k + 1, iterations)}/{iterations}")

            # The band's material is the slow part of an iteration: its slabs move the bar on big grids.
            material_field.on_slab = lambda f: report(0.15 + 0.6 * (done[0] + 0.5 * f) / iterations,
                                                      f"weathering {done[0] + 1}/{iterations}: material")

            redirect = None
            if float(settings.runoff) > 0:
                # The water runs on the surface each pass leaves: grooves it deepened gather more of it
                # (rills), so every pass reads its own intensity.
                def redirect(stone, d2):
                    return directing_intensity(stone, d2, grid, v, t, point_mask, settings)

            engine_options = {"stats": band_stats} if engine == "band" else {"redirect": redirect}
            shape = (weather_band if engine == "band" else weather)(
                occupancy, material_field, minerals, float(settings.radius), seed=int(settings.seed),
                iterations=iterations, correlation_length=correlation_voxels(settings, h),
                lattice_origin=grid.lattice_origin, on_iteration=on_iteration, distance=measured,
                intensity=intensity, anisotropy=float(settings.anisotropy), bedding=bedding_normal(settings),
                each_step=(lambda k, stone: kept.__setitem__(k, np.packbits(stone)) if k < iterations else None)
                if settings.keep_steps else None, **engine_options)
        else:
            shape = occupancy
        del intensity, measured
        sdf = sdf.result()
    step("weather", 0.75)
    if not shape.any():
        raise WeatheringError(worn_away_message(settings, sdf, distance))

    def finish(shape, fraction, drop=False):
        # Each step is meshed on its own, so its surface is exactly what a run with that many iterations makes.
        # drop: the shape's fallen fragments are still to drop (the last step's, beside its mesh).
        start = 0.75 + 0.25 * fraction[0]
        span = 0.25 * (fraction[1] - fraction[0])
        if drop:
            shape, mesh = drop_and_mesh(shape, occupancy, grid, sdf, settings)
            if mesh is None:  # every piece fell
                raise WeatheringError(worn_away_message(settings, sdf, distance))
            verts, faces, normals = mesh
        else:
            verts, faces, normals = meshing.mesh_volume(shape, grid, original_sdf=sdf, original_inside=occupancy,
                                                        smoothing=float(settings.smoothing), normals=True)
        step("mesh", start + 0.6 * span)
        index, depth = meshing.surface_attributes(verts, grid, material_field, minerals, sdf, normals=normals,
                                                  distance=distance, **depth_options)
        colours = meshing.mineral_colours(index, [m.colour for m in settings.minerals])
        reach = None
        if settings.accessibility:
            from ..weathering.exposure import accessibility, accessibility_at

            reach = accessibility_at(verts, accessibility(shape, max_radius=ACCESSIBILITY_VOXELS), grid)
        wet = None
        if settings.wetness:
            from ..weathering.exposure import values_at
            from ..weathering.runoff import surface_flow, surface_voxels, wetness

            # the water runs on the weathered surface, whose grooves and ledges it follows; its dry voxels
            # count as 0, not as no value
            wet = values_at(verts, wetness(surface_flow(shape, rain_direction=settings.exposure_direction)), grid,
                            name="wetness", defined=surface_voxels(shape)).astype(np.float32)
        step("attributes", start + span)
        stats = {
            "grid_shape": grid.shape,
            "voxel_size": h,
            "voxels_before": int(occupancy.sum()),
            "voxels_after": int(shape.sum()),
            "timings": dict(timings),
            "engine": engine,
        }
        if band_stats:  # the grid's bricks and those each pass worked on
            stats["band"] = {"bricks": band_stats["bricks"], "active": list(band_stats["active"])}
        return WeatheredMesh(verts, faces, index, colours, depth, tuple(m.name for m in settings.minerals), stats,
                             accessibility=reach, wetness=wet)

    earlier = []
    if settings.keep_steps and iterations > 1:
        for k in range(1, iterations):
            if not weathers:
                break
            # Every step is a superset of the last, which is not empty: none of them is.
            stone = np.unpackbits(kept.pop(k), count=occupancy.size).reshape(occupancy.shape).view(bool)
            stone = drop_fragments(stone, occupancy, float(settings.drop_fragments), copy=False)
            earlier.append(finish(stone, ((k - 1) / iterations, k / iterations)))
    result = finish(shape, ((iterations - 1) / iterations if earlier else 0.0, 1.0), drop=weathers)
    if settings.keep_steps and iterations > 1 and not weathers:
        earlier = [result] * (iterations - 1)  # nothing erodes: every step is the remeshed original
    result.steps = tuple(earlier)
    return result


def drop_and_mesh(shape, original, grid, original_sdf, settings: WeatherSettings):
    """(what ``drop_fragments`` keeps of `shape`, its mesh (vertices, faces, normals)); the mesh None when
    nothing is kept (the caller tells the stone it wore away).

    A big volume (``meshing.mesh_chunks``) is meshed while its fragments are found, on the other core: the
    labelling mostly runs on one, and usually nothing falls, so the mesh is then already made; where pieces
    do fall, only the chunks within reach of them are meshed again. The same voxels and mesh as dropping
    first and meshing after."""
    from ..volume import meshing
    from ..weathering.opening import drop_fragments

    fraction = float(settings.drop_fragments)
    smoothing = float(settings.smoothing)
    draft = None
    if fraction > 0 and shape.size >= meshing.CHUNKED_FROM:
        with ThreadPoolExecutor(max_workers=1) as side:
            fallen = side.submit(drop_fragments, shape, original, fraction, copy=False)
            draft = meshing.mesh_chunks(shape, grid, original_sdf=original_sdf, smoothing=smoothing,
                                        original_inside=original)
            kept = fallen.result()  # never written into `shape`, which the mesh read meanwhile
        if draft is not None and kept is not shape and kept.any():
            draft = draft.again(kept)
    else:
        kept = drop_fragments(shape, original, fraction, copy=False)
    if not kept.any():
        return kept, None
    mesh = None if draft is None else draft.mesh()
    if mesh is None:
        mesh = meshing.mesh_volume(kept, grid, original_sdf=original_sdf, original_inside=original,
                                   smoothing=smoothing, normals=True)
    return kept, mesh


def first_distance(occupancy, settings: WeatherSettings, engine: str):
    """(what the first pass reads, the distance volume, the depth attribute's options) of a voxelised box:
    one distance transform serves the weathering's first erosion and the depth of deep hollows.

    The dense engine's is the whole transform. The band engine's passes read the distance to their own
    reach, and the depth attribute's deep hollows are usually far shallower than its limit: one narrow
    transform on the bricks near the air serves both (``band.measure_distance``, whose bricks and stack the
    first pass reads instead of classifying the box again), and the wide one is measured only if a depth
    reads a voxel the narrow one clipped: the same depths either way. The narrow one also reaches
    (r + ½)² - 1: a stone worn away whole is told from its largest value (``worn_away_message``), and a clipped
    one, limit + 1, is then as deep as the radius, so the message is the one the whole transform gives."""
    from ..volume.morphology import squared_distance_to_background
    from ..weathering.band import band_distance, measure_distance, pass_limit
    from .plan import depth_limit

    if engine != "band":
        distance = squared_distance_to_background(occupancy)
        return distance, distance, {}
    wide_limit = depth_limit(settings)
    radius = float(settings.radius)
    worn = int(math.ceil((radius + 0.5) ** 2)) - 1
    narrow = max(pass_limit(core_minerals(settings), radius), min(wide_limit, NARROW_LIMIT), worn)
    measured = measure_distance(occupancy, narrow)
    if narrow >= wide_limit:
        return measured, measured.volume, {}
    wide = []

    def wider():
        if not wide:
            wide.append(band_distance(occupancy, wide_limit))
        return wide[0]

    return measured, measured.volume, {"distance_limit": narrow, "wider_distance": wider}


def _tafoni(occupancy, distance, grid, material_field, intensity, settings: WeatherSettings, report):
    """Spheroidal or cavernous weathering of the voxelised stone, its durability from the mineral table."""
    from ..weathering.tafoni import durability_from_minerals, tafoni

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
