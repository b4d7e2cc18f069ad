"""The main job: the paper's §4 experiments reproduced headless in Blender, with rendered pictures.

    python scripts/main_job.py [--out out/paper] [--quick] [--size PX] [--samples N]
    blender --background --python scripts/main_job.py -- [same options]

Scenes (built by code):

1. ``bell``       — the bell of Fig. 7: the CSG volume of ``core.volume.shapes.bell`` (hollow body, protruding band,
                    small handle) meshed into a Blender object, then run through the operator with radius 0
                    at resolution 230: the voxelised original with its three-mineral solid texture (Fig. 7c).
2. ``opening`` / ``weathering`` — Fig. 8: the opening with a radius-6 ball (three minerals, all radius × 1,
                    spread 0) and the weathering with the same averaged radius, three minerals with their own
                    radii and a 2-voxel perturbation (spread 2/6 of the radius).
3. ``iteration_1`` … ``iteration_5`` — Fig. 10: the bell weathered k = 1…5 times with radius 4.
4. ``doll`` / ``doll_weathered`` — Fig. 11: the ancient doll, a bust built by code (Suzanne's head on a neck,
                    shoulders and a round socle) voxelised 240 tall (≈ the paper's 168 × 240 × 168) in
                    sandstone grains and worn until only a vestige of the face remains.
5. ``castle`` / ``castle_weathered`` — Fig. 12: a crenellated wall with a window, material BRICKS with
                    8×8×6-voxel bricks and softer mortar (larger SE) than the bricks.
6. ``defaults`` — the one-click look: Suzanne weathered with the operator's defaults, in the material the
                    operator gives it (``StoneWeathering``), so every run shows what a user first sees.
7. ``asset``      — the game asset (``scripts/game_asset.py``): a UV-mapped, textured low-poly column weathered
                    (keeping its material and UVs), baked back onto its low-poly, the high-poly and the baked
                    low-poly rendered with one camera and their mean absolute difference recorded; the aging
                    sequence as a strip of one render per frame.
8. ``directed``   — directable weathering (``scripts/directed_scenes.py``): the bell under rain from above
                    beside the same bell without exposure (one camera), a sandstone block with tafoni (the
                    desert tafoni preset's cavernous mode) and Suzanne weathered only where a vertex group
                    is painted; each measured (depth facing up vs down, volume kept and hollows, painted vs
                    unpainted depth) into timings.txt.

Everything runs through the operator's own function, ``operators.weather_stone.weather_objects`` (what
``bpy.ops.object.weather_stone`` runs, synchronously). Output (default ``out/paper``):
one PNG per scene/step, contact sheets, ``paper.blend`` with every result, and ``timings.txt`` (also printed
as ``step <name> <seconds> s`` lines). ``--quick`` is a small-grid, tiny-render version used by the tests.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
for p in (str(HERE), str(ROOT)):
    if p not in sys.path:
        sys.path.insert(0, p)

import blender_setup  # noqa: E402
import directed_scenes  # noqa: E402
import game_asset  # noqa: E402
import render as R  # noqa: E402

PAPER_RESOLUTION = 230

# The three minerals of the bell (Fig. 5: each with its own interval, radius W(m) and perturbation s(m)).
# Radii are relative to the averaged radius; the interval widths weight them to an average of exactly 1
# for uniformly distributed material values, so the weathering uses "the same averaged SE as the opening".
BELL_COLOURS = {
    "quartz": (0.44, 0.42, 0.39),
    "feldspar": (0.42, 0.34, 0.28),
    "mica": (0.26, 0.245, 0.23),
}
BELL_MINERALS = (
    # name, lower, upper, radius ×
    ("quartz", 0.0, 0.40, 0.75),
    ("feldspar", 0.40, 0.75, 1.0),
    ("mica", 0.75, 1.0, 1.4),
)
CASTLE_COLOURS = {"brick": (0.45, 0.30, 0.21), "mortar": (0.58, 0.56, 0.52)}
# The doll's sandstone: hard quartz, the cemented sand and soft clay pockets that erode with 1.4 times the
# radius, so the face wears unevenly rather than shrinking evenly. A softer clay (the sandstone preset's
# 1.8) turns the bust into a sponge of grain-sized pits; colours close together read as one sandstone.
DOLL_MINERALS = [
    {"name": "quartz", "lower": 0.0, "upper": 0.35, "radius_scale": 0.9, "spread_scale": 0.3,
     "colour": (0.72, 0.60, 0.45)},
    {"name": "cemented sand", "lower": 0.35, "upper": 0.8, "radius_scale": 1.0, "spread_scale": 0.35,
     "colour": (0.66, 0.52, 0.37)},
    {"name": "clay", "lower": 0.8, "upper": 1.0, "radius_scale": 1.4, "spread_scale": 0.4,
     "colour": (0.55, 0.42, 0.30)},
]


@dataclass
class Plan:
    """Sizes of one run. The full run is the paper's; --quick shrinks grids and renders for the tests."""

    resolution: int = PAPER_RESOLUTION  # bell grid (voxels along its longest axis)
    castle_resolution: int = 255  # the paper's castle volume is 255 × 230 × 230
    opening_radius: float = 6.0
    iteration_radius: float = 4.0
    iterations: int = 5
    spread: float = 2.0  # voxels
    size: int = 480
    samples: int = 24
    castle_radius: float = 3.0
    castle_iterations: int = 2
    brick_voxels: tuple = (8.0, 8.0, 6.0)
    mortar_voxels: float = 1.5
    smoothing: float = 1.0
    doll_resolution: int = 240  # the paper's doll volume is 168 × 240 × 168: 240 is its height
    doll_radius: float = 4.0  # with 3 iterations: eyes, brow and nose worn to a vestige, ears to stubs
    doll_iterations: int = 3
    doll_grain_voxels: float = 6.0
    asset_resolution: int = 160  # the game-asset column, 2 units tall
    asset_radius: float = 3.0
    asset_iterations: int = 2
    asset_bake: int = 1024
    asset_steps: int = 4
    directed_iterations: int = 3  # the bell under rain, at the Fig. 10 radius
    tafoni_resolution: int = 128  # the sandstone block, 1 unit long
    tafoni_steps: Optional[int] = None  # None: the desert tafoni preset's
    painted_resolution: int = 128  # Suzanne, 2.73 units across her ears
    painted_radius: float = 8.0
    painted_iterations: int = 3
    painted_grain_voxels: float = 8.0

    @classmethod
    def quick(cls) -> "Plan":
        return cls(resolution=48, castle_resolution=64, opening_radius=2.0, iteration_radius=1.5,
                   iterations=2, spread=0.7, size=96, samples=4, castle_radius=1.0, castle_iterations=1,
                   brick_voxels=(4.0, 4.0, 3.0), mortar_voxels=1.0, smoothing=0.5, doll_resolution=64,
                   doll_radius=1.5, doll_iterations=2, doll_grain_voxels=3.0, asset_resolution=40,
                   asset_radius=1.5, asset_iterations=1, asset_bake=64, asset_steps=2, directed_iterations=2,
                   tafoni_resolution=48, tafoni_steps=None, painted_resolution=40, painted_radius=2.0,
                   painted_iterations=1, painted_grain_voxels=3.0)


class Timer:
    """Prints ``step <name> <seconds> s`` and keeps the lines for timings.txt."""

    def __init__(self):
        self.lines: list[str] = []
        self.start = time.perf_counter()

    def step(self, name: str):
        timer = self

        class _Step:
            def __enter__(self):
                self.t = time.perf_counter()
                return self

            def __exit__(self, *exc):
                line = f"step {name} {time.perf_counter() - self.t:.1f} s"
                if exc[0] is not None:
                    line += f"  (failed: {exc[1]})"
                timer.lines.append(line)
                print(line, flush=True)
                return False

        return _Step()

    def total(self) -> str:
        line = f"total {time.perf_counter() - self.start:.1f} s"
        self.lines.append(line)
        print(line, flush=True)
        return line


# ------------------------------------------------------------------------------------------- meshes

def ext(name: str):
    """A module of the enabled extension, e.g. ``core.shapes``, imported under the package path Blender
    gives an installed extension (so the job runs the code users run)."""
    return importlib.import_module(f"{blender_setup.enable_extension()}.{name}")


def mesh_object(name: str, vertices, faces, collection):
    import bpy

    obj = bpy.data.objects.new(name, ext("operators.mesh_io").build_mesh(name, vertices, faces))
    collection.objects.link(obj)
    return obj


def bell_object(n: int, collection):
    """The paper's CSG bell voxelised at n³ (core.volume.shapes.bell), meshed into a 1-unit-tall-ish object.

    The volume is the same one the core tests use, meshed with the engine's own marching cubes and
    lightly smoothed so the operator re-voxelises a clean CSG surface rather than voxel steps.
    """
    volume = ext("core.volume.shapes").bell(n)
    h = 1.0 / n  # the bell grid spans 1 world unit
    centre = (n - 1) / 2.0
    from_grid = ext("core.volume.grid").Grid((-centre * h, -centre * h, 0.0), h, volume.shape)
    vertices, faces = ext("core.volume.meshing").mesh_volume(volume, from_grid, smoothing=1.0)
    obj = mesh_object("Bell", vertices, faces, collection)
    obj.location.z -= float(vertices[:, 2].min())  # stand on the ground
    return obj


def castle_object(plan: Plan, collection):
    """A crenellated castle wall with an arched-free rectangular window, as exact Boolean CSG of boxes.

    Sizes are in bricks so that, voxelised at ``plan.castle_resolution`` along its length, bricks are
    ``plan.brick_voxels`` voxels: 24 bricks long, 4 deep, 28 courses tall, a window of 5 × 9 bricks and
    merlons of 3 bricks with 2-brick crenels.
    """
    import bmesh
    import bpy

    length = 2.0
    h = length / plan.castle_resolution
    bx, by, bz = (v * h for v in plan.brick_voxels)
    depth = 3.0 * by
    height = 26.0 * bz
    merlon_h = 4.0 * bz

    def box(name, lo, hi):
        mesh = bpy.data.meshes.new(name)
        bm = bmesh.new()
        bmesh.ops.create_cube(bm, size=1.0)
        for v in bm.verts:
            v.co = [lo[a] + (v.co[a] + 0.5) * (hi[a] - lo[a]) for a in range(3)]
        bm.to_mesh(mesh)
        bm.free()
        obj = bpy.data.objects.new(name, mesh)
        collection.objects.link(obj)
        return obj

    wall = box("Castle wall (CSG)", (-length / 2, -depth / 2, 0.0), (length / 2, depth / 2, height + merlon_h))
    cutters = []
    # Window: 5 bricks wide, 9 courses tall, centred, sill at course 9.
    cutters.append(box("window", (-2.5 * bx, -depth, 9 * bz), (2.5 * bx, depth, 18 * bz)))
    # Crenels: gaps between merlons along the top.
    pitch = 5.0 * bx
    x = -length / 2 + 3.0 * bx
    while x + 2.0 * bx < length / 2 - bx:
        cutters.append(box("crenel", (x, -depth, height), (x + 2.0 * bx, depth, height + merlon_h * 2)))
        x += pitch
    for c in cutters:
        mod = wall.modifiers.new(c.name, "BOOLEAN")
        mod.operation = "DIFFERENCE"
        mod.solver = "EXACT"
        mod.object = c
    depsgraph = bpy.context.evaluated_depsgraph_get()
    mesh = bpy.data.meshes.new_from_object(wall.evaluated_get(depsgraph))
    for c in cutters:
        bpy.data.objects.remove(c)
    old = wall.data
    wall.modifiers.clear()
    wall.data = mesh
    bpy.data.meshes.remove(old)
    # Triangulate so every importer/voxeliser sees the same surface.
    bm = bmesh.new()
    bm.from_mesh(wall.data)
    bmesh.ops.triangulate(bm, faces=bm.faces)
    bm.to_mesh(wall.data)
    bm.free()
    wall.name = "Castle"
    return wall, h


def torso(bm, *, centre, half, top, bottom):
    """A bust's torso, a superellipsoid: shoulders falling gently from the neck and rounding off into the
    arms above, straight sides cut flat below (where it stands on the socle); ``top``/``bottom`` are its
    heights above and below ``centre``, ``half`` its half width and depth."""
    import bmesh

    geom = bmesh.ops.create_uvsphere(bm, u_segments=96, v_segments=64, radius=1.0)
    for v in geom["verts"]:
        x, y, z = v.co
        ring = max(0.0, 1.0 - z * z) ** 0.5
        lift = 0.55 if z > 0 else 0.3  # the superellipsoid's vertical exponent
        around = (x * x + y * y) ** 0.5 or 1.0
        cos_w, sin_w = x / around, y / around
        r = ring ** lift
        across = r * _signed_power(cos_w, 0.8)
        # The trapezius: the shoulders fall from the neck towards the arms.
        fall = 0.35 * top * abs(across) * max(z, 0.0) ** 0.5
        v.co = (centre[0] + half[0] * across,
                centre[1] + half[1] * r * _signed_power(sin_w, 0.8),
                centre[2] + (top if z > 0 else bottom) * _signed_power(z, lift) - fall)


def _signed_power(value: float, exponent: float) -> float:
    return (1.0 if value >= 0 else -1.0) * abs(value) ** exponent


def doll_object(collection):
    """The ancient doll of Fig. 11: a bust 1 unit tall, Suzanne's head on a neck, shoulders and a round
    socle, upright and facing -y (the cameras' side). Overlapping closed parts in one mesh: the voxeliser's
    winding-number vote makes their union solid (and closes Suzanne's open eye rims).

    Proportions give the paper's 168 × 240 × 168 at 240 voxels tall: the shoulders and the socle's round
    plate are 0.7 of the height across.
    """
    import bmesh
    import bpy
    import numpy as np
    from mathutils import Matrix

    mesh_io = ext("operators.mesh_io")
    # Suzanne's own units: her ears reach x ±1.367. The shoulders are a little wider than the ears and set
    # the width, 0.7 of the height.
    half_width = 1.05 * 1.367
    height = 2.0 * half_width / 0.7

    head_mesh = bpy.data.meshes.new("Doll head")
    bm = bmesh.new()
    bmesh.ops.create_monkey(bm)
    bm.to_mesh(head_mesh)
    bm.free()
    head = bpy.data.objects.new("Doll head", head_mesh)
    collection.objects.link(head)
    subsurf = head.modifiers.new("Subdivision", "SUBSURF")
    subsurf.levels = subsurf.render_levels = 2
    parts = [head]
    # The subdivided head is lower than Suzanne's cage: measure it, so the doll is exactly `height` tall.
    top = mesh_io.world_mesh(head, bpy.context.evaluated_depsgraph_get())[0][:, 2].max()
    bottom = top - height

    body_mesh = bpy.data.meshes.new("Doll body")
    bm = bmesh.new()

    def cylinder(radius, z0, z1, y=0.0):
        bmesh.ops.create_cone(bm, cap_ends=True, segments=96, radius1=radius, radius2=radius, depth=z1 - z0,
                              matrix=Matrix.Translation((0.0, y, 0.5 * (z0 + z1))))

    cylinder(half_width, bottom, bottom + 0.25)  # socle: a plate and a moulding
    cylinder(0.92 * half_width, bottom + 0.23, bottom + 0.38)
    waist = -1.85
    torso(bm, centre=(0.0, 0.05, waist), half=(half_width, 0.75), top=0.9, bottom=waist - (bottom + 0.36))
    cylinder(0.4, -1.6, -0.3, y=0.02)  # the neck rises behind the chin into the cranium
    bmesh.ops.triangulate(bm, faces=bm.faces)
    bm.to_mesh(body_mesh)
    bm.free()
    body = bpy.data.objects.new("Doll body", body_mesh)
    collection.objects.link(body)
    parts.append(body)

    depsgraph = bpy.context.evaluated_depsgraph_get()
    vertices, faces, offset = [], [], 0
    for part in parts:
        v, t = mesh_io.world_mesh(part, depsgraph)
        vertices.append(v)
        faces.append(t + offset)
        offset += len(v)
    for part in parts:
        data = part.data
        bpy.data.objects.remove(part)
        bpy.data.meshes.remove(data)
    vertices = (np.concatenate(vertices) - (0.0, 0.0, bottom)) / height  # 1 unit tall, standing at z = 0
    return mesh_object("Doll", vertices, np.concatenate(faces), collection)


# ------------------------------------------------------------------------------------------ weather

def minerals_arg(rows, colours, spread_scale: float):
    return [{"name": name, "lower": lo, "upper": hi, "radius_scale": scale, "spread_scale": spread_scale,
             "colour": colours[name]} for name, lo, hi, scale in rows]


def run_operator(source, name: str, collection, **props):
    """Weather ``source`` alone with the operator's plain function (``weather_objects``: the scene's
    settings with ``props`` on top); return the result, renamed ``name`` and moved into ``collection``."""
    import bpy

    props.setdefault("keep_original", True)
    (obj,) = ext("operators.weather_stone").weather_objects(bpy.context, [source], **props)
    obj.name = name
    for col in list(obj.users_collection):
        col.objects.unlink(obj)
    collection.objects.link(obj)
    return obj


def stats_line(obj) -> str:
    mesh_io = ext("operators.mesh_io")
    mesh = obj.data
    depth = ""
    if mesh_io.DEPTH_ATTRIBUTE in mesh.attributes:
        d = mesh_io.read_attribute(mesh, mesh_io.DEPTH_ATTRIBUTE)
        if len(d):
            depth = f", depth mean {d.mean():.4f} max {d.max():.4f}"
    return (f"{obj.name}: {len(mesh.vertices)} vertices, {len(mesh.polygons)} faces, "
            f"area {mesh_io.surface_area(mesh):.4f}{depth}")


# ------------------------------------------------------------------------------------------ the job

SCENES = ("defaults", "bell", "fig8", "fig10", "doll", "castle", "directed", "asset")


def parse_args(argv):
    parser = argparse.ArgumentParser(
        prog="main_job.py",
        description="Reproduce the paper's §4 experiments (bell, opening vs weathering, iterations, castle) "
                    "with the Stone Weathering operator and render them with Cycles.")
    parser.add_argument("--out", default=str(ROOT / "out" / "paper"), help="output folder (default out/paper)")
    parser.add_argument("--quick", action="store_true", help="small grids and tiny renders (for the tests)")
    parser.add_argument("--size", type=int, help="render size in pixels (default 480; quick 96)")
    parser.add_argument("--samples", type=int, help="Cycles samples (default 24; quick 4)")
    parser.add_argument("--resolution", type=int, help="bell resolution (default 230, the paper's)")
    parser.add_argument("--no-render", action="store_true", help="skip the renders and contact sheets")
    parser.add_argument("--scenes", default=",".join(SCENES),
                        help=f"comma-separated subset of {','.join(SCENES)} (default: all)")
    return parser.parse_args(argv)




def main(argv=None) -> int:
    args = parse_args(blender_setup.script_argv(sys.argv) if argv is None else argv)
    plan = Plan.quick() if args.quick else Plan()
    if args.size:
        plan.size = args.size
    if args.samples:
        plan.samples = args.samples
    if args.resolution:
        scale = args.resolution / plan.resolution
        plan.resolution = args.resolution
        plan.opening_radius *= scale
        plan.iteration_radius *= scale
        plan.spread *= scale
    scenes = [s.strip() for s in args.scenes.split(",") if s.strip()]
    unknown = [s for s in scenes if s not in SCENES]
    if unknown:
        print(f"main_job: error: unknown scene(s) {', '.join(unknown)}; choose from {', '.join(SCENES)}",
              file=sys.stderr)
        return 2
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    renders = out / "renders"
    renders.mkdir(exist_ok=True)
    timer = Timer()
    notes: list[str] = []

    import bpy

    with timer.step("setup"):
        scene = R.reset_scene()
        blender_setup.enable_extension()
        info = R.setup_cycles(scene, size=plan.size, samples=plan.samples)
        R.build_stage(scene)
        notes.append(f"render: Cycles CPU {info['size']}x{info['size']} px, {info['samples']} samples, "
                     f"denoiser {info['denoiser'] or 'none (not in this build)'}, view {info['view_transform']}"
                     f" / {info['look']}")
        cols = {}
        for key, label in (("input", "Inputs (CSG)"), ("bell", "1 Bell (Fig. 7)"),
                           ("fig8", "2 Opening vs weathering (Fig. 8)"),
                           ("fig10", "3 Iterative weathering (Fig. 10)"), ("doll", "4 Ancient doll (Fig. 11)"),
                           ("castle", "5 Castle wall (Fig. 12)"), ("defaults", "6 One-click defaults"),
                           ("asset", "7 Game asset (baked, aging)"), ("directed", "8 Directable weathering")):
            cols[key] = bpy.data.collections.new(label)
            scene.collection.children.link(cols[key])

    voxel = 1.0 / plan.resolution  # world size of one bell voxel (the bell's grid spans 1 unit)
    # Grains about two SE radii across: much smaller grains are papered over by the dilation (the
    # weathered bell would look like the opening), much larger ones erode as whole facets.
    grains = dict(material_source="GRAINS", scale=12.0 * voxel * plan.opening_radius / 6.0)
    common = dict(resolution=plan.resolution, seed=0, smoothing=plan.smoothing, target_faces=0)
    weathering_minerals = minerals_arg(BELL_MINERALS, BELL_COLOURS, plan.spread / plan.opening_radius)
    results = {}
    inputs = []

    if "defaults" in scenes:
        # First, so the operator makes its StoneWeathering material for this result as it would in a
        # fresh file; later results reuse that material (and get the render material below).
        with timer.step("defaults: Suzanne, the operator's defaults (no overrides)"):
            bpy.ops.mesh.primitive_monkey_add()
            suzanne = bpy.context.active_object
            for col in list(suzanne.users_collection):
                col.objects.unlink(suzanne)
            cols["input"].objects.link(suzanne)
            suzanne.modifiers.new("Subdivision", "SUBSURF").levels = 2
            inputs.append(suzanne)
            (results["defaults"],) = ext("operators.weather_stone").weather_objects(bpy.context, [suzanne])
            for col in list(results["defaults"].users_collection):
                col.objects.unlink(results["defaults"])
            cols["defaults"].objects.link(results["defaults"])

    bell = None

    def bell_input():
        nonlocal bell
        if bell is None:
            with timer.step(f"bell: CSG volume {plan.resolution}^3 meshed"):
                bell = bell_object(plan.resolution, cols["input"])
                inputs.append(bell)
        return bell

    if {"bell", "fig8", "fig10"} & set(scenes):
        bell_input()
        with timer.step(f"bell: voxelised with three minerals (radius 0, resolution {plan.resolution})"):
            results["bell"] = run_operator(
                bell, "Bell (voxelised, solid texture)", cols["bell"], radius=0.0, iterations=1,
                minerals=weathering_minerals, **grains, **common)
    if "fig8" in scenes:
        with timer.step(f"opening: radius {plan.opening_radius:g}"):
            results["opening"] = run_operator(
                bell, f"Bell opened (r {plan.opening_radius:g})", cols["fig8"], radius=plan.opening_radius,
                iterations=1, minerals=[{**m, "radius_scale": 1.0, "spread_scale": 0.0} for m in weathering_minerals],
                **grains, **common)
        with timer.step(f"weathering: radius {plan.opening_radius:g}, spread {plan.spread:g}"):
            results["weathering"] = run_operator(
                bell, f"Bell weathered (r {plan.opening_radius:g} ± {plan.spread:g})", cols["fig8"],
                radius=plan.opening_radius, iterations=1, minerals=weathering_minerals, **grains, **common)
    if "fig10" in scenes:
        for k in range(1, plan.iterations + 1):
            with timer.step(f"iteration_{k}: weathered {k}x, radius {plan.iteration_radius:g}"):
                results[f"iteration_{k}"] = run_operator(
                    bell, f"Bell weathered {k}x (r {plan.iteration_radius:g})", cols["fig10"],
                    radius=plan.iteration_radius, iterations=k, minerals=weathering_minerals, **grains, **common)

    if "doll" in scenes:
        with timer.step("doll: Suzanne on neck, shoulders and socle"):
            doll = doll_object(cols["input"])
            inputs.append(doll)
        doll_voxel = 1.0 / plan.doll_resolution  # the doll is 1 unit tall
        lo, hi = R.bounds([doll])
        notes.append("doll: " + " x ".join(f"{(b - a) / doll_voxel:.0f}" for a, b in zip(lo, hi))
                     + " voxels (x, y, z) inside the operator's grid")
        doll_settings = dict(common, resolution=plan.doll_resolution, minerals=DOLL_MINERALS,
                             material_source="GRAINS", scale=plan.doll_grain_voxels * doll_voxel)
        with timer.step(f"doll: voxelised sandstone (radius 0, resolution {plan.doll_resolution})"):
            results["doll"] = run_operator(doll, "Doll (voxelised, sandstone)", cols["doll"], radius=0.0,
                                           iterations=1, **doll_settings)
        with timer.step(f"doll: weathered {plan.doll_iterations}x (radius {plan.doll_radius:g})"):
            results["doll_weathered"] = run_operator(
                doll, "Doll weathered", cols["doll"], radius=plan.doll_radius, iterations=plan.doll_iterations,
                **doll_settings)

    if "castle" in scenes:
        with timer.step("castle: wall with window and crenels (CSG)"):
            castle, h = castle_object(plan, cols["input"])
            inputs.append(castle)
        bricks = dict(material_source="BRICKS", brick_size=tuple(v * h for v in plan.brick_voxels),
                      mortar=plan.mortar_voxels * h, bond_offset=0.5)
        castle_common = dict(common, resolution=plan.castle_resolution, smoothing=min(plan.smoothing, 0.7))
        # core.material.procedural.bricks: mortar values in [0, 0.2), bricks in [0.2, 1). The SE radius is the
        # bricks'; the mortar erodes with 2.5 times that, both perturbed by ± 0.3 × (tests/core check
        # that the mortar recedes more than the bricks).
        castle_minerals = [
            {"name": "mortar", "lower": 0.0, "upper": 0.2, "radius_scale": 2.5, "spread_scale": 0.3,
             "colour": CASTLE_COLOURS["mortar"]},
            {"name": "brick", "lower": 0.2, "upper": 1.0, "radius_scale": 1.0, "spread_scale": 0.3,
             "colour": CASTLE_COLOURS["brick"]},
        ]
        with timer.step(f"castle: voxelised bricks (radius 0, resolution {plan.castle_resolution})"):
            results["castle"] = run_operator(castle, "Castle (voxelised, bricks)", cols["castle"], radius=0.0,
                                             minerals=castle_minerals, **bricks, **castle_common)
        with timer.step(f"castle: weathered {plan.castle_iterations}x (radius {plan.castle_radius:g}, "
                        f"mortar x2.5, brick x1)"):
            results["castle_weathered"] = run_operator(
                castle, "Castle weathered", cols["castle"], radius=plan.castle_radius,
                iterations=plan.castle_iterations, minerals=castle_minerals, **bricks, **castle_common)

    extra_pictures = {}
    if "directed" in scenes:
        bell_settings = dict(radius=plan.iteration_radius, minerals=weathering_minerals, **grains, **common)
        _, pictures, made = directed_scenes.run(
            ext, R, scene, plan, cols["directed"], cols["input"], renders, out, timer, notes, bell=bell_input,
            bell_settings=bell_settings, results=results, render=not args.no_render)
        extra_pictures.update(pictures)
        inputs.extend(made)

    if "asset" in scenes:
        extra_pictures.update(game_asset.run(ext, R, scene, plan, cols["asset"], renders, out, timer, notes,
                                        render=not args.no_render))
        inputs.append(bpy.data.objects["Column"])

    # Lay the results out in rows in the .blend (each render frames its object alone).
    rows = [(1.3, ["bell", "opening", "weathering"]), (1.3, [f"iteration_{k}" for k in range(1, plan.iterations + 1)]),
            (1.3, ["doll", "doll_weathered"]), (2.4, ["castle", "castle_weathered"]), (3.2, ["defaults"])]
    for r, (step, row) in enumerate(rows):
        for c, key in enumerate(row):
            if key in results:
                results[key].location.x += step * c
                results[key].location.y += 1.6 * r
    for n, obj in enumerate(inputs):
        obj.location.y -= 1.6
        obj.location.x += 3.0 * n
        obj.hide_render = True
    stone = R.stone_material(feature_size=1.0 * voxel, depth_scale=3.0 * voxel * plan.opening_radius / 6)
    castle_voxel = 2.0 / plan.castle_resolution
    masonry = R.stone_material("Masonry (render)", feature_size=0.7 * castle_voxel,
                               depth_scale=2.0 * castle_voxel * plan.castle_radius)
    doll_voxel = 1.0 / plan.doll_resolution
    sandstone = R.stone_material("Sandstone (render)", feature_size=1.0 * doll_voxel,
                                 depth_scale=2.0 * doll_voxel * plan.doll_radius)
    for key, obj in results.items():
        if key != "defaults":  # the one-click result is shown in the material the operator gave it
            R.assign_material(obj, masonry if key.startswith("castle") else sandstone if key.startswith("doll")
                              else stone)
        R.shade_smooth(obj)
        notes.append(stats_line(obj))

    if not args.no_render:
        render_all(scene, plan, results, renders, out, timer, extra=extra_pictures)

    with timer.step("save paper.blend"):
        for obj in scene.objects:
            obj.hide_render = obj in inputs
        if results:
            R.frame_camera(scene, list(results.values()))
        bpy.context.preferences.filepaths.save_version = 0  # no paper.blend1 beside it on re-runs
        bpy.ops.wm.save_as_mainfile(filepath=str(out / "paper.blend"), check_existing=False)

    timer.total()
    text = "\n".join(timer.lines + [""] + notes) + "\n"
    (out / "timings.txt").write_text(text, encoding="utf-8")
    for line in notes:
        print(line)
    print(f"wrote {out}")
    return 0


def render_all(scene, plan: Plan, results: dict, renders: Path, out: Path, timer: Timer, extra=None) -> None:
    """One PNG per result (castle also as a close-up of its window and top), then the contact sheets
    (`extra`: pictures rendered already, for the sheet of everything)."""
    cameras = {"castle": dict(azimuth=-28.0, elevation=16.0, margin=1.0),
               "doll": dict(azimuth=-18.0, elevation=12.0),  # the faces, lit from the left
               "defaults": dict(azimuth=-25.0, elevation=14.0)}
    pictures = {}
    for key, obj in results.items():
        camera = cameras.get(key.split("_")[0], {})
        with timer.step(f"render {key}"):
            pictures[key] = R.render_objects(scene, [obj], renders / f"{key}.png", **camera)
    for key in ("castle", "castle_weathered"):
        if key in results:
            lo, hi = R.bounds([results[key]])
            cx, span = 0.5 * (lo[0] + hi[0]), hi[0] - lo[0]
            height = hi[2] - lo[2]
            box = ((cx - 0.17 * span, lo[1], lo[2] + 0.4 * height), (cx + 0.17 * span, hi[1], hi[2]))
            with timer.step(f"render {key}_detail"):
                pictures[f"{key}_detail"] = R.render_objects(
                    scene, [results[key]], renders / f"{key}_detail.png", box=box,
                    azimuth=-24.0, elevation=14.0, margin=0.95)

    pictures.update(extra or {})
    with timer.step("contact sheets"):
        r, sp, ri = plan.opening_radius, plan.spread, plan.iteration_radius
        fig8 = [k for k in ("bell", "opening", "weathering") if k in pictures]
        if len(fig8) > 1:
            labels = {"bell": "original (Fig. 7c)", "opening": f"opening r={r:g} (Fig. 8a)",
                      "weathering": f"weathering r={r:g}±{sp:g} (Fig. 8b)"}
            R.contact_sheet([pictures[k] for k in fig8], [labels[k] for k in fig8],
                            out / "sheet_opening_vs_weathering.png",
                            title=f"Bell {plan.resolution}^3: opening vs weathering (§4.1, Figs. 7-8)")
        seq = [k for k in ["bell"] + [f"iteration_{i}" for i in range(1, plan.iterations + 1)] if k in pictures]
        if len(seq) > 1:
            R.contact_sheet([pictures[k] for k in seq],
                            [("original" if k == "bell" else f"{k.split('_')[1]}x r={ri:g}") for k in seq],
                            out / "sheet_iterations.png", columns=3 if len(seq) > 4 else len(seq),
                            title="Iterative weathering (§4.2, Fig. 10)")
        castle = [k for k in ("castle", "castle_weathered", "castle_detail", "castle_weathered_detail")
                  if k in pictures]
        if castle:
            labels = {"castle": "before", "castle_weathered": "after weathering",
                      "castle_detail": "before (window, top)", "castle_weathered_detail": "after (window, top)"}
            R.contact_sheet([pictures[k] for k in castle], [labels[k] for k in castle], out / "sheet_castle.png",
                            columns=2, title="Castle wall: 8x8x6-voxel bricks, softer mortar (§4.3, Fig. 12)")
        doll = [k for k in ("doll", "doll_weathered") if k in pictures]
        if doll:
            labels = {"doll": "original", "doll_weathered": f"weathered {plan.doll_iterations}x r={plan.doll_radius:g}"}
            R.contact_sheet([pictures[k] for k in doll], [labels[k] for k in doll], out / "sheet_doll.png",
                            title="Ancient doll: a slight vestige of the face (§4.3, Fig. 11)")
        every = [k for k in pictures if not k.endswith("_detail")]
        captions = ["one-click defaults" if k == "defaults" else k for k in every]
        R.contact_sheet([pictures[k] for k in every], captions, out / "sheet_all.png", columns=min(5, len(every)),
                        tile=240, title="Stone Weathering: the paper's §4 reproduced")


if __name__ == "__main__":
    code = main()
    if not hasattr(sys, "ps1") and "bpy" in sys.modules and getattr(sys.modules["bpy"].app, "background", False):
        sys.stdout.flush()
    sys.exit(code)
