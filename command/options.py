"""The file command's arguments: its options (one per core.schema setting the command takes, with the
setting's name: ``--name-with-dashes``), the operator keywords they set and the checks of paths and ranges.

One module for both ways the file command runs: inside Blender (``operators/command_line.py``, Blender's
importers and the operator) and without it (``scripts/weather_file.py`` with trimesh, and the batch, whose
manifest columns are these options). What they share besides the arguments is this package's too and is
re-exported here, so a script imports one module: the exit codes (``command.refusals``), the defaults,
ranges and translation into settings (``command.values``) and the presets (``command.presets``).
"""
from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from .engine import MIN_TILE, schema
from .presets import PRESET_FOLDER, find_preset, list_presets, preset_folders, read_preset  # noqa: F401
from .refusals import EXIT_OK, EXIT_READ, EXIT_USAGE, EXIT_WEATHER, EXIT_WRITE, Failure, first_line  # noqa: F401
from .values import (  # noqa: F401  (re-exported: the front end's one import)
    BLENDER_ONLY,
    COMMAND_ONLY,
    DEFAULTS,
    ENUMS,
    FLT_MAX,
    INT_MAX,
    MATERIALS,
    MINERAL_DEFAULTS,
    MINERAL_RANGES,
    RANGES,
    holder,
    resolve,
    settings_from_holder,
    single,
    weather_settings,
)


COMMAND = "stone_weathering"
FORMATS = (".obj", ".ply", ".stl", ".gltf", ".glb")
TEXTURED = (".obj", ".gltf", ".glb")
# Blender's OBJ and glTF importers turn these Y-up files to Z-up (and the exporters back); STL and PLY
# are read as they are. The world Blender voxelises is the converted one.
Y_UP = (".obj", ".gltf", ".glb")

# The settings the command takes, each with its option: the operator's and the command's own.
OPTION_SETTINGS = tuple(s for s in (*schema.WEATHER, *schema.COMMAND) if s.flag)


# ---------------------------------------------------------------------------------------- arguments

def _mineral(text: str) -> dict:
    """NAME:LOWER:UPPER:RADIUS_SCALE[:SPREAD_SCALE[:R,G,B]]"""
    parts = text.split(":")
    if not 4 <= len(parts) <= 6:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected NAME:LOWER:UPPER:RADIUS_SCALE[:SPREAD_SCALE[:R,G,B]]")
    try:
        # Unset spread and colour take the mineral table's defaults (core.schema.MINERAL).
        row = {"name": parts[0], "lower": float(parts[1]), "upper": float(parts[2]),
               "radius_scale": float(parts[3]), "spread_scale": schema.mineral_field("spread_scale").default,
               "colour": schema.mineral_field("colour").default}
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


def dest(setting: schema.Setting) -> str:
    """The argparse destination of a setting's option (the option's name with underscores: a manifest column)."""
    return setting.flag[2:].replace("-", "_")


def add_setting_option(parser: argparse.ArgumentParser, setting: schema.Setting) -> None:
    """The option of one schema setting: its type, choices and help from the schema."""
    kind, names = setting.type, (setting.flag, *setting.aliases)
    extra = {"metavar": setting.metavar} if setting.metavar else {}
    text = setting.help or setting.description
    if kind == schema.BOOL:
        parser.add_argument(*names, dest=dest(setting), action=argparse.BooleanOptionalAction, default=None,
                            help=text)
    elif kind == schema.ENUM:
        # Lower case as the option, upper case as the property; either is accepted.
        parser.add_argument(*names, dest=dest(setting), type=str.lower, choices=[i.lower() for i in setting.ids],
                            help=text)
    elif kind == schema.COLLECTION:
        parser.add_argument(*names, dest=dest(setting), type=_mineral, action="append", help=text, **extra)
    elif kind == schema.VECTOR:
        parser.add_argument(*names, dest=dest(setting), type=float, nargs=setting.size, help=text, **extra)
    else:
        number = {schema.INT: int, schema.FLOAT: float, schema.STRING: str}[kind]
        parser.add_argument(*names, dest=dest(setting), type=number, help=text, **extra)


def build_parser(prog: str = COMMAND) -> argparse.ArgumentParser:
    """The command's options: its own (paths, presets, outputs, executors) and one per setting it takes."""
    p = OneLineParser(
        prog=prog,
        description="Weather every mesh of an OBJ/PLY/STL/glTF file with the Stone Weathering operator "
                    "and write the weathered meshes to a new file. Unset options take the operator's "
                    "defaults (or the preset's). Every option of a setting is the setting's name "
                    "(docs/settings.md).",
        epilog="exit codes: 0 ok, 2 usage/paths, 3 unreadable or empty input, 4 weathering failed, "
               "5 output not written")
    p.add_argument("input", nargs="?", help="mesh file to read (.obj .ply .stl .gltf .glb)")
    p.add_argument("output", nargs="?", help="file to write (.obj .ply .stl .gltf .glb)")
    p.add_argument("--preset", help="weathering preset name (see --list-presets) or path to a preset .py")
    p.add_argument("--list-presets", action="store_true", help="print the available presets and exit")
    for setting in OPTION_SETTINGS:
        add_setting_option(p, setting)
    p.add_argument("--bake", type=int, metavar="SIZE",
                   help="bake each result onto a copy of its source (normal, occlusion, colour and depth maps "
                        "SIZE px square, in OUTPUT's folder under <name>_maps/) and write that low-poly with its "
                        "maps instead (.obj .gltf .glb; needs Blender)")
    p.add_argument("--workers", type=int, metavar="N",
                   help="without Blender: run each mesh's tiles on N worker processes (default: threads here)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="without Blender: run each mesh's tiles on a Dask cluster (tcp://host:8786)")
    p.add_argument("--no-blender", action="store_true",
                   help="scripts/weather_file.py: read and write with trimesh even where bpy imports")
    p.add_argument("--quiet", action="store_true", help="only print errors")
    return p


def manifest_columns() -> dict:
    """Every option as a batch manifest column (its name with underscores, each alias too): column →
    (option, kind). kind: 'switch' (a true/false cell; false is nothing), 'negatable' (false is --no-…),
    'numbers' (several values split by spaces), 'rows' (repeated, split by ';') or 'value'."""
    kinds = {schema.BOOL: "negatable", schema.VECTOR: "numbers", schema.COLLECTION: "rows"}
    columns = {}
    for setting in OPTION_SETTINGS:
        for flag in (setting.flag, *setting.aliases):
            columns[flag[2:].replace("-", "_")] = (setting.flag, kinds.get(setting.type, "value"))
    settings = {dest(s) for s in OPTION_SETTINGS}
    for action in build_parser()._actions:  # the command's own: --preset, --bake, --quiet ...
        if action.dest in settings or action.dest == "help" or not action.option_strings:
            continue
        flag = action.option_strings[-1]
        columns[flag[2:].replace("-", "_")] = (flag, "switch" if action.nargs == 0 else "value")
    return columns


def parse_args(argv, prog: str = COMMAND):
    """The parsed command line; INPUT and OUTPUT are required unless --list-presets."""
    parser = build_parser(prog)
    args = parser.parse_args(argv)
    if not args.list_presets and (args.input is None or args.output is None):
        parser.error("INPUT and OUTPUT are required")
    return args


def check_executor_options(args) -> None:
    """Refuse --workers below 1 and --workers with --scheduler."""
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
    for setting in OPTION_SETTINGS:
        value = getattr(args, dest(setting))
        if value is None or (setting.type == schema.STRING and value == ""):
            continue
        if setting.type == schema.ENUM:
            value = value.upper()
        elif setting.type == schema.VECTOR:
            value = tuple(value)
        elif setting.subtype == 'DIR_PATH':
            value = os.path.abspath(value)
        props[setting.name] = value
    if "correlation_length" in props:  # a length of its own is no longer the material's
        props["auto_correlation"] = False
    props["keep_original"] = True
    return props


def check_ranges(props: dict) -> None:
    """Refuse values outside the range the operator's property allows, naming the option.

    In Blender a property clamps what it is given without a word; the command builds its settings without
    one, so `--resolution 1` must be refused here rather than become some other number.
    """
    for name, value in props.items():
        if name in RANGES:
            setting = schema.setting(name)
            _check_range(setting.flag, RANGES[name], setting.type == schema.INT, value)
    tile = props.get("tile_size", 0)
    if 0 < tile < MIN_TILE:
        # Not one interval: 0 asks for the automatic choice, a tile smaller than MIN_TILE is the pipeline's
        # refusal, which would otherwise come only once the file is read.
        raise Failure(EXIT_USAGE, f"--tile-size must be 0 (automatic) or a whole number ≥ {MIN_TILE}, "
                                  f"got {tile}")
    for row in props.get("minerals", ()):
        for field in schema.MINERAL:
            if field.name in MINERAL_RANGES:
                _check_range(f"--mineral {row['name']}: {field.metavar}", MINERAL_RANGES[field.name], False,
                             row[field.name])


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
    """INPUT and OUTPUT resolved, or the refusal of a wrong extension, a missing input, an unwritable output."""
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
    """Refuse a --bake size outside the bake operator's range and an output that cannot carry maps."""
    if args.bake is None:
        return
    size = schema.bake_setting("size")
    if not size.min <= args.bake <= size.max:
        raise Failure(EXIT_USAGE, f"--bake {args.bake}: the map size must be from {size.min} to {size.max} pixels")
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
