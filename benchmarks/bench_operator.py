"""The whole Weather Stone operator vs Blender's own Geometry Nodes opening (issue 4). Prints ratios; not a test.

    .venv-bpy50/bin/python benchmarks/bench_operator.py           # N = 120 and 230: best of 2 node runs, 5 operator runs
    .venv-bpy50/bin/python benchmarks/bench_operator.py --quick   # N = 120 only, once each

Scene: factory startup, the cube deleted, Suzanne with a Subdivision Surface modifier (levels 2) applied,
so the operator and the node setup get the identical mesh. For N in (120, 230): voxel size h = longest
bounding-box extent / N, r = 6 voxels (6 h in world units).

* Geometry Nodes baseline (Blender 5.0 grid nodes; the 4.x volume nodes as a fallback): a modifier on a
  copy of Suzanne, Group Input → Mesh to SDF Grid (h, band width 8 voxels, ``--band``) → SDF Grid Offset
  (−r h, erosion) → SDF Grid Offset (+r h, dilation) → Grid to Mesh (threshold 0) → Group Output. Timed
  from adding the modifier through the evaluated depsgraph to the evaluated mesh (`to_mesh()`). Band 8 is
  the narrowest band the issue names and the fastest setup (same surface as band 16, about half the
  time), so it is the target; band 16 is timed once per N for information.
* Operator: ``bpy.ops.object.weather_stone(resolution=N, radius=6, iterations=1, keep_original=True,
  target_faces=0)`` on Suzanne selected and active, timed end to end (reading the evaluated mesh,
  voxelise, material, weather, meshing, attributes, building the new object and its material).

Both are warmed up once at N = 40 first (the operator's first call in a session pays ~0.5 s of lazy
imports; the warm-up prints it). Per N it prints both times (wall clock and process CPU), the ratio GN / operator against the 10× target,
face counts and volumes, then where the operator's time goes: the core pipeline's per-step timings
(``WeatheredMesh.stats['timings']``, captured by wrapping ``pipeline.weather_mesh`` for the call) and a
direct call of ``core.pipeline.weather_mesh`` on the same arrays, which separates Blender-side overhead.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import os
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import bpy  # noqa: E402
import numpy as np  # noqa: E402

from scripts.blender_setup import enable_extension, extension_module  # noqa: E402

RADIUS_VOXELS = 6
T_SPEEDUP = 10.0
BAND = 8  # the narrowest band the issue names (8-16 voxels): the fastest node setup, so the hardest target
BAND_INFO = 16  # the widest; timed once per N for information (same surface, about 2x slower)
ISSUE_GN = {120: (5.0, 8.0), 230: (31.0, 31.0)}  # s, the issue's figures for the node setup on this machine


def load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


class Clock:
    """Wall clock and process CPU time (all threads) of a block."""

    def __enter__(self):
        self.w0, self.c0 = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self.w0
        self.cpu = time.process_time() - self.c0


# --------------------------------------------------------------------------------------------- scene

def build_scene():
    bpy.ops.wm.read_homefile(use_factory_startup=True)
    enable_extension()
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    bpy.ops.mesh.primitive_monkey_add()
    suzanne = bpy.context.active_object
    modifier = suzanne.modifiers.new("Subdivision", 'SUBSURF')
    modifier.levels = 2
    modifier.render_levels = 2
    bpy.ops.object.modifier_apply(modifier=modifier.name)
    return suzanne


def volume(mesh) -> float:
    """Enclosed volume (divergence theorem over the triangles); object space, objects here are untransformed."""
    v, t = extension_module().operators.mesh_io.mesh_arrays(mesh)
    if len(t) == 0:
        return 0.0
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def select_only(obj):
    for other in bpy.context.selected_objects:
        other.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj


def remove_object(obj):
    mesh = obj.data
    bpy.data.objects.remove(obj)
    if mesh is not None and mesh.users == 0:
        bpy.data.meshes.remove(mesh)


# --------------------------------------------------------------------------------------------- GN baseline

def has_node(idname: str) -> bool:
    return hasattr(bpy.types, idname)


def opening_group(h: float, r_world: float, band: int):
    """The node opening; returns (node group, description of the nodes used)."""
    group = bpy.data.node_groups.new("Opening", 'GeometryNodeTree')
    group.interface.new_socket(name="Geometry", in_out='INPUT', socket_type='NodeSocketGeometry')
    group.interface.new_socket(name="Geometry", in_out='OUTPUT', socket_type='NodeSocketGeometry')
    nodes, links = group.nodes, group.links
    gin = nodes.new("NodeGroupInput")
    gout = nodes.new("NodeGroupOutput")
    if all(has_node(n) for n in ("GeometryNodeMeshToSDFGrid", "GeometryNodeSDFGridOffset", "GeometryNodeGridToMesh")):
        to_grid = nodes.new("GeometryNodeMeshToSDFGrid")
        to_grid.inputs["Voxel Size"].default_value = h
        to_grid.inputs["Band Width"].default_value = band
        erode = nodes.new("GeometryNodeSDFGridOffset")
        erode.inputs["Distance"].default_value = -r_world
        dilate = nodes.new("GeometryNodeSDFGridOffset")
        dilate.inputs["Distance"].default_value = r_world
        to_mesh = nodes.new("GeometryNodeGridToMesh")
        to_mesh.inputs["Threshold"].default_value = 0.0
        to_mesh.inputs["Adaptivity"].default_value = 0.0
        links.new(gin.outputs[0], to_grid.inputs["Mesh"])
        links.new(to_grid.outputs[0], erode.inputs["Grid"])
        links.new(erode.outputs[0], dilate.inputs["Grid"])
        links.new(dilate.outputs[0], to_mesh.inputs["Grid"])
        links.new(to_mesh.outputs[0], gout.inputs[0])
        return group, (f"grid nodes: Mesh to SDF Grid (band {band}) → SDF Grid Offset −r → SDF Grid Offset +r "
                       "→ Grid to Mesh (threshold 0)")
    # Fallback (no grid nodes): Mesh to Volume is a density fog, not an SDF, so there is no offset node to
    # open it with; this only voxelises and remeshes, and the ratio then flatters the node setup.
    to_volume = nodes.new("GeometryNodeMeshToVolume")
    to_volume.resolution_mode = 'VOXEL_SIZE'
    to_volume.inputs["Voxel Size"].default_value = h
    to_mesh = nodes.new("GeometryNodeVolumeToMesh")
    to_mesh.resolution_mode = 'GRID'
    links.new(gin.outputs[0], to_volume.inputs["Mesh"])
    links.new(to_volume.outputs[0], to_mesh.inputs["Volume"])
    links.new(to_mesh.outputs[0], gout.inputs[0])
    return group, "FALLBACK volume nodes: Mesh to Volume → Volume to Mesh (no opening available)"


def run_gn(source, group):
    """One timed evaluation of the node setup on a fresh copy of `source`; (Clock, faces, volume)."""
    copy = source.copy()
    copy.data = source.data.copy()
    copy.name = "Suzanne_GN"
    bpy.context.scene.collection.objects.link(copy)
    bpy.context.view_layer.update()  # the copy itself evaluated before the clock starts
    with Clock() as clock:
        modifier = copy.modifiers.new("Opening", 'NODES')
        modifier.node_group = group
        depsgraph = bpy.context.evaluated_depsgraph_get()
        depsgraph.update()
        evaluated = copy.evaluated_get(depsgraph)
        mesh = evaluated.to_mesh()
        faces = len(mesh.polygons)
    vol = volume(mesh)
    evaluated.to_mesh_clear()
    remove_object(copy)
    return clock, faces, vol


# --------------------------------------------------------------------------------------------- operator

class Capture:
    """Wraps pipeline.weather_mesh (as the operator's job calls it) to keep its inputs, result and inner time."""

    def __init__(self, operator_module):
        self.module = operator_module
        self.original = self.module.weather_mesh
        self.calls = []

    def __enter__(self):
        def wrapped(vertices, triangles, settings, progress=None, **options):
            t0 = time.perf_counter()
            result = self.original(vertices, triangles, settings, progress, **options)
            self.calls.append((vertices, triangles, settings, result, time.perf_counter() - t0))
            return result

        self.module.weather_mesh = wrapped
        return self

    def __exit__(self, *exc):
        self.module.weather_mesh = self.original


def run_operator(source, n, operator_module):
    select_only(source)
    bpy.context.view_layer.update()
    before = set(bpy.data.objects)
    quiet = io.StringIO()  # the operator's background progress lines
    with Capture(operator_module) as capture, contextlib.redirect_stdout(quiet):
        with Clock() as clock:
            status = bpy.ops.object.weather_stone(resolution=n, radius=RADIUS_VOXELS, iterations=1,
                                                  keep_original=True, target_faces=0)
    if status != {'FINISHED'}:
        raise RuntimeError(f"weather_stone returned {status}")
    new = [obj for obj in bpy.data.objects if obj not in before]
    if len(new) != 1:
        raise RuntimeError(f"expected one new object, got {[o.name for o in new]}")
    result = new[0]
    faces, vol = len(result.data.polygons), volume(result.data)
    remove_object(result)
    return clock, faces, vol, capture.calls[-1]


# --------------------------------------------------------------------------------------------- main

def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="N = 120 only, one run of each, no band-16 run")
    parser.add_argument("--band", type=int, default=BAND, help=f"band width of the baseline in voxels ({BAND})")
    parser.add_argument("--sizes", help="comma-separated N to time instead (one run of each), e.g. 512,1024")
    args = parser.parse_args(argv)

    # (N, node-setup runs, operator runs): both sides take their best run (the minimum, as timeit does:
    # the least disturbed by other work on the machine). An operator run is a tenth of a node run, so it
    # gets more of them; the node runs last seconds and average the machine's noise out themselves.
    sizes = [(120, 1, 1)] if args.quick else [(120, 2, 5), (230, 2, 5)]
    if args.sizes:
        sizes = [(int(n), 1, 1) for n in args.sizes.split(",")]
    try:
        head = subprocess.run(["git", "-C", ROOT, "log", "-1", "--format=%h"], capture_output=True,
                              text=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", ROOT, "status", "--porcelain", "--", "core", "operators"],
                               capture_output=True, text=True).stdout.strip()
    except OSError:
        head, dirty = "?", ""
    print(f"Stone Weathering: operator vs Geometry Nodes opening ({'quick' if args.quick else 'full'})")
    print(f"repo {head}{' (core/ or operators/ modified)' if dirty else ''}; "
          f"{time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}; bpy {bpy.app.version_string}; "
          f"numpy {np.__version__}; cpus {os.cpu_count()}")
    print(f"load average at start: {load()}")

    suzanne = build_scene()
    import importlib
    ext = importlib.import_module(enable_extension())
    pipeline = importlib.import_module(ext.__name__ + ".core.pipeline")
    operator_module = pipeline  # the job calls pipeline.weather_mesh in this process when run headless

    bpy.context.view_layer.update()
    src_v, _ = extension_module().operators.mesh_io.mesh_arrays(suzanne.data)
    extent = float((src_v.max(axis=0) - src_v.min(axis=0)).max())
    src_faces, src_volume = len(suzanne.data.polygons), volume(suzanne.data)
    print(f"input: Suzanne, Subdivision Surface levels 2 applied: {len(src_v)} vertices, {src_faces} faces, "
          f"volume {src_volume:.4f}, longest extent {extent:.4f}")

    # Warm-up, untimed against the target: the operator's first call in a session imports scipy.ndimage,
    # scikit-image and edt (lazily, inside core), and the first node evaluation initialises OpenVDB.
    band = max(args.band, RADIUS_VOXELS + 2)  # the offset must stay inside the band
    warm = 40
    group, _ = opening_group(extent / warm, RADIUS_VOXELS * extent / warm, band)
    gn_warm = run_gn(suzanne, group)[0]
    bpy.data.node_groups.remove(group)
    op_warm = run_operator(suzanne, warm, operator_module)[0]
    op_warm2 = run_operator(suzanne, warm, operator_module)[0]
    print(f"warm-up at N = {warm}: GN {gn_warm.wall:.2f} s; operator first call {op_warm.wall:.2f} s, second "
          f"{op_warm2.wall:.2f} s (the difference, {op_warm.wall - op_warm2.wall:.2f} s, is the one-off cost of "
          "the first call in a session: lazy imports of scipy.ndimage, scikit-image, edt)")

    rows = []
    for n, repeats, op_repeats in sizes:
        h = extent / n
        r_world = RADIUS_VOXELS * h
        group, description = opening_group(h, r_world, band)
        print(f"\n[N = {n}] voxel size {h:.5f}, r = {RADIUS_VOXELS} voxels = {r_world:.4f}; best of {repeats} "
              f"node runs and {op_repeats} operator runs"
              f"; load {load()}")
        print(f"    baseline: {description}")
        gn = []
        for k in range(repeats):
            clock, faces, vol = run_gn(suzanne, group)
            gn.append((clock, faces, vol))
            print(f"    GN run {k + 1}:       {clock.wall:7.2f} s wall, {clock.cpu:7.2f} s CPU; {faces:7d} faces, "
                  f"volume {vol:.4f} ({vol / src_volume:.3f} of the original)")
        bpy.data.node_groups.remove(group)
        wide = None
        if not args.quick and BAND_INFO > band:
            group, _ = opening_group(h, r_world, BAND_INFO)
            wide = run_gn(suzanne, group)
            bpy.data.node_groups.remove(group)
            print(f"    (info) GN, band {BAND_INFO}: {wide[0].wall:7.2f} s wall, {wide[0].cpu:7.2f} s CPU; "
                  f"{wide[1]:7d} faces, volume {wide[2]:.4f}")
        op = []
        for k in range(op_repeats):
            clock, faces, vol, call = run_operator(suzanne, n, operator_module)
            op.append((clock, faces, vol, call))
            print(f"    operator run {k + 1}: {clock.wall:7.2f} s wall, {clock.cpu:7.2f} s CPU; {faces:7d} faces, "
                  f"volume {vol:.4f} ({vol / src_volume:.3f} of the original)")
        g = min(gn, key=lambda x: x[0].wall)
        o = min(op, key=lambda x: x[0].wall)
        ratio, cpu_ratio = g[0].wall / o[0].wall, g[0].cpu / o[0].cpu
        verdict = "PASS" if ratio >= T_SPEEDUP else "MISS"
        print(f"    best: GN {g[0].wall:.2f} s, operator {o[0].wall:.2f} s: "
              f"{ratio:.1f}x (target >= {T_SPEEDUP:.0f}x) {verdict}; CPU-time ratio {cpu_ratio:.1f}x")
        walls = sorted(x[0].wall for x in op)
        median = walls[len(walls) // 2]
        print(f"    (info) operator median {median:.2f} s: {g[0].wall / median:.1f}x the best node run")
        if n in ISSUE_GN:
            lo, hi = ISSUE_GN[n]
            quoted = f"{lo:g} s" if lo == hi else f"{lo:g}-{hi:g} s"
            against = f"{lo / o[0].wall:.1f}x" if lo == hi else f"{lo / o[0].wall:.1f}-{hi / o[0].wall:.1f}x"
            print(f"    (info) against the issue's quoted {quoted} for the node setup: {against}")
        if wide is not None:
            print(f"    (info) against the band-{BAND_INFO} setup: {wide[0].wall / o[0].wall:.1f}x")
        print(f"    sanity: operator volume <= original: {o[2] <= src_volume}; "
              f"GN opening below original: {g[2] < src_volume}")

        # Where the operator's time goes.
        vertices, triangles, settings, result, inner = o[3]
        stats = result.stats
        steps = ", ".join(f"{k} {v:.2f}" for k, v in stats["timings"].items())
        print(f"    operator breakdown: core weather_mesh {inner:.2f} s ({steps}); grid "
              f"{'x'.join(map(str, stats['grid_shape']))}, voxels {stats['voxels_before']} -> {stats['voxels_after']}")
        print(f"                        Blender side (read mesh, settings, build object, material) "
              f"{o[0].wall - inner:.2f} s")
        with Clock() as direct:
            again = pipeline.weather_mesh(vertices, triangles, settings)
        steps = ", ".join(f"{k} {v:.2f}" for k, v in again.stats["timings"].items())
        print(f"    core.pipeline.weather_mesh called directly on the same arrays: {direct.wall:.2f} s wall, "
              f"{direct.cpu:.2f} s CPU ({steps}); {len(again.faces)} faces")
        rows.append((n, g[0].wall, o[0].wall, ratio, cpu_ratio, verdict,
                     None if wide is None else wide[0].wall / o[0].wall))

    print(f"\nload average at end: {load()}")
    print("\nSummary")
    print(f"     N   GN opening (band {band})   operator   GN/operator   (CPU ratio)   target >= 10x"
          f"   (info: vs band {BAND_INFO})")
    for n, g, o, ratio, cpu_ratio, verdict, wide_ratio in rows:
        wide_text = "-" if wide_ratio is None else f"{wide_ratio:.1f}x"
        print(f"  {n:4d}   {g:14.2f} s  {o:8.2f} s   {ratio:10.1f}x   {cpu_ratio:10.1f}x     {verdict:4s}"
              f"            {wide_text}")


if __name__ == "__main__":
    main()
