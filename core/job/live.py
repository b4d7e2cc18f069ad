"""What a live result is made from, as one fingerprint: its source's arrays and the settings but the resolution.

A live result (operators.live) stores the fingerprint of the inputs its mesh was made from. Undo, reopening a
file and a render compare it with the fingerprint of the inputs as they are now: equal means the mesh shown
is the one those inputs give (at the resolution recorded beside it), so nothing is run again and no older
job may replace it. The resolution and the voxel size it gives are left out, so a preview and a full run
of the same inputs share a fingerprint and differ only by the recorded resolution.
"""
from __future__ import annotations

import dataclasses
import hashlib

import numpy as np

from ..settings import WeatherSettings

# Settings that say how finely a job runs, not what it weathers.
RESOLUTION_FIELDS = ("resolution", "voxel_size", "tile_size")


def _array_bytes(values) -> bytes:
    if values is None:
        return b"none"
    array = np.ascontiguousarray(values)
    return f"{array.dtype.str}{array.shape}".encode() + array.tobytes()


def inputs_key(inputs, settings: WeatherSettings) -> str:
    """The fingerprint (hex) of a job's inputs (each with ``vertices``, ``triangles``, ``matrix`` and
    optionally ``point_mask``) and its settings, whatever resolution it runs at."""
    digest = hashlib.blake2b(digest_size=16)
    fields = {f.name: getattr(settings, f.name) for f in dataclasses.fields(settings)
              if f.name not in RESOLUTION_FIELDS}
    material = fields.get("material")
    if material is not None and getattr(material, "images", None) is not None:
        # An image stack's slices are arrays: hashed by their bytes, the rest of the material by value.
        digest.update(b"".join(_array_bytes(image) for image in material.images))
        fields["material"] = dataclasses.replace(material, images=None)
    digest.update(repr(fields).encode())
    for item in inputs:
        for values in (item.vertices, item.triangles, getattr(item, "matrix", None),
                       getattr(item, "point_mask", None)):
            digest.update(_array_bytes(values))
    return digest.hexdigest()
