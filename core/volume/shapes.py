"""Analytic test volumes built by CSG on voxels, as the paper built its bell (§4, Fig. 7a).

Used by the benchmarks, the tests of the paper's observations and the main job. Sizes scale with ``n`` so
the features keep the proportions the paper's experiments rely on at 230³ with a radius-6 SE: the wall and
the band are thick enough to survive the opening, the top handle is thin enough to vanish.
"""
from __future__ import annotations

import numpy as np


def bell(n: int = 230) -> np.ndarray:
    """An n³ bool bell: flared hollow body open at the bottom, a decorative band, a small handle on top.

    At n = 230: wall ≈ 18 voxels, band 16 voxels tall protruding 9, handle tube radius 4 (removed by an
    opening of radius 6, while body and band remain).
    """
    s = n / 230.0
    c = (n - 1) / 2.0
    i, j, k = np.ogrid[:n, :n, :n]
    x = (i - c).astype(np.float32)
    y = (j - c).astype(np.float32)
    z = k.astype(np.float32)
    rho = np.sqrt(x * x + y * y)

    bottom, top = 20 * s, 175 * s
    t = np.clip((top - z) / (top - bottom), 0.0, 1.0)  # 0 at the crown, 1 at the lip
    def profile(t):  # outer radius: shoulder, waist, flared lip
        return (48 + 22 * t + 32 * t**5) * s

    outer = profile(t)
    body = (rho <= outer) & (z >= bottom) & (z <= top)
    hollow = (rho <= outer - 18 * s) & (z < top - 18 * s)
    crown = (z > top) & (rho**2 + (2.4 * (z - top)) ** 2 <= (48 * s) ** 2)  # domed crown
    band_z = bottom + 0.3 * (top - bottom)
    band_r = profile(np.clip((top - band_z) / (top - bottom), 0.0, 1.0))
    band = (np.abs(z - band_z) <= 8 * s) & (rho <= band_r + 9 * s) & (rho >= band_r - 18 * s)

    # Handle: a vertical torus standing on the crown, tube radius 4 voxels at n = 230.
    hz = top + 20 * s + 12 * s
    ring = np.sqrt(x * x + (z - hz) ** 2)
    handle = ((ring - 14 * s) ** 2 + y * y <= (4 * s) ** 2) & (z >= top + 10 * s)

    return (body & ~hollow) | crown | band | handle
