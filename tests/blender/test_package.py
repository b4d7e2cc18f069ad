"""The built extension zip: what is in it, and that it installs and runs like "Install from Disk".

NEEDS THE PACKAGE INDEX (PyPI) on the first run: the build fetches the bundled wheels into the
gitignored wheels/ folder; later runs reuse them and work offline. With
``STONE_WEATHERING_OFFLINE=1`` the build never runs pip. A failed download, or an offline build
whose wheels/ is incomplete, skips the zip tests (with the pip output as the reason) on a
developer's machine, and FAILS them under ``CI=true`` or ``STONE_WEATHERING_STRICT=1``: there a skip
would hide that the zips were never built.

Each zip carries the wheels of both Python lines (cp311 for Blender 4.2 to 5.0, cp313 for 5.1 and
later). The install runs in a child interpreter started with ``-I -S`` whose ``sys.path`` holds only
the standard library, ``bpy`` and numpy (which Blender itself bundles). So scipy / scikit-image / edt
/ cc3d can only come from the wheels Blender unpacked out of the zip into the extensions' ``.local``
site-packages -- not from this venv -- and those must be the running Python's line only.
``BLENDER_USER_RESOURCES`` and ``HOME`` point at a temp dir, so nothing is written to the real
Blender user config. Works on bpy 4.2, 5.0 (Python 3.11) and 5.2, 5.3 (Python 3.13).
"""
from __future__ import annotations

import importlib.metadata
import importlib.util
import json
import os
import re
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest

from tests.strict import STRICT

ROOT = Path(__file__).resolve().parents[2]
BUILD_SCRIPT = ROOT / "scripts" / "build_extension.py"
EXTENSION_ID = "stone_weathering"
REPO_MODULE = "stone_weathering_zip_test"
PLATFORM = "linux-x64"
# CPython lines of the Blender releases the manifest admits, and the wheel tag of each.
PYTHON_LINES = {"3.11": "cp311", "3.13": "cp313"}
RUNNING = "%d.%d" % sys.version_info[:2]

# `slow` is the registered marker for heavier tests; the network need is documented above and the
# tests skip instead of failing when the index cannot be reached (except in strict mode).
pytestmark = [pytest.mark.slow]


def _load_build_module():
    spec = importlib.util.spec_from_file_location("build_extension", BUILD_SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("build_extension", module)
    spec.loader.exec_module(module)
    return module


build_extension = _load_build_module()


@pytest.fixture(scope="module")
def dist(tmp_path_factory) -> Path:
    """A fresh build of all platform zips (from the working tree) in a temp dir."""
    if not (ROOT / "__init__.py").is_file():
        pytest.fail("no add-on __init__.py at the checkout root: there is nothing to package")
    out = tmp_path_factory.mktemp("dist")
    cmd = [sys.executable, str(BUILD_SCRIPT), "--output-dir", str(out)]
    if os.environ.get("STONE_WEATHERING_OFFLINE"):
        cmd.append("--offline")
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    if result.returncode != 0:
        text = result.stdout + result.stderr
        if "Needs access to the package index" in text or "--offline: wheels/ lacks" in text:
            reason = f"needs the package index for the wheels:\n{text[-2000:]}"
            if STRICT:
                pytest.fail(f"strict mode (CI or STONE_WEATHERING_STRICT=1): {reason}")
            pytest.skip(reason)
        pytest.fail(f"build_extension.py failed:\n{text}")
    return out


def _load_blender_cli():
    """Blender's own extension tool (bl_pkg/cli/blender_ext.py) of this bpy, as a module."""
    cli, _tags = build_extension.find_blender_ext()
    spec = importlib.util.spec_from_file_location("blender_ext_cli", cli)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _zip_for(dist: Path, platform: str) -> Path:
    manifest = build_extension.read_manifest()
    path = dist / f"{manifest['id']}-{manifest['version']}-{platform.replace('-', '_')}.zip"
    assert path.is_file(), f"missing {path.name}; built: {sorted(p.name for p in dist.iterdir())}"
    return path


# ----------------------------------------------------------------------------------------------
# What is in the zips (no Blender needed)

def test_manifest_declares_the_release_contract():
    manifest = build_extension.read_manifest()
    assert manifest["id"] == EXTENSION_ID
    assert manifest["schema_version"] == "1.0.0"
    assert manifest["blender_version_min"] == "4.2.0"
    assert set(manifest["platforms"]) == {"windows-x64", "linux-x64", "macos-arm64", "macos-x64"}
    assert manifest["permissions"]["files"]
    assert manifest["license"] and manifest["tagline"] and manifest["tags"]
    # The exclusive maximum sits just above the newest line scripts/dev.py tests: bumping that line
    # without the manifest (or the manifest past what is tested) fails here.
    newest = re.search(r'Line\("(\d+)\.(\d+)"', (ROOT / "scripts" / "dev.py").read_text()).groups()
    assert manifest["blender_version_max"] == f"{newest[0]}.{int(newest[1]) + 1}.0"
    names = [Path(w).name for w in manifest["wheels"]]
    assert len(set(names)) == len(names), "a wheel is listed twice"
    assert not any(n.startswith("numpy-") for n in names), "Blender ships numpy; never bundle it"
    assert set(build_extension.PYTHON_VERSIONS) == set(PYTHON_LINES)
    requirements = build_extension.read_requirements()
    parse = build_extension.WheelName.parse
    listed = set()
    for platform in manifest["platforms"]:
        for req in requirements:
            hits = [n for n in names if parse(n).matches(req) and parse(n).serves(platform)]
            if all(parse(n).is_pure for n in hits):
                # Pure Python: one wheel serves both lines.
                assert len(hits) == 1, f"{req.spec} on {platform}: {hits}"
                assert parse(hits[0]).python_tag in ("py3", "py2.py3"), hits[0]
                assert all(parse(hits[0]).serves_python(v) for v in PYTHON_LINES), hits[0]
            else:
                # Compiled: exactly one cpXY-cpXY wheel per line, nothing else for this platform.
                by_line = {}
                for version, tag in PYTHON_LINES.items():
                    line_hits = [n for n in hits if parse(n).python_tag == tag and parse(n).abi_tag == tag]
                    assert len(line_hits) == 1, f"{req.spec} on {platform}, Python {version}: {hits}"
                    assert parse(line_hits[0]).serves_python(version), line_hits[0]
                    assert not any(parse(line_hits[0]).serves_python(other)
                                   for other in PYTHON_LINES if other != version), line_hits[0]
                    by_line[version] = line_hits[0]
                assert sorted(hits) == sorted(by_line.values()), f"{req.spec} on {platform}: {hits}"
            listed.update(hits)
    assert listed == set(names), f"listed wheels no requirement asks for: {sorted(set(names) - listed)}"
    for req in requirements:
        assert req.hashes, f"{req.spec} has no sha256 hashes in requirements-wheels.txt"
        n_files = len({n for n in names if parse(n).matches(req)})
        assert len(req.hashes) == n_files, f"{req.spec}: {len(req.hashes)} hashes for {n_files} wheels"


def test_blender_reads_both_python_lines_from_each_platforms_wheels():
    """Blender refuses an extension unless the running Python is among the versions it derives from
    the wheels (python_versions_from_wheels, checked in repository_filter_skip): each platform's
    zip must declare 3.11 and 3.13, by this bpy's own parser."""
    cli = _load_blender_cli()
    manifest = build_extension.read_manifest()
    expected = {tuple(int(x) for x in v.split(".")) for v in PYTHON_LINES}
    for platform in manifest["platforms"]:
        wheels = cli.paths_filter_wheels_by_platform(manifest["wheels"], platform)
        assert cli.python_versions_from_wheels(wheels) == expected, platform


def test_the_builds_python_rule_is_blenders():
    """WheelName.serves_python decides which wheels the build fetches and checks per line; it must
    agree with the filter this bpy applies before unpacking (for the running Python)."""
    ops = sys.modules.get("bl_pkg.bl_extension_ops")
    if ops is None:
        ops = pytest.importorskip("bl_pkg.bl_extension_ops")
    chooser = getattr(ops, "_extensions_wheel_filter_for_this_system", None)
    if chooser is None:
        pytest.skip("this bpy has no bl_extension_ops._extensions_wheel_filter_for_this_system")
    # This system's own tag, which Blender's platform check passes as is (only Python tags vary here).
    plat = sysconfig.get_platform().replace("-", "_")
    names = [f"a-1.0-{tags}.whl" for tags in (
        f"cp311-cp311-{plat}", f"cp312-cp312-{plat}", f"cp313-cp313-{plat}", f"cp314-cp314-{plat}",
        f"cp310-abi3-{plat}", f"cp312-abi3-{plat}", f"cp314-abi3-{plat}", f"cp39.cp311.cp313-cp311-{plat}",
        "py3-none-any", "py2.py3-none-any", "py311-none-any", "py313-none-any",
    )]
    chosen = {w.rsplit("/", 1)[-1] for w in chooser([f"./wheels/{n}" for n in names])}
    ours = {n for n in names if build_extension.WheelName.parse(n).serves_python(RUNNING)}
    assert ours == chosen


def test_wheels_are_not_committed():
    tracked = subprocess.run(["git", "ls-files", "*.whl", "wheels", "dist"], cwd=ROOT,
                             capture_output=True, text=True).stdout.split()
    assert tracked == []


def test_each_zip_has_only_the_addon_and_its_platform_wheels(dist):
    manifest = build_extension.read_manifest()
    all_wheels = [Path(w).name for w in manifest["wheels"]]
    for platform in manifest["platforms"]:
        path = _zip_for(dist, platform)
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
            inner = tomllib.loads(zf.read("blender_manifest.toml").decode())
        expected = sorted(n for n in all_wheels if build_extension.WheelName.parse(n).serves(platform))
        in_zip = sorted(n[len("wheels/"):] for n in names if n.startswith("wheels/"))
        assert in_zip == expected
        tags = {build_extension.WheelName.parse(n).python_tag for n in in_zip}
        assert set(PYTHON_LINES.values()) <= tags, (platform, in_zip)
        assert inner["build"]["generated"]["platforms"] == [platform]
        assert "__init__.py" in names and "core/__init__.py" in names
        for name in names:
            top = name.split("/", 1)[0]
            assert top not in {"tests", "benchmarks", "scripts", "docs", "dist", "out", "build"}, name
            assert not top.startswith("."), name
            assert "__pycache__" not in name and not name.endswith((".pyc", ".md", ".blend1")), name
            assert name not in {"pytest.ini", "requirements-wheels.txt", "conftest.py"}, name


# ----------------------------------------------------------------------------------------------
# Install from disk into bpy, in an interpreter that cannot see this venv's scipy/skimage

CHILD = r'''
import json, os, sys, traceback
zip_path, repo_dir, allowed, operator_expected = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4] == "1"
sys.path.insert(0, allowed)
report = {"errors": []}
def emit():
    print("@@REPORT@@" + json.dumps(report))
try:
    import bpy
    report["blender"] = bpy.app.version_string
    report["python"] = "%d.%d" % sys.version_info[:2]
    module = "bl_ext.%s.%s" % (REPO_MODULE, EXTENSION_ID)
    prefs = bpy.context.preferences
    prefs.extensions.repos.new(name=REPO_MODULE, module=REPO_MODULE, custom_directory=repo_dir, source='USER')
    result = bpy.ops.extensions.package_install_files(filepath=zip_path, repo=REPO_MODULE, enable_on_install=True)
    report["install_result"] = sorted(result)
    report["enabled"] = module in prefs.addons
    site = bpy.utils.user_resource('EXTENSIONS', path=os.path.join(".local", "lib", "python%d.%d" % sys.version_info[:2], "site-packages"))
    report["site"] = site
    report["site_listing"] = sorted(os.listdir(site)) if os.path.isdir(site) else []
    local_lib = bpy.utils.user_resource('EXTENSIONS', path=os.path.join(".local", "lib"))
    report["local_lib_listing"] = sorted(os.listdir(local_lib)) if os.path.isdir(local_lib) else []
    # Which wheel each unpacked distribution came from: the tags in its WHEEL file.
    wheel_tags = {}
    for entry in report["site_listing"]:
        wheel_file = os.path.join(site, entry, "WHEEL")
        if entry.endswith(".dist-info") and os.path.isfile(wheel_file):
            with open(wheel_file, encoding="utf-8") as fh:
                wheel_tags[entry] = [l.split(":", 1)[1].strip() for l in fh if l.startswith("Tag:")]
    report["wheel_tags"] = wheel_tags
    # The interpreter tag of every compiled module unpacked (e.g. "cpython-313").
    so_tags = set()
    for dirpath, _dirs, files in os.walk(site):
        for f in files:
            parts = f.split(".")
            if parts[-1] in ("so", "pyd") and len(parts) >= 3 and parts[-2].startswith("cpython-"):
                so_tags.add(parts[-2].split("-")[0] + "-" + parts[-2].split("-")[1])
    report["so_tags"] = sorted(so_tags)
    pkg_wheels = os.path.join(repo_dir, EXTENSION_ID, "wheels")
    report["package_wheels"] = sorted(os.listdir(pkg_wheels)) if os.path.isdir(pkg_wheels) else []
    # Blender's own choice of wheels for this system (private API; absent -> not compared).
    ops = sys.modules.get("bl_pkg.bl_extension_ops")
    chooser = getattr(ops, "_extensions_wheel_filter_for_this_system", None)
    report["blender_filter"] = None if chooser is None else sorted(
        w.rsplit("/", 1)[-1] for w in chooser(["./wheels/" + w for w in report["package_wheels"]]))
    report["sys_path_site_packages"] = [p for p in sys.path if "site-packages" in p]
    import importlib
    origins = {}
    for name in ("numpy", "scipy", "scipy.ndimage", "skimage", "skimage.measure", "lazy_loader", "packaging", "edt", "cc3d"):
        mod = importlib.import_module(name)
        origins[name] = getattr(mod, "__file__", None)
    report["origins"] = origins
    import numpy as np, scipy.ndimage, skimage.measure, edt
    report["versions"] = {"numpy": np.__version__, "scipy": __import__("scipy").__version__,
                          "skimage": __import__("skimage").__version__}
    x, y, z = np.mgrid[-8:9, -8:9, -8:9]
    ball = (x * x + y * y + z * z) <= 36
    verts, faces, _n, _v = skimage.measure.marching_cubes(ball.astype(np.float32), 0.5)
    report["marching_cubes"] = [int(len(verts)), int(len(faces))]
    report["edt_max"] = [float(scipy.ndimage.distance_transform_edt(ball).max()), float(edt.edt(ball).max())]
    import cc3d
    report["cc3d_pieces"] = int(cc3d.connected_components(ball, return_N=True)[1])
    pkg = importlib.import_module(module)
    report["package_file"] = pkg.__file__
    core = importlib.import_module(module + ".core")
    report["core_file"] = core.__file__
    report["has_operator"] = hasattr(bpy.types, "OBJECT_OT_weather_stone")
    if operator_expected:
        scene = bpy.context.scene
        cube = bpy.data.objects.get("Cube")
        if cube is None:
            bpy.ops.mesh.primitive_cube_add()
            cube = bpy.context.active_object
        for obj in bpy.context.view_layer.objects:
            obj.select_set(obj == cube)
        bpy.context.view_layer.objects.active = cube
        before = set(bpy.data.objects.keys())
        kwargs = {}
        props = bpy.ops.object.weather_stone.get_rna_type().properties
        if "resolution" in props.keys():
            kwargs["resolution"] = max(int(props["resolution"].hard_min), 24)
        report["operator_kwargs"] = kwargs
        report["operator_result"] = sorted(bpy.ops.object.weather_stone(**kwargs))
        new = sorted(set(bpy.data.objects.keys()) - before)
        report["new_objects"] = new
        report["new_polygons"] = [len(bpy.data.objects[n].data.polygons) for n in new if bpy.data.objects[n].type == 'MESH']
        # Which module actually ran it: the installed package, not the checkout.
        op_cls = bpy.types.OBJECT_OT_weather_stone
        report["operator_module"] = getattr(op_cls, "__module__", "")
except Exception:
    report["errors"].append(traceback.format_exc())
emit()
'''


def _allowed_dir(tmp: Path) -> Path:
    """A sys.path entry that offers only bpy and numpy from this interpreter."""
    allowed = tmp / "allowed"
    allowed.mkdir()
    for name in ("bpy", "numpy"):
        spec = importlib.util.find_spec(name)
        assert spec is not None and spec.origin, f"{sys.executable} lacks {name}"
        pkg_dir = Path(spec.origin).parent
        (allowed / name).symlink_to(pkg_dir, target_is_directory=True)
        libs = pkg_dir.parent / f"{name}.libs"  # vendored shared libraries of manylinux wheels
        if libs.is_dir():
            (allowed / libs.name).symlink_to(libs, target_is_directory=True)
    return allowed


def install_zip(zip_path: Path, tmp: Path) -> dict:
    """Install `zip_path` into this interpreter's bpy in an isolated child; return its report."""
    with zipfile.ZipFile(zip_path) as zf:
        operator_expected = "operators/weather_stone.py" in zf.namelist()
    repo_dir = tmp / "repo"
    repo_dir.mkdir()
    child = tmp / "child.py"
    child.write_text(f"REPO_MODULE = {REPO_MODULE!r}\nEXTENSION_ID = {EXTENSION_ID!r}\n" + CHILD)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "BLENDER_"))}
    env.update(HOME=str(tmp / "home"), BLENDER_USER_RESOURCES=str(tmp / "user"))
    cmd = [sys.executable, "-I", "-S", str(child), str(zip_path), str(repo_dir),
           str(_allowed_dir(tmp)), "1" if operator_expected else "0"]
    result = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp, timeout=900)
    m = re.search(r"^@@REPORT@@(.*)$", result.stdout, re.MULTILINE)
    assert m, f"child crashed (rc={result.returncode}):\n{result.stdout}\n{result.stderr}"
    report = json.loads(m.group(1))
    report["operator_expected"] = operator_expected
    report["user_dir"] = str(tmp / "user")
    report["repo_dir"] = str(repo_dir)
    report["output"] = (result.stdout + result.stderr)[-4000:]
    return report


@pytest.fixture(scope="module")
def installed(dist, tmp_path_factory) -> dict:
    if RUNNING not in PYTHON_LINES:
        pytest.fail(f"no Blender this extension ships wheels for runs Python {RUNNING}; "
                    f"the lines are {sorted(PYTHON_LINES)}")
    return install_zip(_zip_for(dist, PLATFORM), tmp_path_factory.mktemp("install"))


def _no_errors(report):
    assert not report["errors"], "\n".join(report["errors"]) + "\n" + report["output"]


def test_zip_installs_and_enables(installed):
    _no_errors(installed)
    assert installed["install_result"] == ["FINISHED"], installed["output"]
    assert installed["enabled"], installed["output"]
    installed_dir = Path(installed["repo_dir"]) / EXTENSION_ID
    assert Path(installed["package_file"]).resolve() == (installed_dir / "__init__.py").resolve()
    assert Path(installed["core_file"]).resolve().is_relative_to(installed_dir.resolve())


def test_wheels_were_unpacked_into_the_extension_site_packages(installed):
    _no_errors(installed)
    assert installed["python"] == RUNNING
    site = Path(installed["site"])
    assert site.resolve().is_relative_to(Path(installed["user_dir"]).resolve())
    assert site.parent.name == f"python{RUNNING}", site
    listing = {n.lower(): n for n in installed["site_listing"]}
    this_tag = PYTHON_LINES[RUNNING]
    for req in build_extension.read_requirements():
        dist_info = f"{req.name.replace('-', '_')}-{req.version}.dist-info"
        assert dist_info.lower() in listing, (dist_info, sorted(listing))
        tags = installed["wheel_tags"][listing[dist_info.lower()]]
        assert tags, dist_info
        for tag in tags:
            python_tag, abi_tag, _platform = tag.split("-")
            if abi_tag == "none":
                assert python_tag.startswith("py3"), (dist_info, tags)
            else:
                assert (python_tag, abi_tag) == (this_tag, this_tag), (dist_info, tags)
    # Only one distribution per project: the other line's wheel was not unpacked over it.
    assert len([n for n in listing if n.endswith(".dist-info")]) == len(build_extension.read_requirements())
    # Nothing from this venv's site-packages is visible to the child.
    assert [p for p in installed["sys_path_site_packages"] if Path(p) != site] == []


def test_only_the_running_pythons_wheels_were_unpacked(installed):
    _no_errors(installed)
    this_tag = PYTHON_LINES[RUNNING]
    # The zip gave the installed package both lines ...
    package_tags = {build_extension.WheelName.parse(n).python_tag for n in installed["package_wheels"]}
    assert set(PYTHON_LINES.values()) <= package_tags, installed["package_wheels"]
    # ... and Blender unpacked only this one: no site-packages for the other Python, no module
    # compiled for it.
    assert installed["local_lib_listing"] == [f"python{RUNNING}"], installed["local_lib_listing"]
    assert installed["so_tags"] == [f"cpython-{this_tag[2:]}"], installed["so_tags"]


def test_blender_chooses_the_wheels_the_build_expects(installed):
    """build_extension.WheelName.serves_python mirrors Blender's filter; check it against the real one."""
    _no_errors(installed)
    if installed["blender_filter"] is None:
        pytest.skip("this bpy has no bl_extension_ops._extensions_wheel_filter_for_this_system")
    expected = sorted(
        n for n in installed["package_wheels"]
        if build_extension.WheelName.parse(n).serves(PLATFORM)
        and build_extension.WheelName.parse(n).serves_python(RUNNING)
    )
    assert installed["blender_filter"] == expected


def test_wheel_modules_load_from_the_extension_site_packages(installed):
    _no_errors(installed)
    site = Path(installed["site"]).resolve()
    for name in ("scipy", "scipy.ndimage", "skimage", "skimage.measure", "lazy_loader", "packaging", "edt", "cc3d"):
        origin = Path(installed["origins"][name]).resolve()
        assert origin.is_relative_to(site), f"{name} came from {origin}, not {site}"
    # numpy is Blender's own, never a bundled wheel.
    assert not Path(installed["origins"]["numpy"]).resolve().is_relative_to(site)
    assert installed["versions"]["numpy"] == importlib.metadata.version("numpy")
    pins = {build_extension.normalise(r.name): r.version for r in build_extension.read_requirements()}
    assert installed["versions"]["scipy"] == pins["scipy"]
    assert installed["versions"]["skimage"] == pins["scikit-image"]
    n_verts, n_faces = installed["marching_cubes"]
    assert n_verts > 100 and n_faces > 100
    scipy_max, edt_max = installed["edt_max"]
    assert scipy_max == pytest.approx(edt_max) and scipy_max > 5
    assert installed["cc3d_pieces"] == 1


def test_operator_runs_from_the_installed_package(installed):
    _no_errors(installed)
    assert installed["operator_expected"], "the zip lacks operators/weather_stone.py"
    assert installed["has_operator"]
    assert installed["operator_module"].startswith(f"bl_ext.{REPO_MODULE}.{EXTENSION_ID}"), installed
    assert installed["operator_result"] == ["FINISHED"], installed["output"]
    assert installed["new_objects"], installed
    assert installed["new_polygons"] and min(installed["new_polygons"]) > 0, installed
