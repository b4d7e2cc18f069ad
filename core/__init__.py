"""Stone Weathering engine: the paper's morphology on voxel volumes. Pure numpy/scipy, never Blender.

The public surface is reachable from here without importing the engine up front (Blender's start-up
imports only what the panel needs): ``core.weather_mesh``, ``core.WeatherSettings`` ... load their module
on first use.
"""
from __future__ import annotations

import importlib

_PUBLIC = {
    "weather_mesh": ".job.run", "estimate": ".job.run", "WeatheredMesh": ".job.result", "Estimate": ".job.costs",
    "face_bounds": ".job.units",
    "WeatherSettings": ".settings", "MaterialSource": ".settings", "MineralSpec": ".settings",
    "DEFAULT_MINERALS": ".settings", "check_settings": ".settings", "settings_from_dict": ".settings",
    "WeatheringError": ".errors", "Cancelled": ".errors",
}
__all__ = sorted(_PUBLIC)


def __getattr__(name):
    if name in _PUBLIC:
        return getattr(importlib.import_module(_PUBLIC[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
