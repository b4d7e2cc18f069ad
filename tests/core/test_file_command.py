"""The file command without Blender: scripts/weather_file.py with trimesh, in a child where `import bpy`
fails (even in a venv that has the bpy module), and command/'s options, presets and settings.

The same command with Blender, and the two giving the same mesh, are tests/blender/test_weather_file.py's.
"""
from __future__ import annotations

import sys
import types
from pathlib import Path

import numpy as np
import pytest

from command import options, values
from core.job.run import weather_mesh
from core.settings import MIN_TILE, WeatherSettings
from tests.blender.file_command import (FAST, assert_tiles_ran_on_the_workers, run_counting_pool_tasks,
                                        run_without_bpy, write_bad_files, write_inputs)

trimesh = pytest.importorskip("trimesh")  # a development requirement: the file command's reader and writer

PRESETS = sorted(options.PRESET_FOLDER.glob("*.py"))


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    return write_inputs(tmp_path_factory.mktemp("file_command_inputs"))


def test_stl_to_watertight_ply_at_64(inputs, tmp_path):
    """The issue's 'done when': a watertight PLY at resolution 64, with the mineral colours."""
    out = tmp_path / "out.ply"
    code, stdout, stderr = run_without_bpy(inputs["stl"], out, "--resolution", "64")
    assert code == 0, stdout[-2000:] + stderr[-2000:]
    mesh = trimesh.load(out, process=False)
    assert mesh.is_watertight and len(mesh.faces) > 5000
    colours = np.asarray(mesh.visual.vertex_colors)
    assert colours.shape[0] == len(mesh.vertices) and np.ptp(colours[:, :3]) > 0, "no mineral colours"
    assert "wrote" in stdout and not list(tmp_path.glob(".*partial")), "the temporary file stays behind"


@pytest.mark.parametrize("ext", ["obj", "glb", "gltf"])
def test_formats(inputs, tmp_path, ext):
    out = tmp_path / f"weathered.{ext}"
    code, stdout, stderr = run_without_bpy(inputs[ext], out, *FAST, "--seed", "3")
    assert code == 0, stdout[-2000:] + stderr[-2000:]
    mesh = trimesh.load(str(out), force="mesh", process=True)
    assert mesh.is_watertight and len(mesh.faces) > 500
    lo, hi = inputs["bounds"]
    # Y-up in, Y-up out: the result lies where the input does (weathering only removes, up to a voxel).
    tol = 1.5 * float(np.max(hi - lo)) / 28
    assert np.all(mesh.bounds[0] >= lo - tol) and np.all(mesh.bounds[1] <= hi + tol), mesh.bounds
    assert 0.5 < mesh.volume / (4.0 / 3.0 * np.pi + 1.0) < 1.02


def test_every_mesh_and_the_same_as_weather_mesh(inputs, tmp_path):
    """Two meshes in a file: each weathered on its own by core.weather_mesh (no second pipeline),
    in the world Blender's glTF importer makes (Z-up), and written back Y-up."""
    out = tmp_path / "two.glb"
    code, stdout, stderr = run_without_bpy(inputs["two"], out, *FAST)
    assert code == 0, stdout[-2000:] + stderr[-2000:]
    scene = trimesh.load(str(out), force="scene", process=False)
    assert sorted(scene.geometry) == ["box_weathered", "sphere_weathered"]
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    box.apply_translation((2.5, 0.0, 0.0))
    z_up = box.vertices[:, [0, 2, 1]] * (1.0, -1.0, 1.0)
    values = options.resolve({"resolution": 28, "radius": 1.5, "smoothing": 0.5, "keep_original": True})
    direct = weather_mesh(z_up.astype(np.float32).astype(np.float64), box.faces,
                                   options.weather_settings(values))
    written = scene.geometry["box_weathered"].vertices
    assert len(written) == len(direct.vertices)
    assert np.abs(written - direct.vertices[:, [0, 2, 1]] * (1.0, 1.0, -1.0)).max() < 1e-5


def test_sequence_writes_one_file_per_step(inputs, tmp_path):
    out = tmp_path / "aging.ply"
    code, stdout, stderr = run_without_bpy(inputs["ply"], out, *FAST, "--iterations", "3", "--sequence")
    assert code == 0, stdout[-2000:] + stderr[-2000:]
    steps = [trimesh.load(tmp_path / f"aging_{k}.ply", process=False) for k in (1, 2, 3)]
    assert not out.exists()
    assert all(m.is_watertight for m in steps)
    volumes = [m.volume for m in steps]
    assert volumes[0] > volumes[1] > volumes[2], volumes
    # The last step is what the plain run with three iterations writes.
    plain = tmp_path / "plain.ply"
    assert run_without_bpy(inputs["ply"], plain, *FAST, "--iterations", "3")[0] == 0
    np.testing.assert_array_equal(trimesh.load(plain, process=False).vertices, steps[2].vertices)


def test_presets(inputs, tmp_path):
    code, stdout, _ = run_without_bpy("--list-presets")
    assert code == 0 and stdout.split() == [p.stem for p in PRESETS]
    out, plain = tmp_path / "granite.ply", tmp_path / "plain.ply"
    assert run_without_bpy(inputs["ply"], out, "--preset", "granite", *FAST)[0] == 0
    assert run_without_bpy(inputs["ply"], plain, *FAST)[0] == 0
    a, b = trimesh.load(out, process=False), trimesh.load(plain, process=False)
    assert len(a.vertices) != len(b.vertices) or not np.allclose(a.vertices, b.vertices)
    code, _, stderr = run_without_bpy(inputs["ply"], tmp_path / "x.ply", "--preset", "no_such_stone", *FAST)
    assert code == 2 and "no_such_stone" in stderr and "available" in stderr and "granite" in stderr


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory):
    return write_bad_files(tmp_path_factory.mktemp("file_command_bad"))


def test_exit_codes(inputs, bad_files, tmp_path, capsys):
    """Each refusal's exit code and one line. The file command runs in this process here (its trimesh path
    imports no bpy: the children above prove it); one child shows how the line reaches stderr."""
    weather_file = _weather_file()
    out = tmp_path / "out.obj"

    def command(*args):
        code, error, _ = weather_file.command([*map(str, args[:2]), *FAST, *map(str, args[2:])],
                                              say=lambda *_: None)
        return code, error or capsys.readouterr().err  # argparse prints its own refusal

    for name in ("garbage.obj", "empty.ply", "noise.ply", "noise.stl", "noise.glb", "header_only.stl"):
        code, error = command(bad_files / name, out)
        assert code == 3 and name in error and "\n" not in error.strip(), (name, code, error)
    cases = [
        ((tmp_path / "missing.obj", out), [], "no such file"),
        ((inputs["obj"], tmp_path / "o.xyz"), [], "unknown extension"),
        ((inputs["obj"], tmp_path / "no" / "dir" / "o.obj"), [], "does not exist"),
        ((inputs["obj"], inputs["obj"]), [], "is the input"),
        ((inputs["obj"], out), ["--resolution", "1"], "--resolution must be a whole number from 8"),
        ((inputs["obj"], out), ["--radius", "lots"], "--radius"),
        ((inputs["obj"], out), ["--mineral", "a:b"], "NAME:LOWER:UPPER"),
        ((inputs["obj"], tmp_path / "o.glb"), ["--bake", "64"], "--bake needs Blender"),
        ((inputs["obj"], out), ["--target-faces", "500"], "--target-faces needs Blender"),
    ]
    for (src, dst), extra, message in cases:
        code, error = command(src, dst, *extra)
        assert code == 2 and message in error, (extra, code, error)
    code, error = command(inputs["obj"], out, "--material", "image_stack")
    assert code == 4 and "Image Stack needs an image folder" in error, error
    code, error = command(inputs["obj"], out, "--mineral", "a:0:0.3:1", "--mineral", "b:0.6:1:1")
    assert code == 4 and "gap between 'a' and 'b'" in error, error
    assert not out.exists()
    with pytest.MonkeyPatch.context() as patch:  # the Blender path's budget: the same variable, the same line
        patch.setenv("STONE_WEATHERING_MEMORY_LIMIT", "1000000")
        code, error = command(inputs["obj"], out)
    assert code == 4 and "would need about" in error and "but only 976.6 KiB is available" in error, error
    code, stdout, stderr = run_without_bpy(bad_files / "noise.stl", out, *FAST)
    assert code == 3 and stderr.startswith("weather_file.py: error: input ") and len(stderr.splitlines()) == 1


def _weather_file():
    sys.path.insert(0, str(Path(options.__file__).resolve().parents[1] / "scripts"))
    try:
        import weather_file
    finally:
        sys.path.pop(0)
    return weather_file


def test_unwritable_output_is_exit_5(inputs, tmp_path):
    """The writer failing after the weathering: here the name is taken by a folder the rename cannot replace,
    created once the paths were checked (a race a pipeline can hit)."""
    weather_file = _weather_file()
    result = weather_mesh(*_tetrahedron(), WeatherSettings(resolution=16, radius=0))
    target = tmp_path / "taken.ply"
    (target / "inside").mkdir(parents=True)
    with pytest.raises(options.Failure) as refused:
        weather_file.write_meshes(options, target, [("t", result)])
    assert refused.value.code == options.EXIT_WRITE and "could not be written" in str(refused.value)
    assert not list(tmp_path.glob(".*partial"))


def _tetrahedron():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    return v, np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


# ------------------------------------------------------------------------------- presets and settings

class _Recorder(types.SimpleNamespace):
    """What a preset does to Blender's scene settings, with single-precision floats as Blender stores."""

    def __setattr__(self, name, value):
        super().__setattr__(name, options.single(value))


class _Minerals(list):
    def add(self):
        row = _Recorder(**options.MINERAL_DEFAULTS)
        self.append(row)
        return row


@pytest.mark.parametrize("path", PRESETS, ids=lambda p: p.stem)
def test_read_preset_is_running_it(path, monkeypatch):
    """Reading a preset with ast gives what running it in Blender sets (here on a recording fake bpy)."""
    settings = _Recorder(**{k: v for k, v in options.DEFAULTS.items() if k != "minerals"})
    object.__setattr__(settings, "minerals",
                       _Minerals(_Recorder(**row) for row in options.DEFAULTS["minerals"]))
    settings.active_mineral_index = 0
    fake = types.ModuleType("bpy")
    fake.context = types.SimpleNamespace(scene=types.SimpleNamespace(stone_weathering=settings))
    monkeypatch.setitem(sys.modules, "bpy", fake)
    exec(compile(path.read_text(encoding="utf-8"), str(path), "exec"), {"__name__": "__main__"})
    ran = {k: getattr(settings, k) for k in options.DEFAULTS if k != "minerals"}
    ran["minerals"] = tuple(vars(m) for m in settings.minerals)
    assert options.resolve(preset=options.read_preset(path)) == ran
    assert options.weather_settings(ran) == options.weather_settings(options.resolve(preset=options.read_preset(path)))


def test_read_preset_refuses_code(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import bpy\nsettings = bpy.context.scene.stone_weathering\nimport os\nos.remove('x')\n")
    with pytest.raises(options.Failure, match="line 4: not a settings line"):
        options.read_preset(bad)
    bad.write_text("settings.radius = 'big'\n")
    with pytest.raises(options.Failure, match="line 1: radius: expected a number"):
        options.read_preset(bad)
    bad.write_text("settings.no_such = 1\n")
    with pytest.raises(options.Failure, match="unknown setting 'no_such'"):
        options.read_preset(bad)


def test_defaults_are_the_engine_defaults():
    """With no options the settings are WeatherSettings' own defaults (up to single precision)."""
    built = options.weather_settings(options.resolve())
    plain = WeatherSettings()
    assert built.resolution == plain.resolution and built.iterations == plain.iterations
    assert built.correlation_length is None and not built.keep_steps
    assert [m.name for m in built.minerals] == [m.name for m in plain.minerals]
    np.testing.assert_allclose([built.radius, built.smoothing, built.drop_fragments, built.material.scale],
                               [plain.radius, plain.smoothing, plain.drop_fragments, plain.material.scale],
                               rtol=1e-7)


def test_image_stack(inputs, tmp_path):
    """Slices read with Pillow: 8-bit ones weather (tests/blender compares them with Blender's reading);
    a 16-bit one is refused as Blender's."""
    from PIL import Image

    rng = np.random.default_rng(1)
    folder = tmp_path / "slices"
    folder.mkdir()
    for k in range(1, 11):  # s1 ... s10: natural order, not s1, s10, s2
        Image.fromarray(rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)).save(folder / f"s{k}.png")
    out = tmp_path / "stack.ply"
    code, stdout, stderr = run_without_bpy(inputs["ply"], out, *FAST, "--material", "image_stack",
                                           "--image-folder", folder, "--permute")
    assert code == 0, stdout[-2000:] + stderr[-2000:]
    assert trimesh.load(out, process=False).is_watertight
    Image.fromarray(rng.integers(0, 65535, (20, 30), dtype=np.uint16)).save(folder / "s11.png")
    code, _, stderr = run_without_bpy(inputs["ply"], out, *FAST, "--material", "image_stack",
                                      "--image-folder", folder)
    assert code == 2 and "'s11.png'" in stderr and "need Blender" in stderr, stderr


def test_executor_options(inputs, tmp_path):
    """--workers gives each mesh's tiles worker processes without Blender: with tiles of 8 every tile is a
    task that finishes in one of the two workers, and the mesh is the dense job's; the options are
    refused where they cannot apply."""
    from scipy.spatial import cKDTree

    out, plain = tmp_path / "pool.ply", tmp_path / "plain.ply"
    options = ["--resolution", "40", "--radius", "1.5", "--smoothing", "0.5"]
    code, stdout, stderr, ran = run_counting_pool_tasks(inputs["stl"], out, *options, "--tile-size", "8",
                                                        "--workers", "2", tasks=tmp_path / "tasks.json",
                                                        without_bpy=True)
    assert code == 0, stdout[-2000:] + stderr[-2000:]
    assert "tiles on 2 worker process(es)" in stdout
    assert_tiles_ran_on_the_workers(ran, workers=2)
    assert run_without_bpy(inputs["stl"], plain, *options)[0] == 0  # dense (automatic), in the command's process
    a, b = trimesh.load(out, process=False), trimesh.load(plain, process=False)
    assert len(a.vertices) == len(b.vertices) and len(a.faces) == len(b.faces)
    gap, twin = cKDTree(b.vertices).query(a.vertices)
    assert gap.max() < 1e-6 and len(np.unique(twin)) == len(twin)
    code, _, stderr = run_without_bpy(inputs["stl"], out, *FAST, "--workers", "0")
    assert code == 2 and "--workers must be a whole number ≥ 1" in stderr
    code, _, stderr = run_without_bpy(inputs["stl"], out, *FAST, "--workers", "2", "--scheduler", "tcp://x:1")
    assert code == 2 and "not both" in stderr


def _out_of_range():
    """(option's arguments, its name) for a value just outside each range core.options declares that the
    command line can reach, and the tile sizes the pipeline refuses between 0 (automatic) and its minimum."""
    flags = {a.dest: a.option_strings[0] for a in options.build_parser()._actions if a.option_strings}
    cases = []
    for name, (low, high) in values.RANGES.items():
        if name not in flags:
            continue
        default = values.DEFAULTS.get(name, values.COMMAND_ONLY.get(name))
        whole = isinstance(default, int)
        count = len(default) if isinstance(default, tuple) else 1
        outside = []
        if low > (values.INT_MIN if whole else -values.FLT_MAX):
            outside.append(low - 1 if whole or low >= 1 else (-1.0 if low == 0 else 0.0))
        if high < (values.INT_MAX if whole else values.FLT_MAX):
            outside.append(high + 1)
        for value in outside:
            cases.append(([flags[name], *[f"{value:g}"] * count], flags[name]))
    for tile in (1, MIN_TILE - 1):
        cases.append((["--tile-size", str(tile)], "--tile-size"))
    return cases


def test_range_errors_exit_2_before_the_file_is_read(inputs, tmp_path):
    """Issue 19, item 16: every value outside its range is refused with exit 2 and one line naming the
    option, before the input is read (a tile size of 3 used to be refused by the pipeline: exit 4, after
    reading); an empty INPUT or OUTPUT says it is empty."""
    weather_file = _weather_file()
    out = tmp_path / "out.ply"
    cases = _out_of_range()
    assert {"--resolution", "--radius", "--iterations", "--smoothing", "--tile-size"} <= {c[1] for c in cases}
    for extra, flag in cases:
        said = []
        code, error, _ = weather_file.command([str(inputs["stl"]), str(out), *extra],
                                              say=lambda *a: said.append(" ".join(map(str, a))))
        assert code == 2 and error.startswith(f"{flag} must be") and "\n" not in error, (extra, code, error)
        assert not any(line.startswith("reading") for line in said), (extra, said)
    assert not out.exists()
    for argv, what in (([str(inputs["stl"]), ""], "OUTPUT"), (["", str(out)], "INPUT"), (["  ", str(out)], "INPUT")):
        code, error, _ = weather_file.command(argv, say=lambda *_: None)
        assert code == 2 and error.startswith(f"{what} is empty"), (argv, code, error)


def test_a_sequence_step_that_is_the_input_is_refused(inputs, tmp_path):
    """Issue 19, item 17's file-command half: --sequence writes OUTPUT_1 … OUTPUT_N, so `a_1.ply a.ply
    --sequence` would replace its input with step 1. Refused with exit 2 before reading; the input stays."""
    weather_file = _weather_file()
    src = tmp_path / "stone_2.ply"
    src.write_bytes(inputs["ply"].read_bytes())
    said = []
    code, error, _ = weather_file.command([str(src), str(tmp_path / "stone.ply"), *FAST, "--iterations", "3",
                                           "--sequence"], say=lambda *a: said.append(" ".join(map(str, a))))
    assert code == 2 and error == (f"output {tmp_path / 'stone.ply'}: --sequence would write step 2 to {src}, "
                                   "which is the input; write to a new name"), error
    assert not any(line.startswith("reading") for line in said)
    assert src.read_bytes() == inputs["ply"].read_bytes() and not (tmp_path / "stone_1.ply").exists()
# ------------------------------------------------------------------- every Blender-free setting an option

def _settings(*argv):
    props = options.operator_properties(options.parse_args(["in.ply", "out.ply", *argv]))
    options.check_ranges(props)
    return props, options.weather_settings(options.resolve(props))


def test_every_blender_free_setting_reaches_the_settings():
    """Each directable option sets its operator property and the engine's setting (the same name with
    dashes); the older --material and --correlation-length still do what they did."""
    props, s = _settings("--mode", "cavernous", "--steps", "5", "--bubble-radius", "3", "--exposure-strength",
                         "0.5", "--exposure-direction", "1", "0", "0", "--interpolate", "--tile-size", "16")
    assert (s.mode, s.steps, s.bubble_radius, s.exposure_strength) == ("cavernous", 5, 3.0, 0.5)
    assert s.exposure_direction == (1.0, 0.0, 0.0) and s.material.interpolate and s.tile_size == 16
    assert _settings("--mode", "SPHEROIDAL")[1].mode == "spheroidal"  # either case
    assert _settings("--accessibility")[1].accessibility
    assert _settings("--hollows", "moss")[1].accessibility  # the hollows read the attribute
    assert _settings("--materials", "minerals")[0]["materials"] == "MINERALS"
    assert _settings("--material", "strata")[1].material.kind == "strata"
    assert _settings("--material-source", "bricks")[1].material.kind == "bricks"
    props, s = _settings("--correlation-length", "3")
    assert props["auto_correlation"] is False and s.correlation_length == 3.0
    assert _settings("--no-auto-correlation")[1].correlation_length == options.DEFAULTS["correlation_length"]
    assert _settings()[1] == options.weather_settings(options.resolve())
    for argv, message in ((["--steps", "-1"], "--steps must be a whole number from 0 to 10000"),
                          (["--exposure-strength", "2"], "--exposure-strength must be a number from 0 to 1"),
                          (["--bubble-radius", "0.5"], "--bubble-radius must be a number from 1 to 128")):
        with pytest.raises(options.Failure, match=message):
            _settings(*argv)


def test_directable_options_weather_as_the_preset_does(inputs, tmp_path):
    """Without Blender too: --mode cavernous --steps 5 ... writes the mesh a preset of the same settings does."""
    preset = tmp_path / "directed.py"
    preset.write_text("\n".join([
        "import bpy", "settings = bpy.context.scene.stone_weathering", "settings.mode = 'CAVERNOUS'",
        "settings.steps = 5", "settings.bubble_radius = 3.0", "settings.exposure_strength = 0.5",
        "settings.exposure_direction = (1.0, 0.0, 0.0)", ""]), encoding="utf-8")
    by_options, by_preset, plain = tmp_path / "options.ply", tmp_path / "preset.ply", tmp_path / "plain.ply"
    directed = ["--mode", "cavernous", "--steps", "5", "--bubble-radius", "3", "--exposure-strength", "0.5",
                "--exposure-direction", "1", "0", "0"]
    weather_file = _weather_file()
    for out, extra in ((by_options, directed), (by_preset, ["--preset", str(preset)]), (plain, [])):
        code, error, _ = weather_file.command([str(inputs["ply"]), str(out), *FAST, "--quiet", *extra])
        assert code == 0, error
    a, b, c = (trimesh.load(p, process=False) for p in (by_options, by_preset, plain))
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    assert len(a.vertices) != len(c.vertices) or not np.array_equal(a.vertices, c.vertices)


def test_bedding_joints_and_runoff_from_the_command_line(inputs, tmp_path):
    """Issue 24's settings as options: a PLY with the wetness property, dry underneath."""
    out = tmp_path / "strata.ply"
    code, stdout, stderr = run_without_bpy(inputs["stl"], out, *FAST, "--anisotropy", "3", "--bedding", "0", "0", "1",
                                           "--joint-sets", "2", "--joint-width", "0.1", "--runoff", "0.8",
                                           "--wetness")
    assert code == 0, stdout[-2000:] + stderr[-2000:]
    ply = trimesh.load(out, process=False)
    wet = np.asarray(ply.metadata["_ply_raw"]["vertex"]["data"]["wetness"], np.float32)
    assert wet.shape == (len(ply.vertices),) and 0 <= wet.min() and wet.max() <= 1 and wet.max() > 0
    code, stdout, stderr = run_without_bpy(inputs["stl"], tmp_path / "bad.ply", *FAST, "--runoff", "2")
    assert code == 2 and "runoff" in stderr
