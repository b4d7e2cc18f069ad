"""Weather a mesh file into a new file, for pipelines: ``blender -c stone_weathering INPUT OUTPUT [options]``.

The same command serves ``scripts/weather_file.py`` in a checkout. INPUT and OUTPUT are .obj, .ply, .stl,
.gltf or .glb (they may differ: stl in, glb out is fine). The file is read with Blender's own importer, every
mesh in it is weathered on its own with the operator's default settings (a preset's, with ``--preset``) and
the options on top, and only the weathered objects are written with Blender's exporter. The options, the
presets and those defaults are ``command/``'s, which the same command without Blender
(``scripts/weather_file.py`` with trimesh) uses too. Colours (the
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

import sys
from pathlib import Path

import bpy

from ..core.errors import WeatheringError
# The parser, the ranges, the presets and the defaults are Blender's and the trimesh path's alike.
from ..command import presets as preset_files
from ..command.options import (
    COMMAND,
    check_bake_option,
    check_outputs,
    check_paths,
    check_ranges,
    operator_properties,
    parse_args,
    refuse_executor_options,
)
from ..command.refusals import EXIT_READ, EXIT_WEATHER, EXIT_WRITE, Failure, first_line
from ..command.values import resolve
from .bake import bake_results
from .properties import SETTING_NAMES
from .weather_stone import OUT_OF_MEMORY, weather_objects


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
                                 f"{first_line(exc)}") from None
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
        raise Failure(EXIT_WRITE, f"output {path}: could not be written: {first_line(exc)}") from None
    if "FINISHED" not in result or not path.exists() or path.stat().st_size == 0:
        raise Failure(EXIT_WRITE, f"output {path}: the {ext[1:].upper()} exporter wrote nothing")


def folders() -> list[Path]:
    """Where presets are looked for: the shipped ones, then Blender's preset paths (the user's saved ones)."""
    return preset_files.preset_folders(bpy.utils.preset_paths("stone_weathering"))


def find_preset(name: str) -> Path:
    return preset_files.find_preset(name, folders())


def list_presets() -> list[str]:
    return preset_files.list_presets(folders())


def weather(objects, props: dict, notes: list | None = None) -> list:
    """Each object on its own, so --resolution counts along each one's longest axis."""
    # command/ may know a setting this Blender build's properties do not declare (or the reverse):
    # the operator gets the ones it has, the rest stay its own.
    props = {name: value for name, value in props.items() if name in SETTING_NAMES}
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



def run(argv, prog: str = COMMAND) -> int:
    """The whole command: arguments in, files out, an exit code back. The extension must be enabled;
    the objects of the current file are left alone (only imported objects are weathered and written).

    Every setting comes from command/ (its defaults, the preset's, the options'), not from the scene:
    the trimesh path (scripts/weather_file.py without Blender) builds the same values."""
    try:
        args = parse_args(argv, prog)
    except SystemExit as exit_:  # --help, or argparse's own usage error (exit 2)
        return int(exit_.code or 0)
    say = (lambda *_: None) if args.quiet else (lambda *a: print(f"{prog}:", *a, flush=True))
    try:
        if args.list_presets:
            print("\n".join(list_presets()))
            return 0
        refuse_executor_options(args)
        props = operator_properties(args)
        check_ranges(props)
        src, dst = check_paths(args)
        check_bake_option(args, dst)
        preset = None
        if args.preset:
            path = find_preset(args.preset)
            preset = preset_files.read_preset(path)
            say(f"preset {path.stem}")
        values = resolve(props, preset)
        check_outputs(src, dst, values)
        say(f"reading {src}")
        objects = import_file(src)
        say(f"weathering {len(objects)} mesh(es): {', '.join(o.name for o in objects)}")
        notes = []
        results = weather(objects, values, notes)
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
