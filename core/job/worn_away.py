"""The refusal of a job that weathering wore away whole: why, and what to change, dense or in tiles alike."""
from __future__ import annotations

import numpy as np

from ..settings import MAX_RESOLUTION, WeatherSettings


def worn_away_message(settings: WeatherSettings, sdf, distance) -> str:
    """Why weathering removed everything, and what to change, from the original stone's signed distance
    (voxels, negative inside) and squared distance to the air (voxels²): their extremes are what counts.

    An opening removes every part thinner than its ball. When the whole stone is that thin, fewer
    iterations cannot help, and for a stone under a voxel thick no radius that erodes at all can: the
    resolution is the limit, and the message says by how much it must at least grow.
    """
    from ..volume.voxelise import SDF_BAND

    deepest = float(-sdf.min())  # depth of the deepest voxel centre, exact within the band
    if deepest >= SDF_BAND - 0.5:
        deepest = float(np.sqrt(distance.max())) - 0.5
    radius = float(settings.radius)
    if deepest >= radius:
        return ("weathering removed the whole object; lower the radius or the iterations, "
                "or raise the resolution")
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
