"""The file command's options, presets and settings, without Blender.

One module for both ways the file command runs: inside Blender (``operators/command_line.py``, Blender's
importers and the operator) and without it (``scripts/weather_file.py`` with trimesh, and the batch). It
holds the option parser, the operator properties' defaults and hard ranges (as ``operators/properties.py``
declares them: tests/blender/test_weather_file.py checks the two agree), the reading of preset files (the
``settings.<name> = <literal>`` lines the preset menu writes, parsed with ``ast``, never run) and the
translation of a complete set of values into ``WeatherSettings`` (the one
``operators.properties.weather_settings`` makes from a holder with the same values: tested for the defaults
and every shipped preset).

Values are operator property names. Blender stores float properties in single precision, so defaults and
preset values are rounded to it here as Blender rounds them; values given on the command line are passed
as given, as the operator receives them.

A new operator property the command should reach needs: its default and range in ``DEFAULTS`` /
``RANGES``, an option in ``build_parser`` and a line in ``operator_properties``, and its translation in
``weather_settings`` (beside ``operators.properties.weather_settings``'s).
"""
from __future__ import annotations

import argparse
import ast
import dataclasses
import math
import os
import struct
from pathlib import Path
from types import SimpleNamespace


# The engine is this package's sibling: `core` in a checkout (tests, scripts, the batch), the extension's
# own `core` inside Blender.
if "." in __package__:
    from ..core.settings import DEFAULT_MINERALS, MAX_RESOLUTION, MIN_TILE, MODES, MaterialSource, MineralSpec, WeatherSettings
else:
    from core.settings import DEFAULT_MINERALS, MAX_RESOLUTION, MIN_TILE, MODES, MaterialSource, MineralSpec, WeatherSettings

COMMAND = "stone_weathering"
FORMATS = (".obj", ".ply", ".stl", ".gltf", ".glb")
TEXTURED = (".obj", ".gltf", ".glb")
# Blender's OBJ and glTF importers turn these Y-up files to Z-up (and the exporters back); STL and PLY
# are read as they are. The world Blender voxelises is the converted one.
Y_UP = (".obj", ".gltf", ".glb")
MATERIALS = ("grains", "strata", "bricks", "noise", "image_stack")

EXIT_OK, EXIT_USAGE, EXIT_READ, EXIT_WEATHER, EXIT_WRITE = 0, 2, 3, 4, 5

# The shipped presets, beside the package's __init__ (where Blender's preset menu finds them too).
PRESET_FOLDER = Path(__file__).resolve().parent.parent / "presets" / "stone_weathering"


class Failure(Exception):
    """A refusal of the file command: an exit code and one line."""

    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code


def single(value):
    """`value` as Blender stores a float property: single precision (tuples element by element)."""
    if isinstance(value, (tuple, list)):
        return tuple(single(v) for v in value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return value
    return struct.unpack("<f", struct.pack("<f", float(value)))[0]


# Blender's limits for properties declared without min or max.
FLT_MAX = single(3.4028234663852886e38)
INT_MAX = 2**31 - 1
INT_MIN = -(2**31)

MINERAL_FIELDS = ("name", "lower", "upper", "radius_scale", "spread_scale", "colour")


def _mineral_row(spec: MineralSpec) -> dict:
    return {"name": spec.name, "lower": single(spec.lower), "upper": single(spec.upper),
            "radius_scale": single(spec.radius_scale), "spread_scale": single(spec.spread_scale),
            "colour": single(tuple(spec.colour))}


# operators/properties.py's defaults, in its order; floats as Blender stores them. A fresh scene's mineral
# table holds DEFAULT_MINERALS (properties.fill_minerals).
DEFAULTS = {
    "resolution": 128,
    "radius": single(4.0),
    "iterations": 1,
    "seed": 0,
    "keep_original": True,
    "material_source": "GRAINS",
    "scale": single(0.08),
    "normal": single((0.0, 0.0, 1.0)),
    "jitter": single(0.3),
    "brick_size": single((0.4, 0.2, 0.15)),
    "mortar": single(0.03),
    "bond_offset": single(0.5),
    "octaves": 4,
    "image_folder": "",
    "permute": False,
    "interpolate": False,
    "minerals": tuple(_mineral_row(m) for m in DEFAULT_MINERALS),
    "auto_correlation": True,
    "correlation_length": single(2.0),
    "smoothing": single(1.0),
    "drop_fragments": single(0.01),
    "target_faces": 0,
    # The directable settings (operators/properties.py's mode ... hollows). mask and exposure_object name
    # Blender data (a vertex group, an object): the trimesh path refuses them.
    "mode": "MORPHOLOGICAL",
    "steps": 30,
    "bubble_radius": single(4.0),
    "mask": "",
    "invert_mask": False,
    "exposure_strength": 0.0,
    "exposure_direction": single((0.0, 0.0, 1.0)),
    "exposure_object": "",
    "accessibility": False,
    "hollows": "NONE",
    "materials": "SOURCE",
    "sequence": False,
}
BLENDER_ONLY = ("mask", "exposure_object")
# Settings of the command that are no operator property: how a job is split, not what it makes (tiles give
# the dense result), so the Blender path leaves them to the operator.
COMMAND_ONLY = {"tile_size": 0}
MINERAL_DEFAULTS = {"name": "mineral", "lower": 0.0, "upper": 1.0, "radius_scale": 1.0,
                    "spread_scale": single(0.33), "colour": (0.5, 0.5, 0.5)}
ENUMS = {"material_source": tuple(m.upper() for m in MATERIALS), "materials": ("SOURCE", "MINERALS"),
         "mode": tuple(m.upper() for m in MODES), "hollows": ("NONE", "DARKEN", "MOSS")}

# (hard minimum, hard maximum) of the numeric properties, as Blender reports them (single precision).
RANGES = {
    "resolution": (8, MAX_RESOLUTION),
    "radius": (0.0, single(512.0)),
    "iterations": (1, 64),
    "seed": (0, INT_MAX),
    "scale": (single(1e-6), FLT_MAX),
    "normal": (-FLT_MAX, FLT_MAX),
    "jitter": (0.0, single(10.0)),
    "brick_size": (single(1e-6), FLT_MAX),
    "mortar": (0.0, FLT_MAX),
    "bond_offset": (0.0, 1.0),
    "octaves": (1, 12),
    "correlation_length": (0.0, FLT_MAX),
    "smoothing": (0.0, single(32.0)),
    "drop_fragments": (0.0, 1.0),
    "target_faces": (0, INT_MAX),
    "steps": (0, 10000),
    "bubble_radius": (1.0, single(128.0)),
    "exposure_strength": (0.0, 1.0),
    "exposure_direction": (-FLT_MAX, FLT_MAX),
    "tile_size": (0, INT_MAX),
}
MINERAL_RANGES = {
    "lower": (0.0, 1.0),
    "upper": (0.0, 1.0),
    "radius_scale": (0.0, single(100.0)),
    "spread_scale": (0.0, single(100.0)),
    "colour": (0.0, 1.0),
}


# ---------------------------------------------------------------------------------------- arguments

def _mineral(text: str) -> dict:
    """NAME:LOWER:UPPER:RADIUS_SCALE[:SPREAD_SCALE[:R,G,B]]"""
    parts = text.split(":")
    if not 4 <= len(parts) <= 6:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected NAME:LOWER:UPPER:RADIUS_SCALE[:SPREAD_SCALE[:R,G,B]]")
    try:
        # Unset spread and colour take core.MineralSpec's defaults.
        row = {"name": parts[0], "lower": float(parts[1]), "upper": float(parts[2]),
               "radius_scale": float(parts[3]), "spread_scale": 0.33, "colour": (0.5, 0.5, 0.5)}
        if len(parts) > 4:
            row["spread_scale"] = float(parts[4])
        if len(parts) > 5:
            rgb = tuple(float(c) for c in parts[5].split(","))
            if len(rgb) != 3:
                raise ValueError("colour needs three numbers")
            row["colour"] = rgb
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: {exc}") from None
    return row


class OneLineParser(argparse.ArgumentParser):
    """An option parser whose every error is one line (docs/main_job.md), exit 2; argparse's own would
    print the whole usage first. The file command's and the batch's."""

    def __init__(self, *args, synopsis: str = "INPUT OUTPUT [options]", **kwargs):
        super().__init__(*args, **kwargs)
        self.synopsis = synopsis

    def error(self, message):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}; usage: {self.prog} {self.synopsis} "
                              "(--help lists them)\n")


def build_parser(prog: str = COMMAND) -> argparse.ArgumentParser:
    p = OneLineParser(
        prog=prog,
        description="Weather every mesh of an OBJ/PLY/STL/glTF file with the Stone Weathering operator "
                    "and write the weathered meshes to a new file. Unset options take the operator's "
                    "defaults (or the preset's).",
        epilog="exit codes: 0 ok, 2 usage/paths, 3 unreadable or empty input, 4 weathering failed, "
               "5 output not written")
    p.add_argument("input", nargs="?", help="mesh file to read (.obj .ply .stl .gltf .glb)")
    p.add_argument("output", nargs="?", help="file to write (.obj .ply .stl .gltf .glb)")
    p.add_argument("--preset", help="weathering preset name (see --list-presets) or path to a preset .py")
    p.add_argument("--list-presets", action="store_true", help="print the available presets and exit")
    p.add_argument("--resolution", type=int, help="voxels along each object's longest axis")
    p.add_argument("--radius", type=float, help="averaged erosion radius in voxels (0: remesh only)")
    p.add_argument("--iterations", type=int, help="how many times weathering is applied")
    p.add_argument("--seed", type=int, help="random seed")
    p.add_argument("--material", choices=MATERIALS, help="material source (where the minerals sit)")
    p.add_argument("--scale", type=float, help="grain size / strata thickness / noise feature size (world units)")
    p.add_argument("--normal", type=float, nargs=3, metavar=("X", "Y", "Z"), help="strata normal")
    p.add_argument("--jitter", type=float, help="strata irregularity")
    p.add_argument("--brick-size", type=float, nargs=3, metavar=("L", "D", "H"), help="brick size (world units)")
    p.add_argument("--mortar", type=float, help="mortar joint width (world units)")
    p.add_argument("--bond-offset", type=float, help="course shift as a fraction of a brick")
    p.add_argument("--octaves", type=int, help="noise octaves")
    p.add_argument("--image-folder", help="folder of slice images (material image_stack)")
    p.add_argument("--permute", action=argparse.BooleanOptionalAction, default=None,
                   help="randomly permute each image slice's pixels")
    p.add_argument("--mineral", type=_mineral, action="append", metavar="NAME:LO:HI:RADIUS[:SPREAD[:R,G,B]]",
                   help="a mineral row (repeat for a table); radius and spread relative to --radius")
    p.add_argument("--correlation-length", type=float,
                   help="size of the perturbation's blobs in voxels (default: follow the material)")
    p.add_argument("--smoothing", type=float, help="Gaussian smoothing of the result in voxels")
    p.add_argument("--drop-fragments", type=float,
                   help="remove broken-off pieces under this fraction of their stone (0 keeps all)")
    p.add_argument("--target-faces", type=int,
                   help="reduce each result to about this many faces (0 keeps all; needs Blender)")
    p.add_argument("--sequence", action="store_true",
                   help="write every iteration 1 … N, each to OUTPUT's name with _1 … _N (one weathering pass)")
    p.add_argument("--bake", type=int, metavar="SIZE",
                   help="bake each result onto a copy of its source (normal, occlusion, colour and depth maps "
                        "SIZE px square, in OUTPUT's folder under <name>_maps/) and write that low-poly with its "
                        "maps instead (.obj .gltf .glb; needs Blender)")
    p.add_argument("--tile-size", type=int, metavar="VOXELS",
                   help="voxels along a tile's edge (0: automatic, dense while the job fits in memory and the stone "
                        "fills its grid); the "
                        "result is the same, only memory and time change")
    p.add_argument("--workers", type=int, metavar="N",
                   help="without Blender: run each mesh's tiles on N worker processes (default: threads here)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="without Blender: run each mesh's tiles on a Dask cluster (tcp://host:8786)")
    p.add_argument("--no-blender", action="store_true",
                   help="scripts/weather_file.py: read and write with trimesh even where bpy imports")
    # Hook: the directable options (--mode, --mask, --exposure ...) go here, with a line each in
    # operator_properties; their defaults, ranges and translation are below already.
    p.add_argument("--quiet", action="store_true", help="only print errors")
    return p


def parse_args(argv, prog: str = COMMAND):
    parser = build_parser(prog)
    args = parser.parse_args(argv)
    if not args.list_presets and (args.input is None or args.output is None):
        parser.error("INPUT and OUTPUT are required")
    return args


def check_executor_options(args) -> None:
    if args.workers is not None and args.workers < 1:
        raise Failure(EXIT_USAGE, f"--workers must be a whole number ≥ 1, got {args.workers}")
    if args.workers is not None and args.scheduler:
        raise Failure(EXIT_USAGE, "give --workers or --scheduler, not both")


def refuse_executor_options(args) -> None:
    """Inside Blender the operator runs each job itself: the executor options are the trimesh path's."""
    given = [o for o, v in (("--workers", args.workers is not None), ("--scheduler", args.scheduler),
                            ("--no-blender", args.no_blender)) if v]
    if given:
        raise Failure(EXIT_USAGE, f"{' and '.join(given)}: only without Blender (python scripts/weather_file.py "
                                  "--no-blender ..., or a Python without bpy)")


def operator_properties(args) -> dict:
    """The operator keywords the command line set; everything else stays the defaults (or the preset's)."""
    props = {}
    for name in ("resolution", "radius", "iterations", "seed", "scale", "jitter", "mortar", "bond_offset",
                 "octaves", "smoothing", "drop_fragments", "target_faces", "permute"):
        value = getattr(args, name)
        if value is not None:
            props[name] = value
    if args.material:
        props["material_source"] = args.material.upper()
    if args.normal:
        props["normal"] = tuple(args.normal)
    if args.brick_size:
        props["brick_size"] = tuple(args.brick_size)
    if args.image_folder:
        props["image_folder"] = os.path.abspath(args.image_folder)
    if args.mineral:
        props["minerals"] = args.mineral
    if args.correlation_length is not None:
        props["auto_correlation"] = False
        props["correlation_length"] = args.correlation_length
    if args.sequence:
        props["sequence"] = True
    if args.tile_size is not None:
        props["tile_size"] = args.tile_size
    props["keep_original"] = True
    return props


def check_ranges(props: dict) -> None:
    """Refuse values outside the range the operator's property allows, naming the option.

    In Blender a property clamps what it is given without a word; the command builds its settings without
    one, so `--resolution 1` must be refused here rather than become some other number.
    """
    for name, value in props.items():
        if name in RANGES:
            whole = isinstance(DEFAULTS.get(name, COMMAND_ONLY.get(name)), int)
            _check_range(f"--{name.replace('_', '-')}", RANGES[name], whole, value)
    tile = props.get("tile_size", 0)
    if 0 < tile < MIN_TILE:
        # Not one interval: 0 asks for the automatic choice, a tile smaller than MIN_TILE is the pipeline's
        # refusal, which would otherwise come only once the file is read.
        raise Failure(EXIT_USAGE, f"--tile-size must be 0 (automatic) or a whole number ≥ {MIN_TILE}, "
                                  f"got {tile}")
    for row in props.get("minerals", ()):
        for field, shown in (("lower", "LOWER"), ("upper", "UPPER"), ("radius_scale", "RADIUS_SCALE"),
                             ("spread_scale", "SPREAD_SCALE"), ("colour", "R,G,B")):
            _check_range(f"--mineral {row['name']}: {shown}", MINERAL_RANGES[field], False, row[field])


def _check_range(option: str, limits, whole: bool, value) -> None:
    values = tuple(value) if isinstance(value, (tuple, list)) else (value,)
    low, high = limits
    if all(math.isfinite(v) and low <= v <= high for v in values):
        return
    if high >= (INT_MAX if whole else FLT_MAX):
        allowed = f"≥ {low:g}"
    else:
        allowed = f"from {low:g} to {high:g}"
    noun = ("whole number" if whole else "number") if len(values) == 1 else \
        f"{len(values)} {'whole numbers' if whole else 'numbers'}"
    article = "a " if len(values) == 1 else ""
    raise Failure(EXIT_USAGE, f"{option} must be {article}{noun} {allowed}, got {' '.join(f'{v:g}' for v in values)}")


def check_paths(args) -> tuple[Path, Path]:
    # Path("") is ".", which would be refused as a file without an extension.
    for what, given in (("INPUT", args.input), ("OUTPUT", args.output)):
        if not given.strip():
            raise Failure(EXIT_USAGE, f"{what} is empty; give a mesh file ({' '.join(FORMATS)})")
    src, dst = Path(args.input), Path(args.output)
    if src.suffix.lower() not in FORMATS:
        raise Failure(EXIT_USAGE, f"input {src}: unknown extension {src.suffix or '(none)'!r}; "
                                  f"expected one of {' '.join(FORMATS)}")
    if dst.suffix.lower() not in FORMATS:
        raise Failure(EXIT_USAGE, f"output {dst}: unknown extension {dst.suffix or '(none)'!r}; "
                                  f"expected one of {' '.join(FORMATS)}")
    if not src.exists():
        raise Failure(EXIT_USAGE, f"input {src}: no such file")
    if not src.is_file():
        raise Failure(EXIT_USAGE, f"input {src}: not a file")
    if not os.access(src, os.R_OK):
        raise Failure(EXIT_USAGE, f"input {src}: not readable (permissions)")
    if src.stat().st_size == 0:
        raise Failure(EXIT_READ, f"input {src}: the file is empty")
    if dst.exists() and dst.is_dir():
        raise Failure(EXIT_USAGE, f"output {dst}: is a folder; give a file name")
    parent = dst.resolve().parent
    if not parent.is_dir():
        raise Failure(EXIT_USAGE, f"output {dst}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise Failure(EXIT_USAGE, f"output {dst}: folder {parent} is not writable")
    if src.resolve() == dst.resolve():
        raise Failure(EXIT_USAGE, f"output {dst} is the input; write to a new file")
    return src.resolve(), dst.resolve()


def check_bake_option(args, dst: Path) -> None:
    if args.bake is None:
        return
    if args.bake < 8 or args.bake > 16384:
        raise Failure(EXIT_USAGE, f"--bake {args.bake}: the map size must be from 8 to 16384 pixels")
    if dst.suffix.lower() not in TEXTURED:
        raise Failure(EXIT_USAGE, f"output {dst}: --bake writes maps, which {dst.suffix} cannot carry; "
                                  f"write {' '.join(TEXTURED)}")


def sequence_paths(dst: Path, iterations: int) -> list[Path]:
    """Where --sequence writes step k (1 … iterations): OUTPUT's name with _k."""
    return [dst.with_name(f"{dst.stem}_{k}{dst.suffix}") for k in range(1, int(iterations) + 1)]


def check_outputs(src: Path, dst: Path, values: dict) -> None:
    """Refuse a --sequence whose step file is the input (check_paths compares OUTPUT itself): the step
    would replace the file it was made from. Needs the resolved values (a preset may set the iterations)."""
    if not values.get("sequence"):
        return
    for k, path in enumerate(sequence_paths(dst, values["iterations"]), start=1):
        if path.resolve() == src.resolve():
            raise Failure(EXIT_USAGE, f"output {dst}: --sequence would write step {k} to {path}, which is the "
                                      "input; write to a new name")


# ------------------------------------------------------------------------------------------ presets

def preset_folders(extra=()) -> list[Path]:
    """The shipped presets' folder, then any others (Blender's user preset folders, on its path)."""
    folders = [PRESET_FOLDER]
    for folder in extra:
        if Path(folder).resolve() not in [f.resolve() for f in folders]:
            folders.append(Path(folder))
    return folders


def find_preset(name: str, folders=None) -> Path:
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
            values[name] = _stored(DEFAULTS[name], value, lambda why: refuse(node, f"{name}: {why}"))
            if name in ENUMS and values[name] not in ENUMS[name]:
                refuse(node, f"{name}: {value!r} is not one of {', '.join(ENUMS[name])}")
        elif owner == "mineral" and row is not None:
            if name not in MINERAL_DEFAULTS:
                refuse(node, f"unknown mineral field {name!r}")
            row[name] = _stored(MINERAL_DEFAULTS[name], value, lambda why: refuse(node, f"mineral.{name}: {why}"))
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


def _stored(default, value, refuse):
    """`value` as the property of `default`'s type stores it, or refuse(why) as Blender would raise."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            refuse(f"expected True or False, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            refuse(f"expected a whole number, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            refuse(f"expected a number, got {value!r}")
        return single(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            refuse(f"expected text, got {value!r}")
        return value
    if isinstance(default, tuple):
        if not (isinstance(value, (tuple, list)) and len(value) == len(default)
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
            refuse(f"expected {len(default)} numbers, got {value!r}")
        return single(tuple(value))
    refuse(f"cannot be set to {value!r}")


# ----------------------------------------------------------------------------------------- settings

def resolve(props: dict | None = None, preset: dict | None = None) -> dict:
    """Every setting: the defaults, the preset's on top, the command line's (`props`) on top of those."""
    values = dict(DEFAULTS)
    values.update(preset or {})
    values.update(props or {})
    values["minerals"] = tuple(dict(row) for row in values["minerals"])
    return values


def holder(values: dict) -> SimpleNamespace:
    """`values` with attribute access, like ``operators.properties.settings_holder`` gives the operator."""
    plain = dict(values)
    plain["minerals"] = [SimpleNamespace(**row) for row in values["minerals"]]
    return SimpleNamespace(**plain)


def weather_settings(values: dict, images=None) -> WeatherSettings:
    """The core settings a complete set of values describes (the command line's, with its tile size)."""
    settings = settings_from_holder(holder(values), images)
    if "tile_size" in values:
        settings = dataclasses.replace(settings, tile_size=int(values["tile_size"]))
    return settings


def settings_from_holder(props, images=None) -> WeatherSettings:
    """The core settings any holder of the operator's settings describes (attribute access: the operator,
    the scene's or a result's record, :func:`holder`); the one translation both the file command and
    ``operators.properties.weather_settings`` use.

    The mask (a vertex group or attribute) and a weather object are Blender data: the Blender path reads
    them (operators.inputs), the trimesh path refuses them (scripts/weather_file.py).
    """
    material = MaterialSource(
        kind=props.material_source.lower(),
        scale=float(props.scale),
        normal=tuple(float(v) for v in props.normal),
        jitter=float(props.jitter),
        brick_size=tuple(float(v) for v in props.brick_size),
        mortar=float(props.mortar),
        bond_offset=float(props.bond_offset),
        octaves=int(props.octaves),
        images=images,
        permute=bool(props.permute),
        interpolate=bool(props.interpolate),
    )
    minerals = tuple(
        MineralSpec(m.name, float(m.lower), float(m.upper), float(m.radius_scale),
                             float(m.spread_scale), tuple(float(c) for c in m.colour))
        for m in props.minerals) or DEFAULT_MINERALS
    return WeatherSettings(
        resolution=int(props.resolution),
        radius=float(props.radius),
        iterations=int(props.iterations),
        seed=int(props.seed),
        minerals=minerals,
        material=material,
        correlation_length=None if props.auto_correlation else float(props.correlation_length),
        smoothing=float(props.smoothing),
        drop_fragments=float(props.drop_fragments),
        keep_steps=bool(props.sequence),
        mode=props.mode.lower(),
        steps=int(props.steps),
        bubble_radius=float(props.bubble_radius),
        exposure_direction=tuple(float(v) for v in props.exposure_direction),
        exposure_strength=float(props.exposure_strength),
        invert_mask=bool(props.invert_mask),
        # The material's hollows read the attribute: asking for them asks for it.
        accessibility=bool(props.accessibility) or props.hollows != 'NONE',
    )


def first_line(exc) -> str:
    text = str(exc).strip()
    for prefix in ("Error: ", "RuntimeError: "):
        text = text.replace(prefix, "")
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return lines[0] if lines else type(exc).__name__


