"""Write the shipped presets (presets/stone_weathering/*.py) from one table, with Add Preset's own writer.

    .venv-bpy53/bin/python scripts/make_presets.py [--check]
    blender --background --python scripts/make_presets.py -- [--check]

Each preset starts from the settings' defaults, takes its row of PRESETS on top and is written by
``operators.presets.preset_text``, so a shipped preset sets exactly what a saved one does: the settings
core.schema marks as a preset's (``Setting.preset``; a setting added later is written too, instead of
keeping whatever the artist had before). A row may set only those. ``--check`` writes nothing and
exits 1 when a shipped file differs from what the table gives.
"""
from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # Blender's --python puts no folder on sys.path
import bootstrap  # noqa: E402  (first: the checkout's root and scripts/ on sys.path)

import blender_setup  # noqa: E402

PRESET_DIR = bootstrap.ROOT / "presets" / "stone_weathering"

# Per preset: the settings that differ from the defaults, and the mineral table as
# (name, lower, upper, radius ×, spread ×, colour).
PRESETS = {
    "sandstone": dict(
        material_source='STRATA', jitter=0.45, smoothing=1.2, radius=5.0, iterations=2,
        minerals=[
            ("quartz", 0.0, 0.35, 0.9, 0.3, (0.76, 0.62, 0.42)),
            ("cemented sand", 0.35, 0.75, 1.0, 0.4, (0.7, 0.52, 0.33)),
            ("clay band", 0.75, 1.0, 1.8, 0.5, (0.58, 0.38, 0.22)),
        ]),
    "granite": dict(
        material_source='GRAINS', smoothing=0.8, radius=3.0, iterations=1,
        minerals=[
            ("quartz", 0.0, 0.4, 1.0, 0.2, (0.8, 0.78, 0.75)),
            ("feldspar", 0.4, 0.8, 1.15, 0.33, (0.72, 0.55, 0.5)),
            ("mica", 0.8, 1.0, 1.7, 0.4, (0.08, 0.08, 0.09)),
        ]),
    "marble": dict(
        material_source='NOISE', scale=0.3, octaves=5, smoothing=1.5, radius=4.0, iterations=2,
        minerals=[
            ("calcite", 0.0, 0.6, 0.9, 0.25, (0.88, 0.87, 0.84)),
            ("grey vein", 0.6, 0.85, 1.2, 0.3, (0.55, 0.56, 0.58)),
            ("dark vein", 0.85, 1.0, 1.6, 0.35, (0.22, 0.23, 0.25)),
        ]),
    "limestone": dict(
        material_source='STRATA', scale=0.12, jitter=0.25, smoothing=1.0, radius=6.0, iterations=3,
        minerals=[
            ("micrite", 0.0, 0.5, 0.8, 0.33, (0.8, 0.77, 0.68)),
            ("shelly bed", 0.5, 0.85, 1.1, 0.4, (0.72, 0.68, 0.58)),
            ("marl parting", 0.85, 1.0, 2.0, 0.5, (0.55, 0.52, 0.45)),
        ]),
    "brick_wall": dict(
        material_source='BRICKS', brick_size=(0.22, 0.105, 0.065), mortar=0.01, smoothing=0.8, radius=3.0,
        iterations=2,
        minerals=[
            ("mortar", 0.0, 0.2, 2.5, 0.5, (0.62, 0.6, 0.55)),
            ("hard brick", 0.2, 0.7, 0.9, 0.25, (0.45, 0.16, 0.1)),
            ("soft brick", 0.7, 1.0, 1.3, 0.4, (0.55, 0.24, 0.14)),
        ]),
    # Bedded rock under wind and spray from the sea (−X, a little from above): the seaward faces wear back
    # along the soft beds, the landward side stays sharp.
    "sea_cliff": dict(
        material_source='STRATA', scale=0.1, jitter=0.35, smoothing=1.0, radius=5.0, iterations=3,
        exposure_strength=0.9, exposure_direction=(-0.96, 0.0, 0.28),
        minerals=[
            ("sandstone", 0.0, 0.5, 0.8, 0.3, (0.62, 0.55, 0.45)),
            ("siltstone", 0.5, 0.8, 1.2, 0.4, (0.48, 0.44, 0.38)),
            ("shale", 0.8, 1.0, 2.2, 0.5, (0.3, 0.29, 0.28)),
        ]),
    # Honeycombed desert sandstone (Jones et al. 2010): cavernous weathering hollows out what is already
    # hollow; the iron-hard crust resists, the friable grains go.
    "desert_tafoni": dict(
        mode='CAVERNOUS', steps=40, bubble_radius=5.0, material_source='GRAINS', scale=0.06, smoothing=1.0,
        radius=4.0, iterations=1,
        minerals=[
            ("iron crust", 0.0, 0.25, 0.7, 0.2, (0.62, 0.36, 0.2)),
            ("sandstone", 0.25, 0.8, 1.0, 0.3, (0.8, 0.6, 0.4)),
            ("friable sand", 0.8, 1.0, 1.6, 0.4, (0.86, 0.7, 0.5)),
        ]),
    # Bedded sandstone in a cliff (issue 24): the weathering reaches three times farther along the beds than
    # across them, so the clay bands cut back into grooves under hard ledges.
    "bedded_sandstone_cliff": dict(
        material_source='STRATA', scale=0.1, jitter=0.3, smoothing=1.0, radius=5.0, iterations=2,
        anisotropy=3.0, bedding_source='STRATA', joint_sets=2, joint_spacing=0.6, joint_width=0.03,
        joint_jitter=0.3, joint_value=0.9,
        minerals=[
            ("quartz", 0.0, 0.35, 0.9, 0.3, (0.76, 0.62, 0.42)),
            ("cemented sand", 0.35, 0.75, 1.0, 0.4, (0.7, 0.52, 0.33)),
            ("clay band", 0.75, 1.0, 2.0, 0.5, (0.58, 0.38, 0.22)),
        ]),
    # A limestone block under rain (issue 24): the rain runs off the top and down the faces, and the stone
    # wears where the water runs; undersides beyond the drip lines stay crisp.
    # Rills need a limestone that dissolves wherever water runs (every SE larger than the averaged one, so a
    # flat face under running water recedes) and several passes, each reading the water on the last one's
    # surface: the main job's leaning limestone face (scripts/strata_scenes.py).
    "limestone_under_runoff": dict(
        material_source='NOISE', scale=0.15, octaves=4, smoothing=1.0, radius=2.0, iterations=8,
        exposure_direction=(0.0, 0.0, 1.0), runoff=1.0,
        minerals=[
            ("micrite", 0.0, 0.5, 1.6, 0.5, (0.8, 0.77, 0.68)),
            ("shelly bed", 0.5, 0.85, 1.7, 0.5, (0.72, 0.68, 0.58)),
            ("marl parting", 0.85, 1.0, 2.0, 0.5, (0.55, 0.52, 0.45)),
        ]),
}


def preset_texts() -> dict[str, str]:
    """Each shipped preset's file text, written from PRESETS on a scratch scene (the open scenes keep
    their settings)."""
    import bpy

    ext = blender_setup.extension_module()
    presets = ext.operators.presets
    schema = ext.core.schema
    for name, row in PRESETS.items():
        stray = sorted(set(row) - {*schema.preset_names(), "minerals"})
        if stray:
            raise SystemExit(f"make_presets: {name} sets {', '.join(stray)}, which no preset sets (core.schema)")
    scene = bpy.data.scenes.new("make_presets scratch")
    try:
        settings = scene.stone_weathering
        texts = {}
        for name, row in PRESETS.items():
            for setting in presets.PRESET_NAMES:
                settings.property_unset(setting)
            settings.minerals.clear()
            for setting, value in row.items():
                if setting != "minerals":
                    setattr(settings, setting, value)
            for fields in row["minerals"]:
                mineral = settings.minerals.add()
                for field, value in zip(schema.MINERAL_FIELDS, fields):
                    setattr(mineral, field, value)
            texts[name] = presets.preset_text(settings)
        return texts
    finally:
        bpy.data.scenes.remove(scene)


def main(argv: list[str]) -> int:
    check = "--check" in argv
    stale = []
    for name, text in preset_texts().items():
        path = PRESET_DIR / f"{name}.py"
        if path.is_file() and path.read_text(encoding="utf-8") == text:
            continue
        stale.append(path.name)
        if not check:
            path.write_text(text, encoding="utf-8")
    if check and stale:
        print(f"make_presets: out of date: {', '.join(stale)} (run scripts/make_presets.py)", file=sys.stderr)
        return 1
    print(f"make_presets: {'wrote ' + ', '.join(stale) if stale and not check else 'up to date'}")
    return 0


if __name__ == "__main__":
    sys.exit(main(blender_setup.script_argv(sys.argv)))
