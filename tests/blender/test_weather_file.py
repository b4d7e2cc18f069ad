"""scripts/weather_file.py: mesh files in, weathered mesh files out, through Blender's own importers and
exporters; bad paths and unreadable files give a clear message and a non-zero exit code.

Each case runs the script in a subprocess with this interpreter (the bpy module's Python), exactly as a
pipeline would. Inputs are written by trimesh, an independent writer, and outputs read back with it.
"""
from __future__ import annotations

import json
import sys

import bpy
import numpy as np
import pytest
import trimesh  # a development requirement: the independent reader of what Blender wrote

from tests.blender.file_command import (FAST, ROOT, assert_tiles_ran_on_the_workers, fresh_clone, run,
                                        run_counting_pool_tasks, run_isolated, run_without_bpy, write_bad_files,
                                        write_inputs)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    return write_inputs(tmp_path_factory.mktemp("weather_file_inputs"))


def _load(path):
    return trimesh.load(str(path), force="mesh", process=True)


@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "glb", "gltf"])
def test_round_trip(inputs, tmp_path, ext):
    out = tmp_path / f"weathered.{ext}"
    code, stdout, stderr = run(inputs[ext], out, *FAST, "--seed", "3")
    assert code == 0, stdout[-2000:] + stderr[-2000:]
    assert out.is_file() and out.stat().st_size > 0
    mesh = _load(out)
    assert len(mesh.faces) > 500
    assert mesh.is_watertight, "the weathered surface should be closed"
    lo, hi = inputs["bounds"]
    size = float(np.max(hi - lo))
    # Weathering only removes stone: the result stays inside the input's box (up to a voxel).
    tol = 1.5 * size / 28
    assert np.all(mesh.bounds[0] >= lo - tol) and np.all(mesh.bounds[1] <= hi + tol), mesh.bounds
    assert mesh.volume < 1.02 * (4.0 / 3.0 * np.pi + 1.0)
    assert mesh.volume > 0.5 * (4.0 / 3.0 * np.pi + 1.0)
    if ext == "ply":
        colours = np.asarray(mesh.visual.vertex_colors)
        assert colours.shape[0] == len(mesh.vertices) and np.ptp(colours[:, :3]) > 0, "no mineral colours"
    if ext == "gltf":
        doc = json.loads(out.read_text())
        assert "COLOR_0" in doc["meshes"][0]["primitives"][0]["attributes"], "no vertex colours in glTF"


def test_every_mesh_is_weathered_and_only_results_written(inputs, tmp_path):
    out = tmp_path / "two_out.glb"
    code, stdout, stderr = run(inputs["two"], out, *FAST)
    assert code == 0, stdout[-2000:] + stderr[-2000:]
    scene = trimesh.load(str(out), force="scene")
    names = sorted(scene.geometry)
    assert len(names) == 2, names
    assert all("weathered" in n for n in names), names


def test_cross_format_and_blender_style_arguments(inputs, tmp_path):
    out = tmp_path / "from_stl.obj"
    # `blender --background --python weather_file.py -- …` passes its own arguments before "--".
    code, stdout, stderr = run("--", inputs["stl"], out, *FAST, "--material", "strata", "--scale", "0.3",
                               "--mineral", "soft:0:0.5:1.4:0.3:0.5,0.4,0.3", "--mineral", "hard:0.5:1:0.7")
    assert code == 0, stdout[-2000:] + stderr[-2000:]
    assert len(_load(out).faces) > 500


def test_preset(inputs, tmp_path):
    code, stdout, _ = run("--list-presets")
    assert code == 0
    presets = [line.strip() for line in stdout.splitlines() if line.strip() and " " not in line.strip()]
    names = [p for p in presets if p.isidentifier()]
    assert "granite" in names, presets
    names = ["granite"]
    out, plain = tmp_path / "preset.ply", tmp_path / "plain.ply"
    code, stdout, stderr = run(inputs["ply"], out, "--preset", names[0], *FAST)
    assert code == 0, stdout[-2000:] + stderr[-2000:]
    assert run(inputs["ply"], plain, *FAST)[0] == 0
    # the preset's material and minerals reach the result: it is not the stone the defaults make
    with_preset, without = _load(out), _load(plain)
    assert (len(with_preset.vertices) != len(without.vertices)
            or not np.allclose(with_preset.vertices, without.vertices))
    code, _, stderr = run(inputs["ply"], tmp_path / "x.ply", "--preset", "no_such_stone", *FAST)
    assert code == 2 and "no_such_stone" in stderr and "available" in stderr


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory):
    return write_bad_files(tmp_path_factory.mktemp("weather_file_bad"))


@pytest.mark.parametrize("name", ["garbage.obj", "empty.ply", "noise.ply", "noise.stl", "noise.glb",
                                  "header_only.stl"])
def test_unreadable_files_fail_clearly(bad_files, tmp_path, name):
    out = tmp_path / "out.obj"
    code, stdout, stderr = run(bad_files / name, out, *FAST)
    assert code == 3, (code, stdout[-1500:], stderr[-1500:])
    assert "weather_file.py: error:" in stderr and name in stderr
    assert not out.exists()


def test_bad_paths_fail_clearly(inputs, tmp_path):
    cases = [
        ((tmp_path / "missing.obj", tmp_path / "o.obj"), "no such file"),
        ((inputs["obj"], tmp_path / "o.xyz"), "unknown extension"),
        ((tmp_path / "notes.txt", tmp_path / "o.obj"), "unknown extension"),
        ((inputs["obj"], tmp_path / "no" / "such" / "dir" / "o.obj"), "does not exist"),
        ((inputs["obj"], inputs["obj"]), "is the input"),
        ((tmp_path, tmp_path / "o.obj"), "unknown extension"),
    ]
    (tmp_path / "notes.txt").write_text("hello")
    folder_obj = tmp_path / "folder.obj"
    folder_obj.mkdir()
    cases.append(((folder_obj, tmp_path / "o.obj"), "not a file"))
    cases.append(((inputs["obj"], folder_obj), "is a folder"))
    for (src, dst), message in cases:
        code, stdout, stderr = run(src, dst, *FAST, timeout=60)
        assert code == 2, (src, dst, code, stderr)
        assert "weather_file.py: error:" in stderr and message in stderr, (src, dst, stderr)


def test_bad_options_fail_with_usage(inputs, tmp_path):
    code, _, stderr = run(inputs["obj"], tmp_path / "o.obj", "--radius", "lots", timeout=60)
    assert code == 2 and "--radius" in stderr
    code, _, stderr = run(inputs["obj"], tmp_path / "o.obj", "--mineral", "a:b", timeout=60)
    assert code == 2 and "NAME:LOWER:UPPER" in stderr
    code, _, stderr = run(timeout=60)
    assert code == 2 and "usage" in stderr.lower()


def test_weathering_refusal_is_reported(inputs, tmp_path):
    # Mineral intervals that leave a gap are refused by the engine: exit 4, the engine's own message.
    out = tmp_path / "o.obj"
    code, stdout, stderr = run(inputs["obj"], out, *FAST, "--mineral", "a:0:0.3:1", "--mineral", "b:0.6:1:1")
    assert code == 4, (code, stdout[-1500:], stderr[-1500:])
    assert "weather_file.py: error:" in stderr and "gap between 'a' and 'b'" in stderr
    assert not out.exists()


def test_the_installed_command_is_the_same_command(ext, inputs, tmp_path, capsys):
    """`blender -c stone_weathering` calls command_line.execute with its arguments; here it is called directly
    (the bpy module has no -c), in this process, on the enabled extension."""
    out = tmp_path / "cube.ply"
    assert ext.operators.command_line.execute([str(inputs["stl"]), str(out), *FAST]) == 0
    written = trimesh.load(out, force="mesh")
    assert written.is_watertight and len(written.faces) > 100
    assert ext.operators.command_line.execute(["--help"]) == 0
    shown = capsys.readouterr().out
    assert "usage: stone_weathering" in shown and "--preset" in shown and "--resolution" in shown
    assert ext.operators.command_line.execute([str(inputs["stl"]), str(tmp_path / "x.txt")]) == 2


def test_range_errors_exit_2_before_reading_with_blender(ext, inputs, tmp_path, capsys):
    """Issue 19, item 16, on Blender's path: a tile size the pipeline refuses is a range error like any
    other, exit 2 before the file is read (this path used to drop --tile-size and exit 0), and an empty
    INPUT or OUTPUT says it is empty."""
    run_command = ext.operators.command_line.run
    out = tmp_path / "o.ply"
    for tile in ("3", "7"):
        code = run_command([str(inputs["stl"]), str(out), *FAST, "--tile-size", tile])
        said = capsys.readouterr()
        assert code == 2, (tile, said.out, said.err)
        assert said.err == f"stone_weathering: error: --tile-size must be 0 (automatic) or a whole number ≥ 8, " \
                           f"got {tile}\n" and "reading" not in said.out, said
    for argv, what in (([str(inputs["stl"]), ""], "OUTPUT"), (["", str(out)], "INPUT")):
        assert run_command(argv) == 2
        assert capsys.readouterr().err.startswith(f"stone_weathering: error: {what} is empty")
    assert not out.exists() and not [o for o in bpy.data.objects if o.name.startswith("stone")]


def test_a_sequence_step_that_is_the_input_is_refused_with_blender(ext, inputs, tmp_path, capsys):
    """Issue 19, item 17, on Blender's path: a step file of --sequence that is the input is refused before
    reading (it replaced the input with step 1)."""
    src = tmp_path / "stone_1.stl"
    src.write_bytes(inputs["stl"].read_bytes())
    code = ext.operators.command_line.run([str(src), str(tmp_path / "stone.stl"), *FAST, "--sequence"])
    said = capsys.readouterr()
    assert code == 2 and "--sequence would write step 1 to" in said.err and "reading" not in said.out, said
    assert src.read_bytes() == inputs["stl"].read_bytes()


# ------------------------------------------------------ a fresh clone in a Blender that has no scipy of its own

def test_a_fresh_clone_without_wheels_is_refused_in_one_line(inputs, tmp_path):
    """Issue 19, item 18: the checkout's script in a Blender that cannot import scipy (a fresh clone brings no
    wheels/, and no extension is installed) says in one line what to run instead, exit 2; it stopped with
    `ModuleNotFoundError: No module named 'scipy'` from core/exposure.py (which Blender's --python follows
    with exit 0). A real Blender runs the same case: scripts/real_blender's check h."""
    clone = fresh_clone(tmp_path / "clone")
    assert not (clone / "wheels").exists()
    out = tmp_path / "out.ply"
    code, stdout, stderr = run_isolated(clone / "scripts" / "weather_file.py", inputs["stl"], out, *FAST,
                                        user=tmp_path / "user")
    lines = stderr.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "Traceback" not in stdout + stderr, (code, stdout[-2000:], stderr[-3000:])
    assert lines[0].startswith("weather_file.py: error: this Blender cannot import scipy (No module named 'scipy')")
    assert "blender -c stone_weathering INPUT OUTPUT" in lines[0] and not out.exists()


def test_a_fresh_clone_borrows_the_installed_extensions_wheels(inputs, tmp_path):
    """Issue 19, item 18: with the extension installed (here its files, wheels included, in the user's
    user_default repository, where `blender --command extension install-file -r user_default` puts them),
    the checkout's script on a fresh clone runs with the installed copy's wheels: Blender unpacks them for
    the checkout's extension. A real Blender with the real zip runs it too: scripts/real_blender's check b."""
    wheels = [w.removeprefix("./") for w in blender_manifest()["wheels"]]
    have = [w for w in wheels if (ROOT / w).is_file()]
    if len(have) != len(wheels):
        pytest.skip(f"wheels/ holds {len(have)} of the manifest's {len(wheels)} wheels; "
                    "run scripts/build_extension.py once")
    user = tmp_path / "user"
    installed = fresh_clone(user / "extensions" / "user_default" / "stone_weathering")
    (installed / "wheels").mkdir()
    for wheel in have:
        (installed / wheel).symlink_to(ROOT / wheel)
    clone = fresh_clone(tmp_path / "clone")
    out = tmp_path / "out.ply"
    code, stdout, stderr = run_isolated(clone / "scripts" / "weather_file.py", inputs["stl"], out, *FAST, user=user)
    assert code == 0, (stdout[-2000:], stderr[-3000:])
    mesh = trimesh.load(out, process=False)
    assert mesh.is_watertight and len(mesh.faces) > 1000
    site = user / "extensions" / ".local" / "lib" / "python{}.{}".format(*sys.version_info[:2]) / "site-packages"
    assert (site / "scipy").is_dir() and (site / "skimage").is_dir(), sorted(p.name for p in site.parent.rglob("*"))


def blender_manifest():
    import tomllib

    with open(ROOT / "blender_manifest.toml", "rb") as f:
        return tomllib.load(f)


# ------------------------------------------------------------- one set of options, with and without Blender

def _options(ext):
    import importlib

    return importlib.import_module(f"{ext.__name__}.command.options")


def test_defaults_are_the_operators(ext, scene):
    """What the file command builds with no option is what the operator builds from a fresh scene's settings."""
    options = _options(ext)
    properties = ext.operators.properties
    assert properties.weather_settings(scene.stone_weathering) == options.weather_settings(options.resolve())


def test_the_schemas_defaults_are_a_fresh_scenes(ext, scene):
    """core.schema's defaults are what Blender's properties hold on a fresh scene, the operator, a new
    mineral row and the preferences, as Blender stores them (floats in single precision)."""
    import importlib

    schema, values = ext.core.schema, importlib.import_module(f"{ext.__name__}.command.values")
    plain = ext.operators.properties.plain_value
    settings = scene.stone_weathering
    operator = bpy.ops.object.weather_stone.get_rna_type().properties
    for s in (*schema.WEATHER, *schema.SCENE):
        if s.type == schema.COLLECTION:
            continue
        assert plain(getattr(settings, s.name)) == values.stored(s, s.default), s.name
        if s in schema.WEATHER:
            rna = operator[s.name]
            default = tuple(rna.default_array) if getattr(rna, "is_array", False) else rna.default
            assert default == values.stored(s, s.default), s.name
    rows = [{f: plain(getattr(m, f)) for f in schema.MINERAL_FIELDS} for m in settings.minerals]
    assert rows == [dict(r) for r in values.DEFAULTS["minerals"]]
    row = settings.minerals.add()
    assert {f.name: plain(getattr(row, f.name)) for f in schema.MINERAL} == values.MINERAL_DEFAULTS
    prefs = bpy.context.preferences.addons[ext.operators.preferences.ADDON_PACKAGE].preferences
    for s in schema.PREFERENCES:  # the fixture sets the memory limit to 0, its default
        assert getattr(prefs, s.name) == values.stored(s, s.default), s.name


def test_every_setting_is_a_property_and_an_option(ext, scene):
    """Each schema row is a property of the right holder, and the file command's option unless marked as
    needing Blender (or as the command's own decision); no property is outside the schema."""
    schema, options = ext.core.schema, _options(ext)
    flags = {flag for action in options.build_parser()._actions for flag in action.option_strings}
    settings = {p.identifier for p in scene.stone_weathering.bl_rna.properties} - {"rna_type", "name"}
    operator = {p.identifier for p in bpy.ops.object.weather_stone.get_rna_type().properties} - {"rna_type"}
    mineral = {p.identifier for p in ext.operators.properties.STONE_WEATHERING_PG_mineral.bl_rna.properties}
    prefs = {p.identifier for p in ext.operators.preferences.STONE_WEATHERING_preferences.bl_rna.properties}
    assert operator == set(schema.WEATHER_NAMES)
    assert settings == {*schema.WEATHER_NAMES, *(s.name for s in schema.SCENE)} - {"name"}
    assert mineral - {"rna_type"} == set(schema.MINERAL_FIELDS)
    assert prefs - {"rna_type", "bl_idname"} == {s.name for s in schema.PREFERENCES}
    for s in (*schema.WEATHER, *schema.COMMAND):
        if s.command in (schema.OPTION, schema.COMMAND_ONLY):
            assert s.flag in flags and {*s.aliases} <= flags, s.name
            assert s.type == schema.COLLECTION or s.flag == "--" + s.name.replace("_", "-"), s.name
        else:
            assert s.command in (schema.BLENDER_ONLY, schema.NOT_AN_OPTION) and s.note, s.name
            assert "--" + s.name.replace("_", "-") not in flags, s.name
    for s in schema.COMMAND:
        assert s.name not in operator
    # What the issue lists as Blender-free reaches the command line.
    for name in ("mode", "steps", "bubble_radius", "exposure_direction", "exposure_strength", "accessibility",
                 "hollows", "materials", "interpolate", "tile_size"):
        assert schema.setting(name).flag in flags, name


def test_the_bake_operator_is_the_schemas(ext):
    """The bake operator's properties are core.schema.BAKE's (the file command's --bake range and
    docs/settings.md read them there); operators/bake.py still declares them itself, so this checks the two
    agree until it builds them with operators.properties.annotations(schema.BAKE)."""
    schema = ext.core.schema
    rna = bpy.ops.object.weather_stone_bake.get_rna_type().properties
    assert {p.identifier for p in rna} - {"rna_type"} == {s.name for s in schema.BAKE}
    for s in schema.BAKE:
        p = rna[s.name]
        assert (p.name, p.description, p.default) == (s.label, s.description, s.default), s.name
        if s.type == schema.INT and s.refused_not_clamped:  # the operator refuses it, naming the range
            assert (p.hard_min, p.hard_max) == (-2**31, 2**31 - 1), s.name
            assert (p.soft_min, p.soft_max) == (s.min, s.soft_max), s.name
        elif s.type == schema.INT:
            assert (p.hard_min, p.soft_max) == (s.min, s.soft_max), s.name
            assert p.hard_max == (s.max if s.max is not None else 2**31 - 1), s.name


def test_directable_options_give_the_presets_mesh(ext, inputs, tmp_path, capsys):
    """--mode cavernous --steps 5 ... on the command line weather as the same settings from a preset do."""
    common = [*FAST, "--seed", "2", "--quiet"]
    directed = ["--mode", "cavernous", "--steps", "5", "--bubble-radius", "3", "--exposure-strength", "0.5",
                "--exposure-direction", "1", "0", "0", "--hollows", "darken"]
    preset = tmp_path / "directed.py"
    preset.write_text("\n".join([
        "import bpy", "settings = bpy.context.scene.stone_weathering", "settings.mode = 'CAVERNOUS'",
        "settings.steps = 5", "settings.bubble_radius = 3.0", "settings.exposure_strength = 0.5",
        "settings.exposure_direction = (1.0, 0.0, 0.0)", "settings.hollows = 'DARKEN'", ""]), encoding="utf-8")
    by_options, by_preset = tmp_path / "options.ply", tmp_path / "preset.ply"
    run_ = ext.operators.command_line.run
    assert run_([str(inputs["ply"]), str(by_options), *common, *directed]) == 0, capsys.readouterr().err
    assert run_([str(inputs["ply"]), str(by_preset), *common, "--preset", str(preset)]) == 0, capsys.readouterr().err
    plain = tmp_path / "plain.ply"
    assert run_([str(inputs["ply"]), str(plain), *common]) == 0
    a, b, c = (trimesh.load(str(p), process=False) for p in (by_options, by_preset, plain))
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    assert "accessibility" in a.metadata["_ply_raw"]["vertex"]["data"].dtype.names  # hollows ask for it
    assert len(a.vertices) != len(c.vertices) or not np.array_equal(a.vertices, c.vertices)


@pytest.mark.parametrize("preset", ["brick_wall", "granite", "limestone", "marble", "sandstone",
                                    "desert_tafoni", "sea_cliff"])
def test_presets_are_the_operators(ext, scene, preset):
    """A preset run by Blender's preset menu on the scene, and the same file read by command/, give the
    same settings; so do command-line options on top of it."""
    options = _options(ext)
    path = options.PRESET_FOLDER / f"{preset}.py"
    if not path.exists():
        pytest.skip(f"{preset} is not shipped")
    result = bpy.ops.script.execute_preset(filepath=str(path), menu_idname="STONE_WEATHERING_MT_presets")
    assert result == {'FINISHED'}
    read = options.read_preset(path)
    weather_settings = ext.operators.properties.weather_settings
    assert weather_settings(scene.stone_weathering) == options.weather_settings(options.resolve(preset=read))
    args = options.parse_args(["in.ply", "out.ply", "--seed", "5", "--radius", "2.5", "--scale", "0.3",
                               "--mineral", "a:0:0.5:1.2:0.2:0.1,0.2,0.3", "--mineral", "b:0.5:1:0.8",
                               "--correlation-length", "3"])
    props = options.operator_properties(args)
    holder = ext.operators.properties.settings_holder(scene.stone_weathering, **props)
    assert weather_settings(holder) == options.weather_settings(options.resolve(props, read))


# Blender's importers put OBJ and glTF (Y-up files) into its Z-up world and the exporters back; STL and PLY
# stay as they are. The trimesh path must voxelise the same world to give the same mesh.
# glTF is only read here: in this process a glTF export makes the bpy 4.2 module crash at exit (the scripts'
# children leave without the teardown), so glTF writing is compared through the scripts below.
SAME = [("stl", "ply"), ("ply", "ply"), ("obj", "obj"), ("gltf", "ply"), ("two", "obj")]


@pytest.fixture(scope="module")
def slices(tmp_path_factory):
    from PIL import Image

    folder = tmp_path_factory.mktemp("slices")
    rng = np.random.default_rng(1)
    for k in range(1, 12):
        Image.fromarray(rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)).save(folder / f"s{k}.png")
    Image.fromarray(rng.integers(0, 256, (24, 32), dtype=np.uint8)).save(folder / "s12.png")  # grey
    return folder


@pytest.mark.parametrize("src,dst", [*SAME, ("ply", "image_stack")],
                         ids=[*(f"{a}-{b}" for a, b in SAME), "image_stack"])
def test_the_trimesh_path_gives_blenders_mesh(ext, inputs, slices, tmp_path, src, dst, capsys):
    """Both paths in this process, to spare a Blender start per case (the trimesh path imports no bpy, and
    the Blender path is what `blender -c` runs: the children of the tests above run both as scripts)."""
    from scipy.spatial import cKDTree

    options = ["--resolution", "32", "--radius", "2", "--seed", "3", "--quiet"]
    if dst == "image_stack":  # slices read by Pillow and by Blender's loader: the same material
        dst = "ply"
        options += ["--material", "image_stack", "--image-folder", str(slices), "--permute"]
    with_blender, without = tmp_path / f"blender.{dst}", tmp_path / f"trimesh.{dst}"
    assert ext.operators.command_line.run([str(inputs[src]), str(with_blender), *options]) == 0, \
        capsys.readouterr().err
    code, error, _ = _weather_file().command([str(inputs[src]), str(without), *options])
    assert code == 0, error
    a = trimesh.load(str(with_blender), force="mesh", process=False)
    b = trimesh.load(str(without), force="mesh", process=False)
    assert len(a.vertices) == len(b.vertices)
    assert len(a.faces) == len(b.faces)
    # Blender's OBJ writer keeps 6 decimals; the other formats hold single-precision floats.
    gap = max(cKDTree(a.vertices).query(b.vertices)[0].max(), cKDTree(b.vertices).query(a.vertices)[0].max())
    assert gap < 1e-5, gap
    assert b.is_watertight == a.is_watertight
    if dst == "ply":  # the point attributes Blender's PLY exporter writes, at the matching vertices
        nearest = cKDTree(a.vertices).query(b.vertices)[1]
        ra, rb = a.metadata["_ply_raw"]["vertex"]["data"], b.metadata["_ply_raw"]["vertex"]["data"]
        np.testing.assert_array_equal(ra["mineral_index"][nearest], rb["mineral_index"])
        np.testing.assert_allclose(ra["weathering_depth"][nearest], rb["weathering_depth"], atol=1e-6)
        colours = np.asarray(b.visual.vertex_colors, dtype=int)
        assert np.abs(np.asarray(a.visual.vertex_colors, dtype=int)[nearest] - colours).max() <= 1


def test_executor_options_are_the_trimesh_paths(inputs, tmp_path):
    """With bpy importable, --no-blender takes the trimesh path, where --workers applies: with tiles of 8
    every tile is a task that finishes in the worker process; Blender's own path refuses the executor
    options."""
    out = tmp_path / "o.ply"
    code, stdout, stderr = run(inputs["stl"], out, *FAST, "--workers", "1", timeout=60)
    assert code == 2 and "--workers: only without Blender" in stderr, stderr
    code, stdout, stderr, ran = run_counting_pool_tasks(inputs["stl"], out, *FAST, "--resolution", "40",
                                                        "--tile-size", "8", "--no-blender", "--workers", "1",
                                                        tasks=tmp_path / "tasks.json", without_bpy=False)
    assert code == 0 and "tiles on 1 worker process(es)" in stdout, stdout + stderr
    assert_tiles_ran_on_the_workers(ran, workers=1)
    assert trimesh.load(out, process=False).is_watertight


def test_a_saved_preset_reads_as_its_settings(ext, scene, tmp_path):
    """What the preset menu saves (operators.presets.preset_text) command/ reads back as those settings:
    the writer and the ast reader agree on every line."""
    options = _options(ext)
    s = scene.stone_weathering
    s.radius, s.iterations, s.material_source, s.scale, s.jitter = 2.75, 3, 'STRATA', 0.123, 0.7
    s.normal = (0.0, 0.6, 0.8)
    s.minerals[0].radius_scale = 0.65
    s.minerals[1].colour = (0.1, 0.2, 0.3)
    path = tmp_path / "mine.py"
    path.write_text(ext.operators.presets.preset_text(s), encoding="utf-8")
    values = options.resolve(preset=options.read_preset(path))
    assert ext.operators.properties.weather_settings(s) == options.weather_settings(values)


def _weather_file():
    import sys

    from tests.blender.file_command import SCRIPT

    if str(SCRIPT.parent) not in sys.path:
        sys.path.insert(0, str(SCRIPT.parent))
    import weather_file

    return weather_file


@pytest.mark.parametrize("src,dst", [("obj", "obj"), ("two", "gltf"), ("stl", "glb")])
def test_the_two_scripts_agree(inputs, tmp_path, src, dst):
    """As a pipeline runs them: weather_file.py with bpy and in a Python where bpy cannot be imported
    (here also glTF written by both, which the test above leaves out)."""
    from scipy.spatial import cKDTree

    options = ["--resolution", "32", "--radius", "2", "--seed", "3", "--quiet"]
    a, b = tmp_path / f"blender.{dst}", tmp_path / f"trimesh.{dst}"
    assert run(inputs[src], a, *options)[0] == 0
    assert run_without_bpy(inputs[src], b, *options)[0] == 0
    a, b = (trimesh.load(str(p), force="mesh", process=False) for p in (a, b))
    assert len(a.vertices) == len(b.vertices) and len(a.faces) == len(b.faces)
    gap = max(cKDTree(a.vertices).query(b.vertices)[0].max(), cKDTree(b.vertices).query(a.vertices)[0].max())
    assert gap < 1e-5, gap
