"""The paper's pictures: the results in render materials, one Cycles render per result (the castle also as a
close-up), and the contact sheets of Figs. 7-8, 10, 11 and 12 and of everything."""
from __future__ import annotations

from pathlib import Path

import render as R
from paper_scenes import Plan, stats_line


def dress(results: dict, plan: Plan, notes: list) -> None:
    """Each result in its render material (the one-click result keeps the operator's), smooth-shaded, and
    its size and depth in `notes`."""
    voxel = 1.0 / plan.resolution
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


def render_all(scene, plan: Plan, results: dict, renders: Path, out: Path, timer, extra=None) -> None:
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
