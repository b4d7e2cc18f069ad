"""Preset files read without Blender: where they are, which there are, and the settings one sets.

A preset is the preset menu's Python (``operators.presets`` writes it): read here with ``ast``, never run,
so a preset means the same with and without Blender.
"""
from __future__ import annotations

import ast
from pathlib import Path

from .engine import schema
from .refusals import EXIT_USAGE, Failure, first_line
from .values import DEFAULTS, ENUMS, MINERAL_DEFAULTS, single


# The shipped presets, beside the package's __init__ (where Blender's preset menu finds them too).
PRESET_FOLDER = Path(__file__).resolve().parent.parent / "presets" / "stone_weathering"


def preset_folders(extra=()) -> list[Path]:
    """The shipped presets' folder, then any others (Blender's user preset folders, on its path)."""
    folders = [PRESET_FOLDER]
    for folder in extra:
        if Path(folder).resolve() not in [f.resolve() for f in folders]:
            folders.append(Path(folder))
    return folders


def find_preset(name: str, folders=None) -> Path:
    """The preset file `name` (a path to a .py, or a preset's name in any case, spaces for underscores)."""
    candidate = Path(name)
    if candidate.suffix == ".py" and candidate.is_file():
        return candidate
    known = {}
    for folder in folders or preset_folders():
        for entry in sorted(Path(folder).glob("*.py")):
            known.setdefault(entry.stem.lower(), entry)
    key = name.lower().replace(" ", "_")
    for k in (key, name.lower()):
        if k in known:
            return known[k]
    names = ", ".join(sorted(known)) or "none installed"
    raise Failure(EXIT_USAGE, f"preset {name!r} not found; available: {names}")


def list_presets(folders=None) -> list[str]:
    """The names of the presets in `folders` (the shipped ones by default), sorted."""
    names = set()
    for folder in folders or preset_folders():
        names.update(p.stem for p in Path(folder).glob("*.py"))
    return sorted(names)


def read_preset(path: Path) -> dict:
    """The settings a preset file sets, read without running it.

    A preset is the preset menu's Python: ``settings.<name> = <literal>`` lines, then the mineral table as
    ``settings.minerals.clear()`` and, per row, ``mineral = settings.minerals.add()`` with
    ``mineral.<field> = <literal>`` lines. Anything else is refused, so a preset means the same with and
    without Blender. Floats come back in single precision, as Blender would store them.
    """
    path = Path(path)
    try:
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    except (OSError, UnicodeDecodeError, SyntaxError, ValueError) as exc:
        raise Failure(EXIT_USAGE, f"preset {path}: could not be applied: {first_line(exc)}") from None

    def refuse(node, why):
        raise Failure(EXIT_USAGE, f"preset {path}: could not be applied: line {node.lineno}: {why}")

    values: dict = {}
    rows = None
    row = None
    for node in tree.body:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            continue
        if isinstance(node, ast.Expr) and _is_call(node.value, "settings.minerals.clear"):
            rows, row = [], None
            continue
        if not (isinstance(node, ast.Assign) and len(node.targets) == 1):
            refuse(node, "not a settings line")
        target = node.targets[0]
        if isinstance(target, ast.Name) and target.id == "settings":
            continue  # settings = bpy.context.scene.stone_weathering
        if isinstance(target, ast.Name) and target.id == "mineral" and _is_call(node.value, "settings.minerals.add"):
            if rows is None:  # added without clearing: after the table the scene already has
                rows = [dict(r) for r in DEFAULTS["minerals"]]
            row = dict(MINERAL_DEFAULTS)
            rows.append(row)
            continue
        if not (isinstance(target, ast.Attribute) and isinstance(target.value, ast.Name)):
            refuse(node, "not a settings line")
        try:
            value = ast.literal_eval(node.value)
        except ValueError:
            refuse(node, f"{target.value.id}.{target.attr} is not set to a plain value")
        owner, name = target.value.id, target.attr
        if owner == "settings":
            if name == "active_mineral_index":  # which row the list shows: nothing to weather with
                continue
            if name not in DEFAULTS or name == "minerals":
                refuse(node, f"unknown setting {name!r}")
            values[name] = _stored(schema.setting(name), value, lambda why: refuse(node, f"{name}: {why}"))
            if name in ENUMS and values[name] not in ENUMS[name]:
                refuse(node, f"{name}: {value!r} is not one of {', '.join(ENUMS[name])}")
        elif owner == "mineral" and row is not None:
            if name not in MINERAL_DEFAULTS:
                refuse(node, f"unknown mineral field {name!r}")
            row[name] = _stored(schema.mineral_field(name), value,
                                lambda why: refuse(node, f"mineral.{name}: {why}"))
        else:
            refuse(node, "not a settings line")
    if rows is not None:
        values["minerals"] = tuple(rows)
    return values


def _is_call(node, dotted: str) -> bool:
    if not (isinstance(node, ast.Call) and not node.args and not node.keywords):
        return False
    parts, func = [], node.func
    while isinstance(func, ast.Attribute):
        parts.append(func.attr)
        func = func.value
    return isinstance(func, ast.Name) and ".".join([func.id, *reversed(parts)]) == dotted


def _stored(setting, value, refuse):
    """`value` as `setting`'s property stores it, or refuse(why) as Blender would raise."""
    kind = setting.type
    if kind == schema.BOOL:
        if not isinstance(value, bool):
            refuse(f"expected True or False, got {value!r}")
        return value
    if kind == schema.INT:
        if isinstance(value, bool) or not isinstance(value, int):
            refuse(f"expected a whole number, got {value!r}")
        return value
    if kind == schema.FLOAT:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            refuse(f"expected a number, got {value!r}")
        return single(value)
    if kind in (schema.STRING, schema.ENUM):
        if not isinstance(value, str):
            refuse(f"expected text, got {value!r}")
        return value
    if kind == schema.VECTOR:
        if not (isinstance(value, (tuple, list)) and len(value) == setting.size
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
            refuse(f"expected {setting.size} numbers, got {value!r}")
        return single(tuple(value))
    refuse(f"cannot be set to {value!r}")
