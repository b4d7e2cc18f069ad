"""Image-stack material: a folder of slice images read into numpy on the main thread."""
from __future__ import annotations

import os
import re

import bpy
import numpy as np

from ..core.errors import WeatheringError


def natural_key(name: str):
    """Sort key comparing runs of digits as numbers and the rest case-blind, so slice_2 comes before slice_10
    (scanners and exporters rarely pad slice numbers)."""
    return [(0, int(part), part) if part.isdigit() else (1, part.casefold(), part)
            for part in re.split(r"(\d+)", name) if part]


def image_files(folder: str) -> list[str]:
    """Image files in `folder` in natural name order (the slice order: s1, s2, s10). Raises WeatheringError
    if there are none."""
    path = bpy.path.abspath(folder) if folder else ""
    if not path:
        raise WeatheringError("Image Stack needs an image folder: choose one under Material")
    if not os.path.isdir(path):
        raise WeatheringError(f"Image folder {folder!r} does not exist or is not a folder")
    extensions = {ext.lower() for ext in bpy.path.extensions_image}
    try:
        names = sorted((n for n in os.listdir(path)
                        if os.path.splitext(n)[1].lower() in extensions and os.path.isfile(os.path.join(path, n))),
                       key=natural_key)
    except OSError as e:
        raise WeatheringError(f"Cannot read image folder {folder!r}: {e.strerror}") from e
    if not names:
        raise WeatheringError(f"Image folder {folder!r} contains no images")
    return [os.path.join(path, n) for n in names]


def load_images(folder: str) -> list[np.ndarray]:
    """Every image in the folder as a float32 (H, W, 4) array with row 0 at the top of the picture, as image
    libraries and core.material.image_stack read it. Leaves no image datablocks behind."""
    arrays = []
    for filepath in image_files(folder):
        try:
            image = bpy.data.images.load(filepath, check_existing=False)
        except RuntimeError as e:
            raise WeatheringError(f"Cannot read image {os.path.basename(filepath)!r}: {e}") from e
        try:
            width, height = image.size
            channels = image.channels
            if width == 0 or height == 0 or channels == 0:
                raise WeatheringError(f"Cannot read image {os.path.basename(filepath)!r}: not a readable image")
            pixels = np.empty(width * height * channels, dtype=np.float32)
            image.pixels.foreach_get(pixels)
        finally:
            bpy.data.images.remove(image)
        # Blender's buffer runs from the bottom row up.
        pixels = pixels.reshape(height, width, channels)[::-1]
        if channels != 4:
            # Core expects grey or colour; pad to RGBA so every slice looks alike.
            rgba = np.ones((height, width, 4), dtype=np.float32)
            rgba[..., :min(channels, 3)] = pixels[..., :3]
            if channels == 1:
                rgba[..., 1] = rgba[..., 2] = pixels[..., 0]
            pixels = rgba
        arrays.append(pixels)
    return arrays
