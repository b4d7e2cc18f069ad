"""Speed of the mesh <-> volume bridge (issue 3): prints seconds and the ratio to the 2 s budgets.

    .venv-bpy50/bin/python benchmarks/bench_mesh.py [--repeat N]

1. voxelise a 100k-triangle mesh (a bumpy UV sphere filling the grid) at 256 voxels across;
2. mesh a 256^3 weathered result: a cube whose surface receded by 0 to 8 voxels in smooth blobs, so most
   of it goes through the smoothed, blended path and the rest stays on the original.
Also prints the round-trip accuracy of the sphere from the issue, for reference.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
import tracemalloc

import numpy as np
from scipy import ndimage

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from core.volume.meshing import mesh_volume  # noqa: E402
from core.volume.voxelise import voxelise  # noqa: E402

BUDGET = 2.0


def bumpy_sphere():
    """A closed UV sphere of 101,120 triangles with a radial ripple of 8%."""
    import trimesh

    m = trimesh.creation.uv_sphere(radius=1.0, count=[159, 160])
    v = m.vertices
    r = 1 + 0.08 * np.sin(5 * v[:, 0]) * np.cos(4 * v[:, 1]) * np.sin(3 * v[:, 2] + 1)
    return v * r[:, None], m.faces


def cube(half=1.0):
    v = np.array([[x, y, z] for x in (-half, half) for y in (-half, half) for z in (-half, half)], float)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return v, f


def timed(fn, repeat):
    """Best wall-clock seconds of `repeat` runs, with that run's CPU seconds (all threads of this process):
    on a shared machine the CPU figure shows what the code costs when other jobs steal the cores."""
    best, cpu = np.inf, np.inf
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        wall = time.perf_counter() - t
        if wall < best:
            best, cpu = wall, time.process_time() - c
    return (best, cpu), out


def figure(sec):
    wall, cpu = sec
    return f"{wall:.3f} s wall, {cpu:.3f} s CPU ({wall / BUDGET:.2f} x the {BUDGET:g} s budget)"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3, help="best of N runs")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")

    v, f = bumpy_sphere()
    sec, vox = timed(lambda: voxelise(v, f, resolution=256), args.repeat)
    print(f"voxelise {len(f):,} triangles at 256 across -> grid {vox.grid.shape}: {figure(sec)}")

    cv, cf = cube()
    vox = vox_cube = voxelise(cv, cf, resolution=248, padding=1)  # 248 + 2 * (1 + 3) + 1 = 257 a side
    rng = np.random.default_rng(0)
    noise = ndimage.gaussian_filter(rng.standard_normal(vox.grid.shape).astype(np.float32), 4.0)
    recession = np.clip(noise / noise.std() * 3.0, 0.0, 8.0)  # voxels; 0 over about half the surface
    depth = ndimage.distance_transform_edt(vox.occupancy)  # Voxels.sdf is clamped to a few voxels
    weathered = vox.occupancy & (depth > recession + 0.5)
    removed = int(vox.occupancy.sum() - weathered.sum())
    sec, (mv, mf) = timed(lambda: mesh_volume(weathered, vox.grid, original_sdf=vox.sdf), args.repeat)
    print(f"mesh weathered {vox.grid.shape} ({removed:,} voxels removed) -> {len(mf):,} faces: {figure(sec)}")
    sec, (mv, mf) = timed(lambda: mesh_volume(vox.occupancy, vox.grid, original_sdf=vox.sdf), args.repeat)
    print(f"mesh unweathered {vox.grid.shape} -> {len(mf):,} faces: {figure(sec)}")
    sec, (mv, mf) = timed(lambda: mesh_volume(weathered, vox.grid, smoothing=1.0), args.repeat)
    print(f"mesh weathered without original_sdf -> {len(mf):,} faces: {figure(sec)}")

    # memory: the weathering engine's budget is 24 bytes per voxel; these steps should stay well below it
    tracemalloc.start()
    vox = voxelise(v, f, resolution=256)
    peak_vox = tracemalloc.get_traced_memory()[1] / vox.grid.voxel_count
    tracemalloc.reset_peak()
    base = tracemalloc.get_traced_memory()[0]
    mesh_volume(weathered, vox_cube.grid, original_sdf=vox_cube.sdf)
    peak_mesh = (tracemalloc.get_traced_memory()[1] - base) / vox_cube.grid.voxel_count
    tracemalloc.stop()
    print(f"peak memory: voxelise {peak_vox:.1f} bytes/voxel (result {vox.occupancy.itemsize + vox.sdf.itemsize} "
          f"bytes/voxel), mesh {peak_mesh:.1f} bytes/voxel beyond its inputs")

    # the accuracy figure, for the record (the test asserts it)
    sv, sf = icosphere(5, 1.5)
    vox = voxelise(sv, sf, resolution=100)
    for label, kw in (("sub-voxel sdf", dict(original_sdf=vox.sdf)), ("bool, smoothing 1", {}),
                      ("bool, raw voxels", dict(smoothing=0.0))):
        mv, mf = mesh_volume(vox.occupancy, vox.grid, **kw)
        rms, ang = sphere_errors(mv, mf, 1.5, vox.grid.voxel_size)
        print(f"sphere r=1.5 at 100 across, {label}: radius RMS {rms:.3f} voxel, mean normal error {ang:.2f} deg")


def icosphere(subdivisions, radius):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return m.vertices, m.faces


def sphere_errors(v, f, radius, h):
    tri = v[f]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    vn = np.zeros_like(v)
    for c in range(3):
        np.add.at(vn, f[:, c], fn)
    vn /= np.linalg.norm(vn, axis=1, keepdims=True)
    r = np.linalg.norm(v, axis=1)
    rms = np.sqrt(np.mean((r - radius) ** 2)) / h
    ang = np.degrees(np.arccos(np.clip(np.sum(vn * v / r[:, None], axis=1), -1, 1))).mean()
    return rms, ang


if __name__ == "__main__":
    main()
