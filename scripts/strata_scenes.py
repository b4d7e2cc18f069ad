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

The main job's scene ``strata`` (``run``, through the operator, rendered with Cycles) builds on these: the cliff
with the bedded sandstone cliff preset (with the ball beside it), and a limestone block with a face leaning
65° under rain running down it (``LEANING_FACE``), weathered with and without runoff. Its figures come from
the results' meshes and depth attribute with ``bedding_figures`` and ``rill_figures`` (numpy only):
groove depth along the bedding (the side faces) and across it (the top); and, on the leaning face, the depth
map a voxel a cell, how much more it changes across the fall line than along it, and the depth of the
rills (the deepest quarter of the positions across the face) against the faces between them (the
shallowest quarter).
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

from core.job.run import weather_mesh  # noqa: E402
from core.settings import JointSet, MaterialSource, MineralSpec, WeatherSettings  # noqa: E402

SANDSTONE = (MineralSpec("quartz", 0.0, 0.35, 0.9, 0.3, (0.76, 0.62, 0.42)),
             MineralSpec("cemented sand", 0.35, 0.75, 1.0, 0.4, (0.7, 0.52, 0.33)),
             MineralSpec("clay band", 0.75, 1.0, 2.0, 0.5, (0.58, 0.38, 0.22)))
LIMESTONE = (MineralSpec("micrite", 0.0, 0.5, 0.8, 0.33, (0.8, 0.77, 0.68)),
             MineralSpec("shelly bed", 0.5, 0.85, 1.1, 0.4, (0.72, 0.68, 0.58)),
             MineralSpec("marl parting", 0.85, 1.0, 2.0, 0.5, (0.55, 0.52, 0.45)))


def cliff(resolution):
    import trimesh  # the core scenes only: a Blender's own Python need not have it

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
    import trimesh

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


# ----------------------------------------------------------------------- the main job's scene (Blender)

CLIFF_SIZE = (2.0, 1.0, 1.5)  # standing on z = 0
#: The limestone block: 1 deep (x), 1.2 wide (y), 1.4 tall, its front face leaning back 65° from the
#: horizontal (from the foot at x = 0 to the top at x = 1.4 / tan 65°), its back vertical.
LEANING_FACE = 65.0
BLOCK = (1.0, 1.2, 1.4)
#: A limestone that dissolves wherever the water runs: every mineral's SE larger than the averaged one,
#: so a flat face recedes (with the preset's micrite, W < E, a flat face under running water keeps).
SOLUBLE_LIMESTONE = [("micrite", 0.0, 0.5, 1.6, 0.5, (0.8, 0.77, 0.68)),
                     ("shelly bed", 0.5, 0.85, 1.7, 0.5, (0.72, 0.68, 0.58)),
                     ("marl parting", 0.85, 1.0, 2.0, 0.5, (0.55, 0.52, 0.45))]
#: The face's depth map leaves out this much (world units) along its top and foot, and along its sides,
#: where the block's edges round off (and, with no runoff, the side faces recede into the face's width).
EDGE_MARGIN = (0.1, 0.2)


def bedding_figures(vertices, depth, voxel: float) -> dict:
    """The cliff's mean weathering depth (voxels) on its vertical faces (groove depth along the bedding: the
    beds recede into them), the deepest tenth of them, and on its top (across the bedding), away from the
    edges; the cliff stands on z = 0 centred on x = y = 0."""
    x, y, z = np.asarray(vertices, np.float64).T
    sx, sy, sz = (0.5 * e for e in CLIFF_SIZE)
    side = ((np.abs(x) > sx - 0.1) | (np.abs(y) > sy - 0.1)) & (z > 0.1 * sz) & (z < 1.8 * sz)
    top = (z > 2 * sz - 0.1) & (np.abs(x) < sx - 0.2) & (np.abs(y) < sy - 0.15)
    along = np.asarray(depth)[side] / voxel
    across = float(np.asarray(depth)[top].mean() / voxel)
    return {"along": float(along.mean()), "along_deepest": float(np.percentile(along, 90)), "across": across}


def leaning_face():
    """The limestone block's (vertices, quads): the prism of BLOCK with the front face leaning LEANING_FACE."""
    depth, width, height = BLOCK
    run = height / np.tan(np.radians(LEANING_FACE))
    section = [(0.0, 0.0), (depth, 0.0), (depth, height), (run, height)]  # (x, z), anticlockwise from -y
    vertices = [(x, y, z) for y in (-0.5 * width, 0.5 * width) for x, z in section]
    quads = [(0, 1, 2, 3), (7, 6, 5, 4), (0, 4, 5, 1), (1, 5, 6, 2), (2, 6, 7, 3), (3, 7, 4, 0)]
    return vertices, quads


def face_depth_map(vertices, voxel: float) -> np.ndarray:
    """The leaning face's weathering depth (voxels) a voxel a cell: rows down the fall line from the top
    edge, columns across it; each cell's outermost vertex (the surface the eye sees), EDGE_MARGIN left out
    along the edges; NaN where a cell holds no vertex."""
    depth, width, height = BLOCK
    a = np.radians(LEANING_FACE)
    normal = np.array([-np.sin(a), 0.0, np.cos(a)])
    down = np.array([-np.cos(a), 0.0, -np.sin(a)])
    across = np.array([0.0, 1.0, 0.0])
    p = np.asarray(vertices, np.float64) - np.array([height / np.tan(a), 0.0, height])  # from the top edge
    length = float(np.hypot(height / np.tan(a), height))
    nu, ny = int(length / voxel), int(width / voxel)
    cu = np.floor((p @ down) / voxel).astype(np.int64)
    cy = np.floor((p @ across + 0.5 * width) / voxel).astype(np.int64)
    mu, my = (int(np.ceil(e / voxel)) for e in EDGE_MARGIN)
    on = (cu >= mu) & (cu < nu - mu) & (cy >= my) & (cy < ny - my) & (p @ normal > -0.5 * depth)
    top = np.full((nu, ny), -np.inf)
    np.maximum.at(top, (cu[on], cy[on]), (p @ normal)[on])
    out = -top[mu:nu - mu, my:ny - my] / voxel
    out[~np.isfinite(out)] = np.nan
    return out


def rill_figures(depth_map) -> dict:
    """On the lower two thirds of a face's depth map (where the water has gathered): the mean depth step from a
    cell to the next across the fall line and along it, and the mean depth down the face of the deepest
    quarter of the positions across it (the rills) and of the shallowest quarter (the faces between)."""
    lower = np.asarray(depth_map)[len(depth_map) // 3:]
    profile = np.sort(np.nanmean(lower, axis=0))
    quarter = max(1, len(profile) // 4)
    return {"across": float(np.nanmean(np.abs(np.diff(lower, axis=1)))),
            "along": float(np.nanmean(np.abs(np.diff(lower, axis=0)))),
            "rills": float(profile[-quarter:].mean()), "between": float(profile[:quarter].mean()),
            "mean": float(np.nanmean(lower))}


def preset_settings(name: str) -> dict:
    """A shipped preset's settings as operator overrides, from the table its file is written from."""
    try:
        from make_presets import PRESETS
    except ImportError:  # imported as scripts.strata_scenes
        from scripts.make_presets import PRESETS

    row = dict(PRESETS[name])
    row["minerals"] = minerals_arg(row["minerals"])
    return row


def minerals_arg(rows) -> list:
    return [{"name": name, "lower": lo, "upper": hi, "radius_scale": r, "spread_scale": s, "colour": colour}
            for name, lo, hi, r, s, colour in rows]


def _object(collection, name, vertices, faces):
    import bmesh
    import bpy

    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(v) for v in vertices], [], [tuple(f) for f in faces])
    bm = bmesh.new()
    bm.from_mesh(mesh)
    bmesh.ops.triangulate(bm, faces=bm.faces)
    bm.to_mesh(mesh)
    bm.free()
    obj = bpy.data.objects.new(name, mesh)
    collection.objects.link(obj)
    return obj


def cliff_object(collection, name: str = "Sandstone cliff"):
    """A box CLIFF_SIZE large standing on z = 0, centred on x = y = 0."""
    sx, sy, sz = CLIFF_SIZE
    vertices = [(x * sx / 2, y * sy / 2, z * sz) for z in (0, 1) for y in (-1, 1) for x in (-1, 1)]
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    return _object(collection, name, vertices, quads)


def run(ext, R, scene, plan, collection, input_collection, renders, out, timer, notes: list, *,
        render: bool) -> tuple[dict, dict, list]:
    """The main job's scene: (results by key, pictures by key, the inputs made). The figures go to `notes`
    (timings.txt) and are printed."""

    from directed_scenes import scene_operator

    operator = scene_operator(ext, R, collection, notes)
    mesh_io = ext("operators.mesh_io")
    mine, pictures, inputs = {}, {}, []

    def arrays(obj):
        vertices, _ = mesh_io.mesh_arrays(obj.data)
        return vertices, mesh_io.read_attribute(obj.data, mesh_io.DEPTH_ATTRIBUTE).astype(np.float64)

    def say(line):
        notes.append(line)
        print(line, flush=True)

    # 1. The bedded sandstone cliff: the preset, and the same with the ball.
    cliff = cliff_object(input_collection)
    inputs.append(cliff)
    settings = dict(preset_settings("bedded_sandstone_cliff"), resolution=plan.cliff_resolution, seed=3,
                    target_faces=0)
    cliff_voxel = max(CLIFF_SIZE) / plan.cliff_resolution
    for key, anisotropy in (("cliff_ball", 1.0), ("cliff", settings["anisotropy"])):
        with timer.step(f"strata: sandstone cliff, anisotropy {anisotropy:g} (bedded sandstone cliff preset, "
                        f"resolution {plan.cliff_resolution})"):
            mine[key] = operator(cliff, f"Sandstone cliff, anisotropy {anisotropy:g}",
                                 **dict(settings, anisotropy=anisotropy))
        f = bedding_figures(*arrays(mine[key]), cliff_voxel)
        ratio = f["along"] / f["across"] if f["across"] > 0 else float("inf")
        say(f"strata: cliff anisotropy {anisotropy:g}: groove depth along the bedding (side faces) "
            f"{f['along']:.2f} voxels (deepest tenth {f['along_deepest']:.2f}), across it (top) {f['across']:.2f}; "
            f"along / across {ratio:.1f}")
    sandstone = R.stone_material("Bedded sandstone (render)", feature_size=cliff_voxel,
                                 depth_scale=3.0 * cliff_voxel * settings["radius"] / 5.0)
    for key in ("cliff_ball", "cliff"):
        R.assign_material(mine[key], sandstone)

    # 2. The limestone block with its leaning face, under runoff and without.
    block = _object(input_collection, "Limestone block", *leaning_face())
    inputs.append(block)
    lime = dict(preset_settings("limestone_under_runoff"), resolution=plan.rill_resolution, seed=5, target_faces=0,
                minerals=minerals_arg(SOLUBLE_LIMESTONE), radius=plan.rill_radius, iterations=plan.rill_iterations,
                runoff=1.0, wetness=True)
    block_voxel = max(BLOCK) / plan.rill_resolution
    for key, runoff in (("limestone_dry", 0.0), ("limestone", 1.0)):
        with timer.step(f"strata: limestone block, runoff {runoff:g}, {plan.rill_iterations}x radius "
                        f"{plan.rill_radius:g} (resolution {plan.rill_resolution})"):
            mine[key] = operator(block, f"Limestone block, runoff {runoff:g}", **dict(lime, runoff=runoff))
        vertices, _ = arrays(mine[key])
        f = rill_figures(face_depth_map(vertices, block_voxel))
        say(f"strata: limestone runoff {runoff:g}: leaning face depth step across the fall line {f['across']:.2f} "
            f"voxels, along it {f['along']:.2f} (x{f['across'] / max(f['along'], 1e-9):.2f}); rills (deepest quarter "
            f"across the face) {f['rills']:.2f} voxels deep, the faces between (shallowest quarter) "
            f"{f['between']:.2f}; mean {f['mean']:.2f}")
    limestone = R.stone_material("Limestone (render)", feature_size=block_voxel, depth_scale=6.0 * block_voxel)
    for key in ("limestone_dry", "limestone"):
        R.assign_material(mine[key], limestone)

    if render:
        cameras = {"cliff": dict(azimuth=-35.0, elevation=14.0, margin=0.85),
                   "limestone": dict(azimuth=-62.0, elevation=22.0, margin=0.85)}
        for key, obj in mine.items():
            with timer.step(f"render strata_{key}"):
                pictures[f"strata_{key}"] = R.render_objects(scene, [obj], renders / f"strata_{key}.png",
                                                             **cameras[key.split("_")[0]])
        with timer.step("contact sheet strata"):
            keys = ["strata_cliff_ball", "strata_cliff", "strata_limestone_dry", "strata_limestone"]
            captions = ["cliff, the ball", "cliff, anisotropy 3 along the beds", "limestone, no runoff",
                        "limestone, runoff 1 (rills)"]
            R.contact_sheet([pictures[k] for k in keys], captions, out / "sheet_strata.png", columns=2,
                            title="Bedding and runoff (issue 24)")
    for n, key in enumerate(("cliff_ball", "cliff", "limestone_dry", "limestone")):
        mine[key].location.x += 2.6 * n
        mine[key].location.y += 11.0
    return mine, pictures, inputs


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", type=int, default=96)
    args = ap.parse_args()
    cliff(args.resolution)
    block(args.resolution)


if __name__ == "__main__":
    main()
