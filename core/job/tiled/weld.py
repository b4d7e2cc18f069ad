"""The weld: one mesh from the tiles' marching-cubes pieces.

The pieces are welded on the shared lattice: a vertex lies on one lattice edge, named by its lower corner and
axis, and both tiles sharing an edge give it from the same two field values.
"""
from __future__ import annotations

import numpy as np


def weld(results):
    """One mesh from the tiles' pieces: vertices by lattice edge (the first tile's copy), faces re-indexed.

    The pieces are consumed: each kind of array is dropped from the results once it is joined, so the tiles'
    copies and the joined ones are not all held at once (a concatenation holds every kind twice; at 4096
    across the pieces are 5 GB)."""
    parts = [r for r in results if r.faces is not None and len(r.faces)]
    if not parts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros(0, np.int32), np.zeros(0, np.float32)
    # here, not at the top: registering the extension imports the job modules, and meshing needs scipy, which
    # a Blender without the wheels cannot import (scripts/weather_file.py then says so in one line)
    from ...volume.meshing import weld_on_edges

    counts = [len(r.keys) for r in parts]
    first, faces = weld_on_edges(_take(parts, "keys"), [r.faces for r in parts], counts)
    for r in parts:
        r.faces = None
    verts = _take(parts, "vertices")[first]
    mineral = _take(parts, "mineral")[first]
    depth = _take(parts, "depth")[first]
    return verts, faces, mineral.astype(np.int32), depth.astype(np.float32)


def _take(parts, name: str) -> np.ndarray:
    """The pieces' arrays of one kind joined, each piece's dropped as it is copied."""
    out = np.empty((sum(len(getattr(r, name)) for r in parts),) + getattr(parts[0], name).shape[1:],
                   getattr(parts[0], name).dtype)
    at = 0
    for r in parts:
        a = getattr(r, name)
        out[at:at + len(a)] = a
        at += len(a)
        setattr(r, name, None)
    return out
