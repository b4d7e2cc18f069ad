"""The paper's §4 scenes, weathered through the operator: the bell voxelised with its solid texture (Fig. 7),
opening vs weathering (Fig. 8), iterations (Fig. 10), the ancient doll (Fig. 11), the castle wall (Fig. 12),
and the one-click defaults; with the sizes of a run (``Plan``) and the layout of the results in the .blend."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import render as R
from blender_setup import ext
from paper_shapes import bell_object, castle_object, doll_object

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
    cliff_resolution: int = 160  # the bedded sandstone cliff, 2 units long: beds 0.1 thick are 8 voxels
    rill_resolution: int = 128  # the limestone block with the leaning face, 1.4 units tall
    rill_radius: float = 3.0  # rills a few radii apart: about ten across the face
    rill_iterations: int = 8  # rills need the feedback of several passes

    @classmethod
    def quick(cls) -> "Plan":
        return cls(resolution=48, castle_resolution=64, opening_radius=2.0, iteration_radius=1.5,
                   iterations=2, spread=0.7, size=96, samples=4, castle_radius=1.0, castle_iterations=1,
                   brick_voxels=(4.0, 4.0, 3.0), mortar_voxels=1.0, smoothing=0.5, doll_resolution=64,
                   doll_radius=1.5, doll_iterations=2, doll_grain_voxels=3.0, asset_resolution=40,
                   asset_radius=1.5, asset_iterations=1, asset_bake=64, asset_steps=2, directed_iterations=2,
                   tafoni_resolution=48, tafoni_steps=None, painted_resolution=40, painted_radius=2.0,
                   painted_iterations=1, painted_grain_voxels=3.0, cliff_resolution=40, rill_resolution=40,
                   rill_radius=1.5, rill_iterations=2)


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


class Paper:
    """The paper's scenes of one run: their results and inputs, and the bell, made once for every scene that
    uses it (the directable scene too). Each scene prints its ``step`` lines through ``timer``."""

    def __init__(self, plan: Plan, cols: dict, timer, notes: list):
        self.plan, self.cols, self.timer, self.notes = plan, cols, timer, notes
        self.voxel = 1.0 / plan.resolution  # world size of one bell voxel (the bell's grid spans 1 unit)
        # Grains about two SE radii across: much smaller grains are papered over by the dilation (the
        # weathered bell would look like the opening), much larger ones erode as whole facets.
        self.grains = dict(material_source="GRAINS", scale=12.0 * self.voxel * plan.opening_radius / 6.0)
        self.common = dict(resolution=plan.resolution, seed=0, smoothing=plan.smoothing, target_faces=0)
        self.minerals = minerals_arg(BELL_MINERALS, BELL_COLOURS, plan.spread / plan.opening_radius)
        self.results: dict = {}
        self.inputs: list = []
        self.bell = None

    def defaults(self) -> None:
        """Suzanne with the operator's defaults. First, so the operator makes its StoneWeathering material for
        this result as it would in a fresh file; later results reuse that material (and get a render one)."""
        import bpy

        cols, results = self.cols, self.results
        with self.timer.step("defaults: Suzanne, the operator's defaults (no overrides)"):
            bpy.ops.mesh.primitive_monkey_add()
            suzanne = bpy.context.active_object
            for col in list(suzanne.users_collection):
                col.objects.unlink(suzanne)
            cols["input"].objects.link(suzanne)
            suzanne.modifiers.new("Subdivision", "SUBSURF").levels = 2
            self.inputs.append(suzanne)
            (results["defaults"],) = ext("operators.weather_stone").weather_objects(bpy.context, [suzanne])
            for col in list(results["defaults"].users_collection):
                col.objects.unlink(results["defaults"])
            cols["defaults"].objects.link(results["defaults"])

    def bell_input(self):
        """The CSG bell, meshed on first use."""
        plan = self.plan
        if self.bell is None:
            with self.timer.step(f"bell: CSG volume {plan.resolution}^3 meshed"):
                self.bell = bell_object(plan.resolution, self.cols["input"])
                self.inputs.append(self.bell)
        return self.bell

    def bell_settings(self) -> dict:
        """The operator's settings for a bell weathered at the Fig. 10 radius (the directable scene's)."""
        return dict(radius=self.plan.iteration_radius, minerals=self.minerals, **self.grains, **self.common)

    def voxelised_bell(self) -> None:
        """Fig. 7c: the bell voxelised with its three-mineral solid texture (radius 0)."""
        plan, grains, common = self.plan, self.grains, self.common
        bell = self.bell_input()
        with self.timer.step(f"bell: voxelised with three minerals (radius 0, resolution {plan.resolution})"):
            self.results["bell"] = run_operator(
                bell, "Bell (voxelised, solid texture)", self.cols["bell"], radius=0.0, iterations=1,
                minerals=self.minerals, **grains, **common)

    def fig8(self) -> None:
        """Fig. 8: the opening with one radius for every mineral, and the weathering with their own radii."""
        plan, grains, common, weathering_minerals = self.plan, self.grains, self.common, self.minerals
        bell = self.bell_input()
        with self.timer.step(f"opening: radius {plan.opening_radius:g}"):
            self.results["opening"] = run_operator(
                bell, f"Bell opened (r {plan.opening_radius:g})", self.cols["fig8"], radius=plan.opening_radius,
                iterations=1, minerals=[{**m, "radius_scale": 1.0, "spread_scale": 0.0} for m in weathering_minerals],
                **grains, **common)
        with self.timer.step(f"weathering: radius {plan.opening_radius:g}, spread {plan.spread:g}"):
            self.results["weathering"] = run_operator(
                bell, f"Bell weathered (r {plan.opening_radius:g} ± {plan.spread:g})", self.cols["fig8"],
                radius=plan.opening_radius, iterations=1, minerals=weathering_minerals, **grains, **common)

    def fig10(self) -> None:
        """Fig. 10: the bell weathered k = 1 … iterations times."""
        plan, grains, common, weathering_minerals = self.plan, self.grains, self.common, self.minerals
        bell = self.bell_input()
        for k in range(1, plan.iterations + 1):
            with self.timer.step(f"iteration_{k}: weathered {k}x, radius {plan.iteration_radius:g}"):
                self.results[f"iteration_{k}"] = run_operator(
                    bell, f"Bell weathered {k}x (r {plan.iteration_radius:g})", self.cols["fig10"],
                    radius=plan.iteration_radius, iterations=k, minerals=weathering_minerals, **grains, **common)

    def doll(self) -> None:
        """Fig. 11: the doll voxelised in sandstone grains, then worn to a vestige of the face."""
        plan, timer, cols, notes, common, results = \
            self.plan, self.timer, self.cols, self.notes, self.common, self.results
        with timer.step("doll: Suzanne on neck, shoulders and socle"):
            doll = doll_object(cols["input"])
            self.inputs.append(doll)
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

    def castle(self) -> None:
        """Fig. 12: the wall voxelised in bricks and mortar, then weathered (the mortar with the larger SE)."""
        plan, timer, cols, common, results = self.plan, self.timer, self.cols, self.common, self.results
        with timer.step("castle: wall with window and crenels (CSG)"):
            castle, h = castle_object(plan, cols["input"])
            self.inputs.append(castle)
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

    def lay_out(self) -> None:
        """The results in rows in the .blend (each render frames its object alone), the inputs in front of
        them and out of the renders."""
        plan, results = self.plan, self.results
        rows = [(1.3, ["bell", "opening", "weathering"]),
                (1.3, [f"iteration_{k}" for k in range(1, plan.iterations + 1)]),
                (1.3, ["doll", "doll_weathered"]), (2.4, ["castle", "castle_weathered"]), (3.2, ["defaults"])]
        for r, (step, row) in enumerate(rows):
            for c, key in enumerate(row):
                if key in results:
                    results[key].location.x += step * c
                    results[key].location.y += 1.6 * r
        for n, obj in enumerate(self.inputs):
            obj.location.y -= 1.6
            obj.location.x += 3.0 * n
            obj.hide_render = True
