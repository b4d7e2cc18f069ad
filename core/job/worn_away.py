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
    """worn_away_message for the spheroidal and cavernous modes, in their terms: steps, durability, bubble radius.

    A step removes at most the surface layer (voxels with an air face-neighbour), so a voxel k layers in
    (k ≥ its distance to the air) outlasts k − 1 steps: fewer steps than the deepest voxel's depth always
    leave it, and at k× the resolution the stone is at most k times as many voxels thick.
    """
    steps, mode = int(settings.steps), settings.mode
    half = deepest + 0.5  # at most half the thickness, as in worn_away_message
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
