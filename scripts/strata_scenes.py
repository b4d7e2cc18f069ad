"""Issue 24's two scenes, measured in core (no Blender, no render): a bedded sandstone cliff and a limestone
block under runoff. Prints the figures docs/bedding_and_runoff.md quotes.

    .venv-bpy53/bin/python scripts/strata_scenes.py [--resolution 96]

Cliff: a 2 × 1 × 1.5 block of sandstone strata (beds 0.1 thick, normal z, a soft clay band in four) with two
vertical joint sets (normals x and y, 0.5 apart, 0.04 wide), weathered with the ball and with anisotropy 3
along the bedding. Groove depth along the bedding = the mean depth of the vertices on the vertical faces
(they recede horizontally, along the beds); across = the mean depth on the top face (it sinks across them).
The deepest decile of the side faces is given too (the soft beds).

Block: a 1 × 1 × 1.6 limestone block with a domed top (rain from above, so the water runs off the dome and
down the sides), weathered with runoff 0 and 1 and the wetness attribute: the mean depth and wetness of the
dome, the sides and the underside.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # Blender's --python puts no folder on sys.path
import bootstrap  # noqa: E402  (first: the checkout's root and scripts/ on sys.path)

ROOT = bootstrap.ROOT

import numpy as np  # noqa: E402
import trimesh  # noqa: E402

from core.job.run import weather_mesh  # noqa: E402
from core.settings import JointSet, MaterialSource, MineralSpec, WeatherSettings  # noqa: E402

SANDSTONE = (MineralSpec("quartz", 0.0, 0.35, 0.9, 0.3, (0.76, 0.62, 0.42)),
             MineralSpec("cemented sand", 0.35, 0.75, 1.0, 0.4, (0.7, 0.52, 0.33)),
             MineralSpec("clay band", 0.75, 1.0, 2.0, 0.5, (0.58, 0.38, 0.22)))
LIMESTONE = (MineralSpec("micrite", 0.0, 0.5, 0.8, 0.33, (0.8, 0.77, 0.68)),
             MineralSpec("shelly bed", 0.5, 0.85, 1.1, 0.4, (0.72, 0.68, 0.58)),
             MineralSpec("marl parting", 0.85, 1.0, 2.0, 0.5, (0.55, 0.52, 0.45)))


def cliff(resolution):
    mesh = trimesh.creation.box(extents=(2.0, 1.0, 1.5))
    joints = (JointSet((1, 0, 0), 0.5, 0.3, 0.04, 1), JointSet((0, 1, 0), 0.5, 0.3, 0.04, 2))
    base = WeatherSettings(resolution=resolution, radius=4.0, iterations=2, seed=3, smoothing=0.8,
                           minerals=SANDSTONE, material=MaterialSource("strata", scale=0.1, jitter=0.3,
                                                                       joints=joints, joint_value=0.95))
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    print(f"Bedded sandstone cliff, resolution {resolution}, radius 4 voxels, 2 iterations, strata + 2 joint sets")
    print(f"{'anisotropy':>10s} {'along (sides)':>14s} {'deepest 10 %':>13s} {'across (top)':>13s} {'ratio':>6s} "
          f"{'time':>6s}")
    for a in (1.0, 3.0):
        t = time.perf_counter()
        r = weather_mesh(v, f, dataclasses.replace(base, anisotropy=a))
        t = time.perf_counter() - t
        h = r.stats["voxel_size"]
        x, y, z = r.vertices.T
        side = ((np.abs(x) > 0.9) | (np.abs(y) > 0.4)) & (np.abs(z) < 0.6)
        top = (z > 0.65) & (np.abs(x) < 0.8) & (np.abs(y) < 0.35)
        along = r.depth[side] / h
        across = r.depth[top].mean() / h
        print(f"{a:10g} {along.mean():13.2f}v {np.percentile(along, 90):12.2f}v {across:12.2f}v "
              f"{along.mean() / max(across, 1e-9):6.2f} {t:5.1f}s")


def block(resolution):
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.2))
    dome = trimesh.creation.icosphere(4, 0.7)
    dome.vertices[:, 2] = 0.6 + 0.5 * np.maximum(dome.vertices[:, 2], -0.2) / 0.7
    dome.vertices[:, :2] = np.clip(dome.vertices[:, :2], -0.5, 0.5)
    mesh = trimesh.util.concatenate([box, trimesh.convex.convex_hull(dome)])
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    base = WeatherSettings(resolution=resolution, radius=4.0, iterations=3, seed=5, smoothing=0.8,
                           minerals=LIMESTONE, material=MaterialSource("noise", scale=0.15, octaves=4),
                           exposure_direction=(0.0, 0.0, 1.0), wetness=True)
    print(f"\nLimestone block under runoff, resolution {resolution}, radius 4 voxels, 3 iterations, rain from above")
    print(f"{'runoff':>6s} {'dome':>7s} {'sides':>7s} {'underside':>10s}   mean depth (voxels); wetness: "
          f"{'dome':>5s} {'sides':>6s} {'underside':>9s} {'time':>6s}")
    for runoff in (0.0, 1.0):
        t = time.perf_counter()
        r = weather_mesh(v, f, dataclasses.replace(base, runoff=runoff))
        t = time.perf_counter() - t
        h = r.stats["voxel_size"]
        x, y, z = r.vertices.T
        inner = (np.abs(x) < 0.4) & (np.abs(y) < 0.4)
        parts = {"dome": inner & (z > 0.62), "sides": ((np.abs(x) > 0.45) | (np.abs(y) > 0.45)) & (np.abs(z) < 0.5),
                 "underside": inner & (z < -0.58)}
        d = {k: r.depth[m].mean() / h for k, m in parts.items()}
        w = {k: r.wetness[m].mean() for k, m in parts.items()}
        print(f"{runoff:6g} {d['dome']:6.2f}v {d['sides']:6.2f}v {d['underside']:9.2f}v   {'':22s}"
              f"{w['dome']:5.2f} {w['sides']:6.2f} {w['underside']:9.2f} {t:5.1f}s")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", type=int, default=96)
    args = ap.parse_args()
    cliff(args.resolution)
    block(args.resolution)


if __name__ == "__main__":
    main()
