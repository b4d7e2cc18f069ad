"""A job's units: the mesh's world bounds, the voxel size they give, and the artist's settings in voxels.

Everything in the settings is in world units except where a name says voxels. Minerals are given *relative*
to the averaged radius (``radius_scale`` 1.0 = the average SE), the way the paper describes its experiments
("the averaged size of the used SE is the same as in the opening"), so a preset keeps its character when
the artist turns the overall radius up or down: ``core_minerals`` turns them into the engine's voxels.
"""
from __future__ import annotations

import numpy as np

from ..errors import WeatheringError
from ..settings import WeatherSettings


def face_bounds(vertices, triangles) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) world bounds of the vertices the faces use (`triangles`: their corner indices, in
    any shape).

    Loose vertices (construction points, strays left by modelling, importers' extras) are never voxelised,
    so they must not size the grid either: one far away would make every voxel too coarse.
    """
    from ..volume.voxelise import check_indexed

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
    """The voxel edge (world units): the settings' own, or the bounds' longest side over the resolution."""
    if settings.voxel_size is not None:
        return float(settings.voxel_size)
    extent = float(np.max(np.asarray(upper, float) - np.asarray(lower, float)))
    if not np.isfinite(extent):
        raise WeatheringError("the mesh is too large: its size is not a finite number; scale it down")
    if extent <= 0:
        raise WeatheringError("the mesh has no size: its bounding box is a point")
    return extent / int(settings.resolution)


def core_minerals(settings: WeatherSettings):
    """The artist's relative mineral table as the engine's transfer functions, in voxels."""
    from ..weathering.minerals import Mineral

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
