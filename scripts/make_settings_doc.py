"""Write docs/settings.md, the reference of every setting, from core.schema (no Blender needed).

    python scripts/make_settings_doc.py [--check]

``--check`` writes nothing and exits 1 when docs/settings.md differs from what the schema gives
(tests/core/test_settings_doc.py runs the same comparison, so the reference cannot drift).
"""
from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # Blender's --python puts no folder on sys.path
import bootstrap  # noqa: E402  (first: the checkout's root and scripts/ on sys.path)

from command import options  # noqa: E402
from core import schema  # noqa: E402

ROOT = bootstrap.ROOT
DOC = ROOT / "docs" / "settings.md"

TYPES = {schema.INT: "whole number", schema.FLOAT: "number", schema.BOOL: "on/off", schema.ENUM: "choice",
         schema.STRING: "text", schema.VECTOR: "{size} numbers", schema.COLLECTION: "table",
         schema.OBJECT: "object"}


def _number(value) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _value(setting: schema.Setting, value) -> str:
    if setting.type == schema.BOOL:
        return "on" if value else "off"
    if setting.type == schema.COLLECTION:
        return "the default minerals"
    if setting.type == schema.VECTOR:
        return "(" + ", ".join(_number(v) for v in value) + ")"
    if setting.type == schema.OBJECT:
        return "none"
    if setting.type in (schema.STRING, schema.ENUM):
        return f"`{value}`" if value else "empty"
    return _number(value)


def _range(setting: schema.Setting) -> str:
    if setting.type not in (schema.INT, schema.FLOAT, schema.VECTOR):
        return ""
    low, high = setting.min, setting.max
    if low is None and high is None:
        text = "any"
    elif high is None:
        text = f"≥ {_number(low)}"
    elif low is None:
        text = f"≤ {_number(high)}"
    else:
        text = f"{_number(low)} – {_number(high)}"
    if setting.soft_min is not None or setting.soft_max is not None:
        soft_low = setting.soft_min if setting.soft_min is not None else low
        text += f" (slider {_number(soft_low)} – {_number(setting.soft_max)})" if setting.soft_max is not None \
            else f" (slider from {_number(soft_low)})"
    return text


def _option(setting: schema.Setting) -> str:
    if setting.command == schema.BLENDER_ONLY:
        return _cell(f"— (needs Blender: {setting.note})")
    if not setting.flag:
        return _cell(f"— ({setting.note})" if setting.note else "—")
    names = [setting.flag, *setting.aliases]
    if setting.type == schema.BOOL:
        text = " / ".join(f"`{n}`" for n in names) + f" / `--no-{setting.flag[2:]}`"
    elif setting.type == schema.ENUM:
        text = " ".join(f"`{n}`" for n in names) + " " + "\\|".join(i.lower() for i in setting.ids)
    elif setting.type == schema.VECTOR:
        text = f"`{setting.flag}` " + " ".join(setting.metavar)
    elif setting.type == schema.COLLECTION:
        text = f"`{setting.flag} {setting.metavar}` (repeat)"
    else:
        text = " ".join(f"`{n}`" for n in names)
    return text + (f"; {setting.note}" if setting.note else "")


def _cell(text: str) -> str:
    """Text safe in a Markdown table cell."""
    return text.replace("|", "\\|").replace("<", "&lt;").replace(">", "&gt;")


def _what(setting: schema.Setting) -> str:
    text = setting.description.rstrip(".") + "."
    if setting.items:
        text += " " + "; ".join(f"`{c.id}` {c.label}: {c.description}" for c in setting.items) + "."
    if setting.shown_for is not None:
        other, values = setting.shown_for
        text += f" Shown for {other} {', '.join(f'`{v}`' for v in values)}."
    if setting.refused_not_clamped:
        text += " The operator refuses a value outside the range (from a script) instead of clamping it."
    if setting.preset:
        text += " Set by a preset."
    return _cell(text)


def _table(settings) -> list[str]:
    lines = ["| Setting | Type | Default | Range | Panel | File command | What it does |",
             "|---|---|---|---|---|---|---|"]
    for s in settings:
        kind = TYPES[s.type].format(size=s.size)
        lines.append(f"| `{s.name}` | {kind} | {_value(s, s.default)} | {_range(s)} | {schema.SECTIONS[s.section]} "
                     f"| {_option(s)} | {_what(s)} |")
    return lines


def _own_options() -> list[str]:
    taken = {options.dest(s) for s in options.OPTION_SETTINGS}
    lines = ["| Option | What it does |", "|---|---|"]
    for action in options.build_parser()._actions:
        if not action.option_strings or action.dest in taken or action.dest == "help":
            continue
        metavar = f" {action.metavar}" if action.metavar else (" " + action.dest.upper() if action.nargs != 0 else "")
        lines.append(f"| `{', '.join(action.option_strings)}{metavar}` | {_cell(action.help)} |")
    return lines


def render() -> str:
    """docs/settings.md's text."""
    minerals = ", ".join(f"{m['name']} {m['lower']:g}–{m['upper']:g} (radius × {m['radius_scale']:g})"
                         for m in schema.DEFAULT_MINERALS)
    lines = [
        "# Settings reference",
        "",
        "<!-- Generated by scripts/make_settings_doc.py from core/schema.py; do not edit by hand. -->",
        "",
        "Every setting of Stone Weathering, from the one schema (`core/schema.py`) the operator's properties, the",
        "file command's options, the presets and this page are all made from. A setting has the same name",
        "everywhere:",
        "",
        "- the operator: `bpy.ops.object.weather_stone(radius=3.0, mode='CAVERNOUS')`;",
        "- the panel's scene settings: `bpy.context.scene.stone_weathering.radius = 3.0` (the operator takes",
        "  what a call leaves unset from there), and each result's record: `obj.stone_weathering.radius`;",
        "- scripts: `operators.weather_stone.weather_objects(context, objects, radius=3.0)`;",
        "- the file command and the batch manifest's columns: `--radius 3.0` (the name with dashes).",
        "",
        "Ranges are the hard limits (the panel's slider range in brackets); Blender clamps a value outside",
        "them, the file command refuses it. Panel names the section of the sidebar that shows the setting.",
        "",
        "## Weathering settings (operator, scene and record)",
        "",
        *_table(schema.WEATHER),
        "",
        f"An empty mineral table stands for the default one: {minerals}.",
        "",
        "## A row of the mineral table",
        "",
        "The file command takes a row as `--mineral NAME:LOWER:UPPER:RADIUS_SCALE[:SPREAD_SCALE[:R,G,B]]`;",
        "a script adds one with `settings.minerals.add()` and sets its fields.",
        "",
        *_table(schema.MINERAL),
        "",
        "## The scene's and the record's own",
        "",
        *_table(schema.SCENE),
        "",
        "## The file command's own settings",
        "",
        *_table(schema.COMMAND),
        "",
        "Its other options:",
        "",
        *_own_options(),
        "",
        "## Baking (Bake onto Original, `bpy.ops.object.weather_stone_bake`)",
        "",
        *_table(schema.BAKE),
        "",
        "## Add-on preferences",
        "",
        *_table(schema.PREFERENCES),
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    text = render()
    current = DOC.read_text(encoding="utf-8") if DOC.is_file() else None
    if "--check" in argv:
        if current != text:
            print("make_settings_doc: docs/settings.md is out of date (run scripts/make_settings_doc.py)",
                  file=sys.stderr)
            return 1
        print("make_settings_doc: up to date")
        return 0
    if current != text:
        DOC.write_text(text, encoding="utf-8")
        print(f"make_settings_doc: wrote {DOC.relative_to(ROOT)}")
    else:
        print("make_settings_doc: up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
