"""The weld: one mesh from the tiles' marching-cubes pieces.

The pieces are welded on the shared lattice: a vertex lies on one lattice edge, named by its lower corner and
axis, and both tiles sharing an edge give it from the same two field values.
"""
from __future__ import annotations

import numpy as np


def weld(results):
    """One mesh from the tiles' pieces: vertices by lattice edge (the first tile's copy), faces re-indexed."""
    parts = [r for r in results if r.faces is not None and len(r.faces)]
    if not parts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros(0, np.int32), np.zeros(0, np.float32)
    # here, not at the top: registering the extension imports the job modules, and meshing needs scipy, which
    # a Blender without the wheels cannot import (scripts/weather_file.py then says so in one line)
    from ...volume.meshing import weld_on_edges

    first, faces = weld_on_edges(np.concatenate([r.keys for r in parts]), [r.faces for r in parts],
                                 [len(r.keys) for r in parts])
    verts = np.concatenate([r.vertices for r in parts])[first]
    mineral = np.concatenate([r.mineral for r in parts])[first]
    depth = np.concatenate([r.depth for r in parts])[first]
    return verts, faces, mineral.astype(np.int32), depth.astype(np.float32)
