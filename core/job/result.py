"""What a job gives back: the weathered mesh in world space with its attributes and statistics."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np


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
    wetness: Optional[np.ndarray] = None  # with settings.wetness: (V,) float32 in [0, 1]
