"""Cost of carrying a source's surface data onto its weathered result (issue 12), against the job itself.

    .venv-bpy53/bin/python benchmarks/bench_transfer.py [--resolution 256] [--repeat 3] [--blender]
        [--sources cube,column,sculpt]

For each source, in one run: ``core.weather_mesh`` at the resolution with the operator's defaults
(radius 4, one iteration, grains), then everything ``core.surface`` does for the result, as the operator
calls it: the index over the source (``SurfaceIndex``), the nearest-point query (``map_surface``: the
vertices), the UV islands and corner UVs of one UV map, one point attribute (a colour) and the faces'
material indices (each face's own triangle, the one nearest its centre among its corners', is decided where
the UVs or the materials need it). The ratio transfer / job is the
figure the issue asks to stay at or under 0.20. Sources:

1. ``cube``: Blender's default cube (12 triangles, the cross UV layout), the issue's own example;
2. ``column``: a game asset's low-poly column, 64 sides (long slivers), UV-mapped round the shaft with one
   seam and a planar island per cap;
3. ``sculpt``: a dense sphere of 81,920 triangles (a sculpt's density: its triangles are about two voxels
   across at 256), UV-mapped by longitude and latitude with a seam.

With ``--blender`` (the bpy module's Python) it also times ``bpy.ops.object.weather_stone`` on Blender's
default cube, against the part of it spent in ``operators.transfer.carry_over``: the ratio an artist sees.

It also checks the operator's query against the tree's exact search (``exact=True, method="tree"``) on the
same points: how many vertices get the same distance, and the largest error. A source of few wide triangles
(the cube) is answered by cells, exact for every vertex; the others by the tree's quick query (the
triangles of the 2 nearest samples), never more than the index's ``cover`` off. "index" is
``SurfaceIndex.for_voxels`` (the triangles' projection tables; the samples and their tree are built by the
first query that needs them, so they count in "query").
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from core.settings import WeatherSettings
from core.job.run import weather_mesh  # noqa: E402
from core.surface.nearest import SurfaceIndex  # noqa: E402
from core.surface.surface_map import map_surface  # noqa: E402
from core.surface.uv import uv_islands  # noqa: E402



def column(sections: int = 64):
    """A cylinder 2 tall, radius 0.4: vertices, triangles and UVs per triangle corner."""
    import trimesh

    m = trimesh.creation.cylinder(radius=0.4, height=2.0, sections=sections)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    p = v[f]  # (T, 3, 3)
    normal = np.asarray(m.face_normals)
    uv = np.empty(p.shape[:2] + (2,))
    side = np.abs(normal[:, 2]) < 0.5
    u = (np.arctan2(p[..., 1], p[..., 0]) / (2 * np.pi)) % 1.0
    # A side triangle across the seam gets u past 1 on its far corners, so it does not span the texture.
    wrap = side[:, None] & (u < 0.25) & (u.max(axis=1, keepdims=True) > 0.75)
    uv[..., 0] = np.where(wrap, u + 1.0, u) * 0.75
    uv[..., 1] = (p[..., 2] + 1.0) / 2.0
    caps = ~side
    top = caps & (normal[:, 2] > 0)
    uv[caps, :, 0] = 0.875 + p[caps, :, 0] / 0.4 * 0.1
    uv[caps, :, 1] = np.where(top[caps, None], 0.75, 0.25) + p[caps, :, 1] / 0.4 * 0.1
    return v, f, uv


def cube():
    """Blender's default cube: 2 units, 12 triangles, six UV squares in a cross (one island, seams on seven
    of its twelve edges)."""
    import trimesh

    m = trimesh.creation.box(extents=(2, 2, 2))
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    layout = {(0, 0, 1): ((0.375, 0.5), 0, 1), (0, 0, -1): ((0.375, 0.0), 0, 1), (0, -1, 0): ((0.375, 0.25), 0, 2),
              (0, 1, 0): ((0.375, 0.75), 0, 2), (1, 0, 0): ((0.625, 0.5), 1, 2), (-1, 0, 0): ((0.125, 0.5), 1, 2)}
    uv = np.empty((len(f), 3, 2))
    for i, (tri, n) in enumerate(zip(f, m.face_normals)):
        origin, ax_u, ax_v = layout[tuple(np.round(n).astype(int))]
        uv[i, :, 0] = origin[0] + (v[tri, ax_u] + 1) / 8
        uv[i, :, 1] = origin[1] + (v[tri, ax_v] + 1) / 8
    return v, f, uv


def sculpt():
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=6, radius=1.0)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    p = v[f]
    u = (np.arctan2(p[..., 1], p[..., 0]) / (2 * np.pi)) % 1.0
    wrap = (u < 0.25) & (u.max(axis=1, keepdims=True) > 0.75)
    uv = np.stack([np.where(wrap, u + 1.0, u), np.arccos(np.clip(p[..., 2], -1, 1)) / np.pi], axis=-1)
    return v, f, uv


def carry(v, f, uv, result, colours, materials, spacing):
    """Everything the operator computes for one result, timed per step."""
    times = {}
    t = time.perf_counter()
    h = result.stats["voxel_size"]
    index = SurfaceIndex(v, f, spacing=spacing * h) if spacing else SurfaceIndex.for_voxels(v, f, h)
    times["index"] = time.perf_counter() - t
    faces = np.asarray(result.faces)
    t = time.perf_counter()
    m = map_surface(index, result.vertices, faces.ravel(), np.repeat(np.arange(len(faces)), faces.shape[1]),
                    len(faces))
    times["query"] = time.perf_counter() - t
    t = time.perf_counter()
    islands = uv_islands(f, uv)
    corner, straddling = m.corner_uvs(uv, islands)
    times["uv"] = time.perf_counter() - t
    t = time.perf_counter()
    m.point_values(colours)
    m.face_values(materials)
    times["attributes"] = time.perf_counter() - t
    return times, m, index, straddling


def operator_ratio(resolution: int, repeat: int) -> float:
    """The operator as an artist runs it on Blender's default cube (UV map, one material), synchronously:
    the whole call against the part spent carrying the cube's surface over (operators.transfer)."""
    import bpy

    from scripts import blender_setup

    ext = blender_setup.extension_module()
    transfer = ext.operators.transfer
    best = None
    for _ in range(repeat):
        bpy.ops.wm.read_homefile(app_template="")
        blender_setup.enable_extension()
        spent = [0.0]
        original = transfer.carry_over

        def timed(*args, **kwargs):
            t = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                spent[0] += time.perf_counter() - t

        transfer.carry_over = timed
        try:
            t = time.perf_counter()
            bpy.ops.object.weather_stone(resolution=resolution)
            total = time.perf_counter() - t
        finally:
            transfer.carry_over = original
        if best is None or total < best[0]:
            best = (total, spent[0], len(bpy.context.active_object.data.vertices))
    total, spent, vertices = best
    print(f"\n[operator] bpy.ops.object.weather_stone(resolution={resolution}) on the default cube: {total:.3f} s, "
          f"of which carrying its UV map and material over {spent:.3f} s ({vertices} vertices)")
    print(f"    ratio transfer / the rest of the operator: {spent / (total - spent):.3f} (target <= 0.20)")
    return spent / (total - spent)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", type=int, default=256)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--blender", action="store_true",
                        help="also time bpy.ops.object.weather_stone on the default cube (needs the bpy module)")
    parser.add_argument("--sources", default="cube,column,sculpt",
                        help="which sources, comma-separated (default: all three)")
    parser.add_argument("--spacing", type=float, default=None,
                        help="sample spacing in voxels (default: the operator's, SurfaceIndex.for_voxels)")
    args = parser.parse_args()
    print(f"load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"numpy {np.__version__}, cpus {os.cpu_count()}; best of {args.repeat} wall-clock runs")
    rng = np.random.default_rng(0)
    summary = []
    builders = {"cube": cube, "column": column, "sculpt": sculpt}
    for name in args.sources.split(","):
        build = builders[name]
        v, f, uv = build()
        colours = rng.random((len(v), 4))
        materials = (v[f].mean(axis=1)[:, 2] > 0).astype(np.int32)
        settings = WeatherSettings(resolution=args.resolution)
        job = np.inf
        for _ in range(args.repeat):
            t = time.perf_counter()
            result = weather_mesh(v, f, settings)
            job = min(job, time.perf_counter() - t)
        best = None
        for _ in range(args.repeat):
            times, m, index, straddling = carry(v, f, uv, result, colours, materials, args.spacing)
            if best is None or sum(times.values()) < sum(best.values()):
                best = times
        total = sum(best.values())
        # The reference: the tree's exact search (``exact=True``), another algorithm than the cells.
        exact = index.nearest(result.vertices, exact=True, method="tree")
        error = m.vertex.distance - exact.distance
        h = result.stats["voxel_size"]
        print(f"\n[{name}] {len(f)} source triangles, {len(index.samples)} samples (spacing "
              f"{index.spacing / h:.3g} voxels; cover {index.cover / h:.3g} voxels)")
        print(f"    job (weather_mesh, resolution {args.resolution}): {job:.3f} s, grid "
              f"{'×'.join(map(str, result.stats['grid_shape']))}, result {len(result.vertices)} vertices, "
              f"{len(result.faces)} faces")
        print("    transfer: " + ", ".join(f"{k} {s:.3f} s" for k, s in best.items()) + f"; total {total:.3f} s")
        print(f"    ratio transfer / job: {total / job:.3f} (target <= 0.20)")
        print(f"    faces straddling a UV seam: {straddling}")
        print(f"    nearest points against the exact search: same distance for {np.mean(np.abs(error) <= 1e-9):.4%}"
              f" of the vertices, largest error {error.max():.3g} ({error.max() / result.stats['voxel_size']:.3g}"
              f" voxel; the bound is the cover, {index.cover / result.stats['voxel_size']:.3g} voxel)")
        summary.append((name, total / job))
    if args.blender:
        summary.append(("operator", operator_ratio(args.resolution, args.repeat)))
    print(f"\nload average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print("\nSummary")
    for name, ratio in summary:
        print(f"  {name:8s} transfer / job {ratio:.3f}  {'PASS' if ratio <= 0.20 else 'MISS'} (<= 0.20)")


if __name__ == "__main__":
    main()
