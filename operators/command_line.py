"""Weather a mesh file into a new file, for pipelines: ``blender -c stone_weathering INPUT OUTPUT [options]``.

The same command serves ``scripts/weather_file.py`` in a checkout. INPUT and OUTPUT are .obj, .ply, .stl,
.gltf or .glb (they may differ: stl in, glb out is fine). The file is read with Blender's own importer, every
mesh in it is weathered on its own with the scene's Weathering settings (a preset's, with ``--preset``) and
the options on top, and only the weathered objects are written with Blender's exporter. Colours (the
``mineral_colour`` attribute) go into formats that carry vertex colours (OBJ, PLY, glTF); STL keeps only the
shape.

``--sequence`` writes every iteration 1 … N to its own file (OUTPUT's name with _1 … _N). ``--bake SIZE``
bakes each result onto a copy of its imported source (``operators.bake``) and writes that low-poly mesh with
its maps instead (OBJ with its .mtl, glTF/GLB with normal, occlusion and colour textures); the four PNGs go
into ``<OUTPUT name>_maps/`` beside OUTPUT.

Exit codes: 0 done; 2 bad command line, missing input, unknown extension or unwritable output;
3 the input could not be read or holds no mesh; 4 weathering failed; 5 the output could not be written.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

import bpy

from ..core.errors import WeatheringError
from .bake import bake_results
from .properties import STONE_WEATHERING_PG_mineral, STONE_WEATHERING_PG_settings
from .weather_stone import OUT_OF_MEMORY, weather_objects

COMMAND = "stone_weathering"
FORMATS = (".obj", ".ply", ".stl", ".gltf", ".glb")
TEXTURED = (".obj", ".gltf", ".glb")
MATERIALS = ("grains", "strata", "bricks", "noise", "image_stack")

EXIT_USAGE, EXIT_READ, EXIT_WEATHER, EXIT_WRITE = 2, 3, 4, 5


class Failure(Exception):
    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code


# ---------------------------------------------------------------------------------------- arguments

def _mineral(text: str) -> dict:
    """NAME:LOWER:UPPER:RADIUS_SCALE[:SPREAD_SCALE[:R,G,B]]"""
    parts = text.split(":")
    if not 4 <= len(parts) <= 6:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected NAME:LOWER:UPPER:RADIUS_SCALE[:SPREAD_SCALE[:R,G,B]]")
    try:
        # Unset spread and colour take core.pipeline.MineralSpec's defaults.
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


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        # Every error is one line (docs/main_job.md); argparse's own would print the whole usage first.
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}; usage: {self.prog} INPUT OUTPUT [options] "
                              "(--help lists them)\n")


def build_parser(prog: str = COMMAND) -> argparse.ArgumentParser:
    p = _Parser(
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
    p.add_argument("--target-faces", type=int, help="reduce each result to about this many faces (0 keeps all)")
    p.add_argument("--sequence", action="store_true",
                   help="write every iteration 1 … N, each to OUTPUT's name with _1 … _N (one weathering pass)")
    p.add_argument("--bake", type=int, metavar="SIZE",
                   help="bake each result onto a copy of its source (normal, occlusion, colour and depth maps "
                        "SIZE px square, in OUTPUT's folder under <name>_maps/) and write that low-poly with its "
                        "maps instead (.obj .gltf .glb)")
    p.add_argument("--quiet", action="store_true", help="only print errors")
    return p


def parse_args(argv, prog: str = COMMAND):
    parser = build_parser(prog)
    args = parser.parse_args(argv)
    if not args.list_presets and (args.input is None or args.output is None):
        parser.error("INPUT and OUTPUT are required")
    return args


def operator_properties(args) -> dict:
    """The operator keywords the command line set; everything else stays the operator's (or preset's)."""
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
    props["keep_original"] = True
    return props


def check_ranges(props: dict) -> None:
    """Refuse values outside the range the operator's property allows, naming the option.

    In Blender a property clamps what it is given without a word; the command builds its settings without
    one, so `--resolution 1` must be refused here rather than become some other number.
    """
    settings = STONE_WEATHERING_PG_settings.bl_rna.properties
    for name, value in props.items():
        if name in settings and settings[name].type in {'INT', 'FLOAT'}:
            _check_range(f"--{name.replace('_', '-')}", settings[name], value)
    mineral = STONE_WEATHERING_PG_mineral.bl_rna.properties
    for row in props.get("minerals", ()):
        for field, shown in (("lower", "LOWER"), ("upper", "UPPER"), ("radius_scale", "RADIUS_SCALE"),
                             ("spread_scale", "SPREAD_SCALE"), ("colour", "R,G,B")):
            _check_range(f"--mineral {row['name']}: {shown}", mineral[field], row[field])


# Blender gives an unbounded float property a hard limit of FLT_MAX and an int one of INT_MAX.
_UNBOUNDED = 1e30


def _check_range(option: str, prop, value) -> None:
    values = tuple(value) if isinstance(value, (tuple, list)) else (value,)
    low, high = prop.hard_min, prop.hard_max
    if all(math.isfinite(v) and low <= v <= high for v in values):
        return
    whole = prop.type == 'INT'
    if high >= (2**31 - 1 if whole else _UNBOUNDED):
        allowed = f"≥ {low:g}"
    else:
        allowed = f"from {low:g} to {high:g}"
    noun = ("whole number" if whole else "number") if len(values) == 1 else \
        f"{len(values)} {'whole numbers' if whole else 'numbers'}"
    article = "a " if len(values) == 1 else ""
    raise Failure(EXIT_USAGE, f"{option} must be {article}{noun} {allowed}, got {' '.join(f'{v:g}' for v in values)}")


def check_paths(args) -> tuple[Path, Path]:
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


# ------------------------------------------------------------------------------------------ blender

def _call(op, **kwargs):
    """Run an importer/exporter, dropping keywords this Blender version does not know."""
    known = set(op.get_rna_type().properties.keys())
    return op(**{k: v for k, v in kwargs.items() if k in known})


def import_file(path: Path) -> list:
    ext = path.suffix.lower()
    before = set(bpy.data.objects.keys())
    try:
        if ext == ".obj":
            result = _call(bpy.ops.wm.obj_import, filepath=str(path))
        elif ext == ".ply":
            result = _call(bpy.ops.wm.ply_import, filepath=str(path))
        elif ext == ".stl":
            result = _call(bpy.ops.wm.stl_import, filepath=str(path))
        else:
            result = _call(bpy.ops.import_scene.gltf, filepath=str(path))
    except (RuntimeError, ValueError, TypeError, OSError, KeyError, IndexError, AttributeError) as exc:
        raise Failure(EXIT_READ, f"input {path}: could not be read as {ext[1:].upper()}: "
                                 f"{_first_line(exc)}") from None
    if "FINISHED" not in result:
        raise Failure(EXIT_READ, f"input {path}: the {ext[1:].upper()} importer gave up ({', '.join(result)})")
    new = [bpy.data.objects[n] for n in bpy.data.objects.keys() if n not in before]
    meshes = [o for o in new if o.type == "MESH" and len(o.data.polygons) > 0]
    if not meshes:
        what = f"{len(new)} object(s) but no mesh with faces" if new else "nothing"
        raise Failure(EXIT_READ, f"input {path}: the file holds {what}; is it a valid "
                                 f"{ext[1:].upper()} mesh file?")
    return meshes


def export_file(path: Path, objects, textured: bool = False) -> None:
    for obj in bpy.context.view_layer.objects:
        obj.select_set(obj in objects)
    bpy.context.view_layer.objects.active = objects[0]
    ext = path.suffix.lower()
    try:
        if ext == ".obj":
            result = _call(bpy.ops.wm.obj_export, filepath=str(path), export_selected_objects=True,
                           export_colors=True, export_materials=textured, export_uv=textured,
                           path_mode="RELATIVE", apply_modifiers=True)
        elif ext == ".ply":
            result = _call(bpy.ops.wm.ply_export, filepath=str(path), export_selected_objects=True,
                           export_colors="SRGB", export_attributes=True, export_uv=False, ascii_format=False,
                           apply_modifiers=True)
        elif ext == ".stl":
            result = _call(bpy.ops.wm.stl_export, filepath=str(path), export_selected_objects=True,
                           ascii_format=False, apply_modifiers=True)
        else:
            result = _call(bpy.ops.export_scene.gltf, filepath=str(path), use_selection=True,
                           export_format="GLB" if ext == ".glb" else "GLTF_SEPARATE",
                           export_vertex_color="ACTIVE", export_all_vertex_colors=False,
                           export_attributes=True, export_materials="EXPORT", export_apply=True,
                           export_cameras=False, export_lights=False, export_animations=False)
    except (RuntimeError, ValueError, TypeError, OSError) as exc:
        raise Failure(EXIT_WRITE, f"output {path}: could not be written: {_first_line(exc)}") from None
    if "FINISHED" not in result or not path.exists() or path.stat().st_size == 0:
        raise Failure(EXIT_WRITE, f"output {path}: the {ext[1:].upper()} exporter wrote nothing")


def find_preset(name: str) -> Path:
    candidate = Path(name)
    if candidate.suffix == ".py" and candidate.is_file():
        return candidate
    known = {}
    for folder in bpy.utils.preset_paths("stone_weathering"):
        for entry in sorted(Path(folder).glob("*.py")):
            known.setdefault(entry.stem.lower(), entry)
    key = name.lower().replace(" ", "_")
    for k in (key, name.lower()):
        if k in known:
            return known[k]
    names = ", ".join(sorted(known)) or "none installed"
    raise Failure(EXIT_USAGE, f"preset {name!r} not found; available: {names}")


def apply_preset(path: Path) -> None:
    """Run a preset file the way Blender's preset menu does (it sets the scene's weathering settings)."""
    try:
        result = bpy.ops.script.execute_preset(filepath=str(path), menu_idname="STONE_WEATHERING_MT_presets")
        if "FINISHED" in result:
            return
    except (RuntimeError, TypeError, AttributeError):
        pass
    try:
        exec(compile(path.read_text(encoding="utf-8"), str(path), "exec"), {"__name__": "__main__"})
    except Exception as exc:  # a broken preset file: say which
        raise Failure(EXIT_USAGE, f"preset {path}: could not be applied: {_first_line(exc)}") from None


def list_presets() -> list[str]:
    names = set()
    for folder in bpy.utils.preset_paths("stone_weathering"):
        names.update(p.stem for p in Path(folder).glob("*.py"))
    return sorted(names)


def weather(objects, props: dict, notes: list | None = None) -> list:
    """Each object on its own, so --resolution counts along each one's longest axis."""
    results = []
    for obj in objects:
        try:
            results += weather_objects(bpy.context, [obj], notes=notes, **props)
        except WeatheringError as exc:
            text = str(exc)
            named = f"'{obj.name}': "
            if text.startswith(named):  # the operator's refusals say which object; once is enough
                text = text[len(named):]
            raise Failure(EXIT_WEATHER, f"weathering '{obj.name}' failed: {text}") from None
        except MemoryError:
            raise Failure(EXIT_WEATHER, f"weathering '{obj.name}' failed: {OUT_OF_MEMORY}") from None
    if not results:
        raise Failure(EXIT_WEATHER, "weathering produced no object")
    return results


def check_bake_option(args, dst: Path) -> None:
    if args.bake is None:
        return
    if args.bake < 8 or args.bake > 16384:
        raise Failure(EXIT_USAGE, f"--bake {args.bake}: the map size must be from 8 to 16384 pixels")
    if dst.suffix.lower() not in TEXTURED:
        raise Failure(EXIT_USAGE, f"output {dst}: --bake writes maps, which {dst.suffix} cannot carry; "
                                  f"write {' '.join(TEXTURED)}")


def bake_outputs(results, dst: Path, size: int, quiet: bool) -> list:
    """Each result baked onto a copy of its imported source; the copies, in the results' order. Each
    step of a sequence gets its own folder of maps."""
    baked = []
    for obj in results:
        step = f"_{obj.stone_weathering.iterations}" if obj.stone_weathering.sequence else ""
        folder = dst.parent / f"{dst.stem}{step}_maps"
        try:
            (done,) = bake_results(bpy.context, [obj], size, str(folder), quiet=quiet)
        except WeatheringError as exc:
            raise Failure(EXIT_WEATHER, f"baking '{obj.name}' failed: {exc}") from None
        done["object"].stone_weathering.iterations = obj.stone_weathering.iterations
        baked.append(done["object"])
    return baked


def outputs(dst: Path, objects, sequence: bool) -> list:
    """(path, objects) to write: all to OUTPUT, or with --sequence step k's to OUTPUT_k."""
    if not sequence:
        return [(dst, objects)]
    steps = {}
    for obj in objects:
        # Each step goes to a file of its own: the keyframes that show one step per frame would hide the
        # others from the exporter.
        obj.animation_data_clear()
        obj.hide_viewport = obj.hide_render = False
        steps.setdefault(obj.stone_weathering.iterations, []).append(obj)
    return [(dst.with_name(f"{dst.stem}_{k}{dst.suffix}"), group) for k, group in sorted(steps.items())]


def _first_line(exc) -> str:
    text = str(exc).strip()
    for prefix in ("Error: ", "RuntimeError: "):
        text = text.replace(prefix, "")
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return lines[0] if lines else type(exc).__name__


def run(argv, prog: str = COMMAND) -> int:
    """The whole command: arguments in, files out, an exit code back. The extension must be enabled;
    the objects of the current file are left alone (only imported objects are weathered and written)."""
    try:
        args = parse_args(argv, prog)
    except SystemExit as exit_:  # --help, or argparse's own usage error (exit 2)
        return int(exit_.code or 0)
    say = (lambda *_: None) if args.quiet else (lambda *a: print(f"{prog}:", *a, flush=True))
    try:
        if args.list_presets:
            print("\n".join(list_presets()))
            return 0
        props = operator_properties(args)
        check_ranges(props)
        src, dst = check_paths(args)
        check_bake_option(args, dst)
        if args.preset:
            preset = find_preset(args.preset)
            apply_preset(preset)
            say(f"preset {preset.stem}")
        say(f"reading {src}")
        objects = import_file(src)
        say(f"weathering {len(objects)} mesh(es): {', '.join(o.name for o in objects)}")
        notes = []
        results = weather(objects, props, notes)
        for obj in results:
            say(f"  {obj.name}: {len(obj.data.vertices)} vertices, {len(obj.data.polygons)} faces")
        for note in notes:
            say(f"note: {note}")
        if args.bake is not None:
            results = bake_outputs(results, dst, args.bake, args.quiet)
        for path, group in outputs(dst, results, args.sequence):
            export_file(path, group, textured=args.bake is not None)
            say(f"wrote {path}")
        return 0
    except Failure as failure:
        print(f"{prog}: error: {failure}", file=sys.stderr, flush=True)
        return failure.code


def execute(argv) -> int:
    """``blender -c stone_weathering …``: the same command on the installed extension, in a new empty file."""
    bpy.ops.wm.read_homefile(use_empty=True)
    return run(list(argv))
