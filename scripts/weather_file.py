"""Weather a mesh file into a new file, from a checkout: the extension's own command line.

    python scripts/weather_file.py INPUT OUTPUT [options]                       (bpy module, or none)
    blender --background --python scripts/weather_file.py -- INPUT OUTPUT [options]

With Blender (the bpy module importable, or run by Blender) it is the same command as
``blender -c stone_weathering INPUT OUTPUT [options]`` on an installed extension
(``operators/command_line.py``); this wrapper loads the checkout as the extension first.

Without Blender it reads and writes OBJ/PLY/STL/glTF/GLB with trimesh and needs only numpy, scipy,
scikit-image, trimesh (and, optionally, edt and cc3d): the mesh a cluster worker weathers. The options,
presets and defaults are the same (``command/``), every mesh goes through the same
``core.weather_mesh``, and the result is the same as Blender's on the same file: Blender's OBJ and
glTF importers turn those Y-up files to Z-up and back on export, and Blender keeps positions in single
precision, so this path does both too. Colours go to PLY and OBJ as sRGB (Blender's exporters' choice) and
to glTF as linear (the format's). Image-stack slices are read with Pillow (8-bit images, converted as
Blender converts them). ``--bake`` and ``--target-faces`` need Blender and are refused (exit 2).

``--help`` lists the options; exit codes: 0 done, 2 usage or paths, 3 unreadable or empty input,
4 weathering failed, 5 output not written. Outputs are written under a temporary name and renamed when
complete, so an OUTPUT that exists is whole (scripts/weather_batch.py relies on it).
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # Blender's --python puts no folder on sys.path
import bootstrap  # noqa: E402,F401  (first: the checkout's root and scripts/ on sys.path)

import blender_setup  # noqa: E402

PROG = "weather_file.py"


def main() -> None:
    argv = blender_setup.script_argv(sys.argv)
    try:
        if "--no-blender" in argv:
            raise ImportError("asked for the trimesh path")
        import bpy
    except ImportError:
        code = run_without_blender(argv)
        sys.stdout.flush()
        sys.stderr.flush()
        sys.exit(code)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    try:
        extension = blender_setup.extension_module()
    except RuntimeError as exc:  # Blender's `--python` would print the traceback and still exit 0
        code, error = 2, f"the checkout could not be enabled as an extension: {exc}"
    else:
        missing = blender_setup.missing_import()
        if missing:
            # A fresh clone brings no wheels, and no installed extension lent them (or not for this Python).
            code, error = 2, (f"this Blender cannot import {missing}, which the checkout needs: run the installed "
                              "extension instead (blender -c stone_weathering INPUT OUTPUT [options]), or install "
                              "the extension's zip so that the checkout borrows its wheels, or fill the checkout's "
                              "wheels/ with scripts/build_extension.py (docs/packaging.md)")
        else:
            code, error = extension.operators.command_line.run(argv, prog=PROG), ""
    if error:
        print(f"{PROG}: error: {error}", file=sys.stderr, flush=True)
    sys.stdout.flush()
    sys.stderr.flush()
    if not bpy.app.binary_path:
        # The bpy module (4.2) can crash while tearing down after a glTF export; the work is done and
        # flushed, so leave without the teardown and keep the exit code honest.
        os._exit(code)
    sys.exit(code)


# --------------------------------------------------------------------------------------- no Blender

def core_modules():
    """(options, engine, errors) of this checkout: the file command's front end, the engine's public
    facade (the top-level package ``core``: ``weather_mesh``, ``estimate``, ``face_bounds``; it uses
    relative imports only, so it needs no extension around it; bootstrap put the root on sys.path) and
    its errors."""
    import core as engine
    from core import errors
    from command import options

    return options, engine, errors


def run_without_blender(argv, prog: str = PROG, executor=None) -> int:
    """The file command with trimesh: prints as the Blender path does, returns its exit code."""
    code, error, _ = command(argv, prog=prog, executor=executor)
    if error:
        print(f"{prog}: error: {error}", file=sys.stderr, flush=True)
    return code


def command(argv, prog: str = PROG, executor=None, say=None) -> tuple[int, str, dict]:
    """(exit code, the error's one line or "", summary) of the file command on the trimesh path.

    summary: ``outputs`` (paths written) and ``meshes`` (per mesh: name, vertices, faces, voxels before
    and after, seconds). executor: handed to ``weather_mesh`` for the tiles of each mesh when it takes one.
    """
    options, engine, errors = core_modules()
    summary = {"outputs": [], "meshes": []}
    closers = []
    try:
        return _command(options, engine, errors, argv, prog, executor, say, summary, closers)
    finally:
        for close in closers:
            close()


def _command(options, engine, errors, argv, prog, executor, say, summary, closers):
    try:
        args = options.parse_args(argv, prog)
    except SystemExit as exit_:  # --help, or argparse's own usage error (exit 2, already printed)
        return int(exit_.code or 0), "", summary
    if say is None:
        say = (lambda *_: None) if args.quiet else (lambda *a: print(f"{prog}:", *a, flush=True))
    try:
        if args.list_presets:
            print("\n".join(options.list_presets()))
            return 0, "", summary
        options.check_executor_options(args)
        props = options.operator_properties(args)
        options.check_ranges(props)
        src, dst = options.check_paths(args)
        refuse_blender_only(options, args, props)
        if executor is None and (args.workers is not None or args.scheduler):
            executor, what, close = make_executor(options, args.workers, args.scheduler)
            closers.append(close)
            say(f"tiles on {what}")
        preset = None
        if args.preset:
            path = options.find_preset(args.preset)
            preset = options.read_preset(path)
            say(f"preset {path.stem}")
        values = options.resolve(props, preset)
        options.check_outputs(src, dst, values)
        refuse_blender_only(options, args, values)
        settings = options.weather_settings(values)
        if "tile_size" in values and not hasattr(settings, "tile_size"):
            say("note: --tile-size: this core has no tiles; each mesh is weathered whole (the same result)")
        say(f"reading {src}")
        meshes = read_meshes(options, src)
        if values["material_source"] == "IMAGE_STACK":  # read after the meshes, as the Blender path does
            settings = with_images(options, settings, values["image_folder"], meshes[0][0])
        say(f"weathering {len(meshes)} mesh(es): {', '.join(m[0] for m in meshes)}")
        results = []
        for name, vertices, triangles in meshes:
            started = time.perf_counter()
            result = weather_one(options, engine, errors, name, vertices, triangles, settings, executor)
            seconds = time.perf_counter() - started
            say(f"  {name}_weathered: {len(result.vertices)} vertices, {len(result.faces)} faces")
            summary["meshes"].append({
                "name": name, "vertices": len(result.vertices), "faces": len(result.faces),
                "voxels_before": result.stats["voxels_before"], "voxels_after": result.stats["voxels_after"],
                "seconds": seconds})
            results.append((name, result))
        if args.sequence:
            steps = [[(name, r) for name, r in ((n, (*res.steps, res)[k]) for n, res in results)]
                     for k in range(settings.iterations)]
            targets = list(zip(options.sequence_paths(dst, settings.iterations), steps))
        else:
            targets = [(dst, results)]
        for path, group in targets:
            write_meshes(options, path, group)
            summary["outputs"].append(str(path))
            say(f"wrote {path}")
        return 0, "", summary
    except options.Failure as failure:
        return failure.code, str(failure), summary


def make_executor(options, workers, scheduler):
    """(executor, what it is, closer) for the tiles: a Dask cluster's, or worker processes."""
    if scheduler:
        from core.errors import WeatheringError
        from core.job.process import cluster_executor

        try:
            executor, close = cluster_executor(scheduler)
        except WeatheringError as exc:
            raise options.Failure(options.EXIT_USAGE, f"--scheduler: {exc}") from None
        return executor, f"the Dask cluster at {scheduler}", close
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
    return pool, f"{workers} worker process(es)", lambda: pool.shutdown(wait=True, cancel_futures=True)


def refuse_blender_only(options, args, values) -> None:
    """What only Blender can do, refused before the file is read."""
    why = None
    if args.bake is not None:
        why = "--bake needs Blender (it bakes with Cycles)"
    elif values.get("target_faces"):
        why = "--target-faces needs Blender (it decimates with Blender's Decimate)"
    elif any(values.get(name) for name in options.BLENDER_ONLY):
        name = next(n for n in options.BLENDER_ONLY if values.get(n))
        why = f"{name.replace('_', ' ')} {values[name]!r} names Blender data"
    if why:
        raise options.Failure(options.EXIT_USAGE, f"{why}; run this with Blender or the bpy module: "
                                                  "python with bpy, or blender --background --python "
                                                  "scripts/weather_file.py -- ...")


# The files Blender's image loader takes (bpy.path.extensions_image), so a folder gives the same slices.
IMAGE_EXTENSIONS = {".avif", ".bmp", ".cin", ".dds", ".dpx", ".exr", ".hdr", ".j2c", ".jp2", ".jpeg", ".jpg",
                    ".pdd", ".png", ".psb", ".psd", ".rgb", ".rgba", ".sgi", ".tga", ".tif", ".tiff", ".tx",
                    ".webp"}


def natural_key(name: str):
    """operators/image_stack.py's slice order: runs of digits compare as numbers, the rest case-blind."""
    import re

    return [(0, int(part), part) if part.isdigit() else (1, part.casefold(), part)
            for part in re.split(r"(\d+)", name) if part]


def with_images(options, settings, folder: str, name: str):
    """The settings with the image stack's slices, read with Pillow as operators/image_stack.py reads them
    with Blender: float32 RGBA, row 0 at the top, 8-bit values times 1/255 in single precision (Blender's
    own conversion, so the material is the same to the bit). Other depths need Blender."""
    import dataclasses

    import numpy as np

    def refuse(why):  # the Blender path's refusal of the same folder is the operator's: exit 4
        raise options.Failure(options.EXIT_WEATHER, f"weathering '{name}' failed: {why}")

    if not folder:
        refuse("Image Stack needs an image folder: choose one under Material")
    if not os.path.isdir(folder):
        refuse(f"Image folder {folder!r} does not exist or is not a folder")
    try:
        names = sorted((n for n in os.listdir(folder) if os.path.splitext(n)[1].lower() in IMAGE_EXTENSIONS
                        and os.path.isfile(os.path.join(folder, n))), key=natural_key)
    except OSError as exc:
        refuse(f"Cannot read image folder {folder!r}: {exc.strerror}")
    if not names:
        refuse(f"Image folder {folder!r} contains no images")
    try:
        from PIL import Image
    except ImportError:
        raise options.Failure(options.EXIT_USAGE, "the image_stack material needs Pillow without Blender "
                                                  "(pip install pillow)") from None
    images = []
    for file in names:
        try:
            with Image.open(os.path.join(folder, file)) as image:
                if image.mode not in ("L", "LA", "P", "PA", "RGB", "RGBA", "1"):
                    raise options.Failure(options.EXIT_USAGE, f"image {file!r}: {image.mode} images need "
                                                              "Blender; run this with Blender or use 8-bit slices")
                pixels = np.asarray(image.convert("RGBA"))
        except options.Failure:
            raise
        except Exception as exc:  # Pillow raises OSError, ValueError, DecompressionBombError ...
            refuse(f"Cannot read image {file!r}: {options.first_line(exc)}")
        images.append(pixels.astype(np.float32) * np.float32(1.0 / 255.0))
    return dataclasses.replace(settings, material=dataclasses.replace(settings.material, images=images))


# Blender's importers turn a Y-up file's (x, y, z) into Z-up (x, -z, y); its exporters undo it.
def _obj_import_matrix():
    import math

    import numpy as np

    # The X rotation Blender's OBJ importer stores (rotation_euler.x, single precision) and the matrix
    # Blender builds from it, element by element in single precision.
    angle = 1.570796251296997
    c, s = (float(np.float32(f(angle))) for f in (math.cos, math.sin))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def y_up_to_z_up(v):
    return v[:, [0, 2, 1]] * (1.0, -1.0, 1.0)


def z_up_to_y_up(v):
    return v[:, [0, 2, 1]] * (1.0, 1.0, -1.0)


OBJ_IMPORT_MATRIX = None


def read_meshes(options, path: Path) -> list:
    """(name, world vertices (V, 3) float64, triangles (T, 3) int64) of every mesh with faces in the file,
    in the world Blender's importer would put them in."""
    import numpy as np
    import trimesh

    global OBJ_IMPORT_MATRIX
    if OBJ_IMPORT_MATRIX is None:
        OBJ_IMPORT_MATRIX = _obj_import_matrix()
    ext = path.suffix.lower()
    kind = ext[1:].upper()
    try:
        # process=False: the faces as the file has them, as Blender's importers keep them.
        scene = trimesh.load(str(path), file_type=ext[1:], force="scene", process=False)
    except Exception as exc:  # trimesh's readers raise anything from ValueError to struct.error
        raise options.Failure(options.EXIT_READ, f"input {path}: could not be read as {kind}: "
                                                 f"{options.first_line(exc)}") from None
    meshes, seen = [], 0
    for node in scene.graph.nodes_geometry:
        transform, geometry_name = scene.graph[node]
        geometry = scene.geometry.get(geometry_name)
        seen += 1
        faces = getattr(geometry, "faces", None)
        if faces is None or len(faces) == 0:
            continue
        # Blender holds positions in single precision: round as its importer does, before the transform.
        vertices = np.asarray(geometry.vertices, dtype=np.float32).astype(np.float64)
        triangles = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        matrix = np.asarray(transform, dtype=np.float64)
        vertices = vertices @ matrix[:3, :3].T + matrix[:3, 3]
        if np.linalg.det(matrix[:3, :3]) < 0:  # a mirroring node: keep the faces facing outward
            triangles = triangles[:, ::-1]
        if ext == ".obj":
            # Blender's OBJ importer turns the object, not its vertices: the single-precision rotation of
            # its matrix_world (cos 90° is not 0 there) moves world points by ~1e-7, enough to flip a voxel
            # whose centre lies on a face, so the same matrix is applied here, in Blender's order.
            vertices = vertices @ OBJ_IMPORT_MATRIX.T
        elif ext in options.Y_UP:
            vertices = y_up_to_z_up(vertices)  # the glTF importer converts the vertices themselves: exact
        # trimesh names a single-mesh file's node after the file; Blender names the object by its stem.
        name = str(node)
        if not name or name == path.name or name == "world":
            name = path.stem
        meshes.append((name, vertices, triangles))
    if not meshes:
        what = f"{seen} object(s) but no mesh with faces" if seen else "nothing"
        raise options.Failure(options.EXIT_READ, f"input {path}: the file holds {what}; is it a valid "
                                                 f"{kind} mesh file?")
    return meshes


def check_memory(options, engine, errors, name, vertices, triangles, settings):
    """Refuse a mesh whose job would not fit, before anything big is allocated, as Blender's path does;
    the budget (bytes, None for no limit), which also decides whether the job runs in tiles."""
    from core.job import memory

    limit = memory.memory_limit(0.0)
    try:
        estimate = engine.estimate(*engine.face_bounds(vertices, triangles), settings, budget=limit)
    except errors.WeatheringError as exc:
        raise options.Failure(options.EXIT_WEATHER, f"weathering '{name}' failed: {exc}") from None
    if limit is not None and estimate.peak_bytes > limit:
        shape = "×".join(str(n) for n in estimate.grid_shape)
        raise options.Failure(options.EXIT_WEATHER, f"weathering '{name}' failed: '{name}' would need about "
                                                    f"{memory.format_bytes(estimate.peak_bytes)} (grid {shape}) "
                                                    f"but only {memory.format_bytes(limit)} is available; "
                                                    "lower the resolution")
    return limit


def weather_one(options, engine, errors, name, vertices, triangles, settings, executor=None):
    """One mesh through ``core.weather_mesh``, its refusal as the Blender path words it."""
    budget = check_memory(options, engine, errors, name, vertices, triangles, settings)
    try:
        # The tiles of this mesh on the caller's executor, in tiles when the dense job would not fit the
        # budget it was checked against.
        return engine.weather_mesh(vertices, triangles, settings, executor=executor, memory_budget=budget)
    except errors.WeatheringError as exc:
        raise options.Failure(options.EXIT_WEATHER, f"weathering '{name}' failed: {exc}") from None
    except MemoryError:
        raise options.Failure(options.EXIT_WEATHER, f"weathering '{name}' failed: ran out of memory; "
                                                    "lower the resolution") from None


def linear_to_srgb(c):
    import numpy as np

    c = np.clip(c, 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1.0 / 2.4) - 0.055)


def write_meshes(options, path: Path, results) -> None:
    """(name, WeatheredMesh) pairs into one file, under a temporary name first (an OUTPUT that exists is
    complete). Each mesh is '<name>_weathered'; PLY and STL hold one mesh, so several are joined."""
    import numpy as np
    import trimesh

    ext = path.suffix.lower()
    meshes = []
    for name, result in results:
        vertices = np.asarray(result.vertices, dtype=np.float64)
        if ext in options.Y_UP:
            vertices = z_up_to_y_up(vertices)
        colours = np.asarray(result.colours, dtype=np.float64)[:, :4]
        if colours.shape[1] == 3:
            colours = np.concatenate([colours, np.ones((len(colours), 1))], axis=1)
        rgb = colours[:, :3] if ext in (".gltf", ".glb") else linear_to_srgb(colours[:, :3])
        rgba = np.round(np.concatenate([rgb, np.clip(colours[:, 3:], 0, 1)], axis=1) * 255).astype(np.uint8)
        mesh = trimesh.Trimesh(vertices, np.asarray(result.faces, np.int64), vertex_colors=rgba, process=False)
        # Blender's PLY exporter writes the result's point attributes as float properties: so does this.
        attributes = {"mineral_index": result.mineral_index, "weathering_depth": result.depth,
                      "accessibility": getattr(result, "accessibility", None),
                      "wetness": getattr(result, "wetness", None)}
        for key, values in attributes.items():
            if values is not None and ext == ".ply":
                mesh.vertex_attributes[key] = np.asarray(values, dtype=np.float32).reshape(-1)
        meshes.append((f"{name}_weathered", mesh))
    try:
        if ext in (".ply", ".stl"):
            one = meshes[0][1] if len(meshes) == 1 else trimesh.util.concatenate([m for _, m in meshes])
            data = (trimesh.exchange.ply.export_ply(one, encoding="binary", vertex_normal=False)
                    if ext == ".ply" else trimesh.exchange.stl.export_stl(one))
        else:
            scene = trimesh.Scene()
            for name, mesh in meshes:
                scene.add_geometry(mesh, node_name=name, geom_name=name)
            if ext == ".obj":
                data = trimesh.exchange.obj.export_obj(scene, include_normals=False, include_color=True,
                                                       include_texture=False)
            elif ext == ".glb":
                data = trimesh.exchange.gltf.export_glb(scene, include_normals=False)
            else:
                # One self-contained file (buffers embedded), so it can be renamed into place whole.
                files = trimesh.exchange.gltf.export_gltf(scene, include_normals=False, embed_buffers=True)
                data = files["model.gltf"]
        if isinstance(data, str):
            data = data.encode("utf-8")
        partial = path.with_name(f".{path.name}.{os.getpid()}.partial")
        try:
            partial.write_bytes(data)
            os.replace(partial, path)
        finally:
            if partial.exists():
                partial.unlink()
    except Exception as exc:  # a full disk, a vanished folder, an exporter's own refusal
        raise options.Failure(options.EXIT_WRITE, f"output {path}: could not be written: "
                                                  f"{options.first_line(exc)}") from None
    if not path.exists() or path.stat().st_size == 0:
        raise options.Failure(options.EXIT_WRITE, f"output {path}: the {ext[1:].upper()} writer wrote nothing")


if __name__ == "__main__":
    main()
