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
9. ``strata``     — bedding and runoff (``scripts/strata_scenes.py``, issue 24): a sandstone cliff with the
                    bedded sandstone cliff preset (strata, anisotropy 3 along the beds, two joint sets) beside
                    the same cliff with the ball, and a limestone block whose front face leans 65° under rain,
                    weathered 8 times with runoff 1 (rills) and without runoff; each measured (groove depth
                    along vs across the bedding; rill depth vs the faces between them) into timings.txt.

Everything runs through the operator's own function, ``operators.weather_stone.weather_objects`` (what
``bpy.ops.object.weather_stone`` runs, synchronously). Output (default ``out/paper``):
one PNG per scene/step, contact sheets, ``paper.blend`` with every result, and ``timings.txt`` (also printed
as ``step <name> <seconds> s`` lines). ``--quick`` is a small-grid, tiny-render version used by the tests.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # Blender's --python puts no folder on sys.path
import bootstrap  # noqa: E402  (first: the checkout's root and scripts/ on sys.path)

import blender_setup  # noqa: E402
import directed_scenes  # noqa: E402
import game_asset  # noqa: E402
import paper_pictures  # noqa: E402
import render as R  # noqa: E402
import strata_scenes  # noqa: E402
from blender_setup import ext  # noqa: E402
from paper_scenes import Paper, Plan  # noqa: E402

SCENES = ("defaults", "bell", "fig8", "fig10", "doll", "castle", "directed", "asset", "strata")
# Each scene's collection in the .blend, in the outliner's order.
COLLECTIONS = (("input", "Inputs (CSG)"), ("bell", "1 Bell (Fig. 7)"), ("fig8", "2 Opening vs weathering (Fig. 8)"),
               ("fig10", "3 Iterative weathering (Fig. 10)"), ("doll", "4 Ancient doll (Fig. 11)"),
               ("castle", "5 Castle wall (Fig. 12)"), ("defaults", "6 One-click defaults"),
               ("asset", "7 Game asset (baked, aging)"), ("directed", "8 Directable weathering"),
               ("strata", "9 Bedding and runoff (issue 24)"))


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


def parse_args(argv):
    parser = argparse.ArgumentParser(
        prog="main_job.py",
        description="Reproduce the paper's §4 experiments (bell, opening vs weathering, iterations, castle) "
                    "with the Stone Weathering operator and render them with Cycles.")
    parser.add_argument("--out", default=str(bootstrap.ROOT / "out" / "paper"),
                        help="output folder (default out/paper)")
    parser.add_argument("--quick", action="store_true", help="small grids and tiny renders (for the tests)")
    parser.add_argument("--size", type=int, help="render size in pixels (default 480; quick 96)")
    parser.add_argument("--samples", type=int, help="Cycles samples (default 24; quick 4)")
    parser.add_argument("--resolution", type=int, help="bell resolution (default 230, the paper's)")
    parser.add_argument("--no-render", action="store_true", help="skip the renders and contact sheets")
    parser.add_argument("--scenes", default=",".join(SCENES),
                        help=f"comma-separated subset of {','.join(SCENES)} (default: all)")
    return parser.parse_args(argv)


def plan_for(args) -> Plan:
    """The paper's sizes (or --quick's) with the command line's on top; --resolution scales the bell's radii."""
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
    return plan


def setup(plan: Plan, timer: Timer, notes: list):
    """A fresh scene with the extension enabled, Cycles, the stage and one collection a scene."""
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
        for key, label in COLLECTIONS:
            cols[key] = bpy.data.collections.new(label)
            scene.collection.children.link(cols[key])
    return scene, cols


def main(argv=None) -> int:
    args = parse_args(blender_setup.script_argv(sys.argv) if argv is None else argv)
    plan = plan_for(args)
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

    scene, cols = setup(plan, timer, notes)
    paper = Paper(plan, cols, timer, notes)
    if "defaults" in scenes:
        paper.defaults()
    if {"bell", "fig8", "fig10"} & set(scenes):
        paper.voxelised_bell()
    if "fig8" in scenes:
        paper.fig8()
    if "fig10" in scenes:
        paper.fig10()
    if "doll" in scenes:
        paper.doll()
    if "castle" in scenes:
        paper.castle()
    results, inputs = paper.results, paper.inputs

    extra_pictures = {}
    if "directed" in scenes:
        _, pictures, made = directed_scenes.run(
            ext, R, scene, plan, cols["directed"], cols["input"], renders, out, timer, notes, bell=paper.bell_input,
            bell_settings=paper.bell_settings(), results=results, render=not args.no_render)
        extra_pictures.update(pictures)
        inputs.extend(made)
    if "strata" in scenes:
        _, pictures, made = strata_scenes.run(ext, R, scene, plan, cols["strata"], cols["input"], renders, out,
                                              timer, notes, render=not args.no_render)
        extra_pictures.update(pictures)
        inputs.extend(made)
    if "asset" in scenes:
        extra_pictures.update(game_asset.run(ext, R, scene, plan, cols["asset"], renders, out, timer, notes,
                                             render=not args.no_render))
        inputs.append(bpy.data.objects["Column"])

    paper.lay_out()
    paper_pictures.dress(results, plan, notes)
    if not args.no_render:
        paper_pictures.render_all(scene, plan, results, renders, out, timer, extra=extra_pictures)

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


if __name__ == "__main__":
    code = main()
    if not hasattr(sys, "ps1") and "bpy" in sys.modules and getattr(sys.modules["bpy"].app, "background", False):
        sys.stdout.flush()
    sys.exit(code)
