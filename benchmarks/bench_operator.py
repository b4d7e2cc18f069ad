"""The whole Weather Stone operator vs Blender's own Geometry Nodes opening (issues 4, 14). Prints ratios; not a test.

    .venv-bpy50/bin/python benchmarks/bench_operator.py           # N = 120 and 230: best of 2 node runs, 5 operator runs
    .venv-bpy50/bin/python benchmarks/bench_operator.py --quick   # N = 120 only, once each
    .venv-bpy50/bin/python benchmarks/bench_operator.py --quick --mesh closed --isolate --sizes 512,1024  # issue 14

Scene: factory startup, the cube deleted, Suzanne with a Subdivision Surface modifier (levels 2) applied,
so the operator and the node setup get the identical mesh. For N in (120, 230) (or ``--sizes``): voxel
size h = longest bounding-box extent / N, r = 6 voxels (6 h in world units).

``--mesh stone``: issue 21's compact stone (``bench_band.stone``: trimesh's icosphere, 5 subdivisions, 20 480
faces, displaced by smooth noise), closed, so both sides weather the same solid.

``--mesh closed``: the same Suzanne, then a Remesh modifier (mode Voxel, voxel size 0.01) applied, which
makes it watertight (151 816 faces, volume 2.0076); both sides get that mesh. It exists because Suzanne
(``--mesh suzanne``, the default, which the published figures use) is not watertight: its eyes are
separate open parts, and OpenVDB's mesh-to-level-set sign flood fill (Mesh to SDF Grid) leaks once the
voxels are smaller than those gaps. In bpy 5.0.1 the node setup then returns 0 faces at 400, 460 and 512
voxels across (even Mesh to SDF Grid → Grid to Mesh with no offset gives ~2000 faces and volume 0 there;
at 300 it works). On the closed mesh it works at 512 (564 930 faces, volume 2.0045).

* Geometry Nodes baseline (Blender 5.0 grid nodes; the 4.x volume nodes as a fallback): a modifier on a
  copy of Suzanne, Group Input → Mesh to SDF Grid (h, band width 8 voxels, ``--band``) → SDF Grid Offset
  (−r h, erosion) → SDF Grid Offset (+r h, dilation) → Grid to Mesh (threshold 0) → Group Output. Timed
  from adding the modifier through the evaluated depsgraph to the evaluated mesh (`to_mesh()`). Band 8 is
  the narrowest band the issue names and the fastest setup (same surface as band 16, about half the
  time), so it is the target; band 16 is timed once per N for information (not with ``--quick``, which
  with ``--sizes`` drops only that run, about twice the band-8 one). A node result with no faces, or with
  less than half the original's volume, is not an opening of the mesh: the script says the baseline is
  invalid at that size, and the ratio is reported as "baseline invalid", not PASS or MISS. ``--band`` goes
  down to r + 1 = 7 voxels, the narrowest band an offset by −r works in (issue 21 times the peer there).
* Operator: ``bpy.ops.object.weather_stone(resolution=N, radius=6, iterations=1, keep_original=True,
  target_faces=0)`` on Suzanne selected and active, timed end to end (reading the evaluated mesh,
  voxelise, material, weather, meshing, attributes, building the new object and its material). When the
  dense job would not fit in the memory available (here at 1024) the pipeline runs it in tiles by itself.

Targets: GN / operator ≥ 10× at 120 and 230 (issue 4); issue 14 asks ≥ 15× at 512 and ≥ 10× at 1024.

Both are warmed up once at N = 40 first (the operator's first call in a session pays ~0.5 s of lazy
imports; the warm-up prints it). Per N it prints both times (wall clock and process CPU), the ratio
GN / operator against the target, face counts and volumes, then where the operator's time goes: the
core pipeline's per-step timings (``WeatheredMesh.stats['timings']``, captured by wrapping
``weather_mesh`` as the job module calls it, and ``stats['tiles']``, tile size, halo and counts, when it ran
in tiles) and a direct call of ``core.weather_mesh`` on the same arrays, which separates
Blender-side overhead.

``--isolate``: each measurement (one node run, one operator run) in a fresh child process (this script
again, with a hidden ``--child`` argument) that builds the same scene, warms its own side up at N = 40,
resets its high-water mark (writes 5 to ``/proc/self/clear_refs``) just before the timed part and reads
``VmHWM`` from ``/proc/self/status`` right after it; where clear_refs is not writable it falls back to
``ru_maxrss`` (the whole child's peak, set-up and warm-up included) and says so. The peak is the whole
process's (Blender, the scene and the imports included), not the rise. Peak RSS is printed for both sides
per N and in the summary. The direct call of ``core.weather_mesh`` is made in the last operator
child of each N, after its timed part.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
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
T_SPEEDUP = 10.0  # issue 4, at 120 and 230 (and any other N not in TARGETS)
TARGETS = {512: 15.0, 1024: 10.0}  # issue 14
BAND = 8  # the narrowest band the issue names (8-16 voxels): the fastest node setup, so the hardest target
BAND_INFO = 16  # the widest; timed once per N for information (same surface, about 2x slower)
ISSUE_GN = {120: (5.0, 8.0), 230: (31.0, 31.0)}  # s, the issue's figures for the node setup on this machine
WARM = 40  # N of the warm-up runs
REMESH_VOXEL = 0.01  # --mesh closed: the Remesh modifier's voxel size (world units)
VALID_VOLUME = 0.5  # a node result below this fraction of the original's volume is not an opening of it
MESHES = {
    "suzanne": "Suzanne, Subdivision Surface levels 2 applied",
    "closed": f"Suzanne, Subdivision Surface levels 2 applied, then Remesh (voxel, size {REMESH_VOXEL:g}) applied",
    "stone": "the compact stone: a displaced icosphere, 20 480 faces (bench_band.stone, issue 21)",
}
GIB = 2.0 ** 30


def load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def target(n: int) -> float:
    return TARGETS.get(n, T_SPEEDUP)


def target_text(n: int) -> str:
    return f">= {target(n):g}x" + (", issue 14" if n in TARGETS else "")


# --------------------------------------------------------------------------------------------- memory

def status_bytes(key: str):
    """A size from /proc/self/status (VmHWM, VmRSS) in bytes, or None where there is none."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def reset_peak() -> bool:
    """Reset this process's high-water mark (VmHWM) to its current RSS (Linux); False where not possible."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def max_rss() -> int:
    import resource

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak if sys.platform == "darwin" else peak * 1024


class Clock:
    """Wall clock and process CPU time (all threads) of a block; with peak=True also the process's peak RSS
    over the block (VmHWM reset just before it, read just after; ru_maxrss, the whole process's, where the
    reset is not possible)."""

    def __init__(self, peak: bool = False):
        self.measure = peak
        self.peak = self.rss_before = self.peak_source = None

    def __enter__(self):
        if self.measure:
            self.reset = reset_peak()
            self.rss_before = status_bytes("VmRSS")
        self.w0, self.c0 = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self.w0
        self.cpu = time.process_time() - self.c0
        if self.measure:
            hwm = status_bytes("VmHWM") if self.reset else None
            if hwm is not None:
                self.peak, self.peak_source = hwm, "VmHWM"
            else:
                self.peak, self.peak_source = max_rss(), "ru_maxrss"


def record(clock, faces, vol) -> dict:
    """One measurement as plain data (what a child process sends back)."""
    return {"wall": clock.wall, "cpu": clock.cpu, "faces": faces, "volume": vol, "peak": clock.peak,
            "rss_before": clock.rss_before, "peak_source": clock.peak_source}


# --------------------------------------------------------------------------------------------- scene

def build_scene(mesh_kind: str = "suzanne"):
    bpy.ops.wm.read_homefile(use_factory_startup=True)
    enable_extension()
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    if mesh_kind == "stone":
        from benchmarks.bench_band import stone

        v, f = stone()
        mesh = bpy.data.meshes.new("Stone")
        mesh.from_pydata(v.tolist(), [], f.tolist())
        mesh.update()
        obj = bpy.data.objects.new("Stone", mesh)
        bpy.context.scene.collection.objects.link(obj)
        bpy.context.view_layer.objects.active = obj
        bpy.context.view_layer.update()
        return obj
    bpy.ops.mesh.primitive_monkey_add()
    suzanne = bpy.context.active_object
    modifier = suzanne.modifiers.new("Subdivision", 'SUBSURF')
    modifier.levels = 2
    modifier.render_levels = 2
    bpy.ops.object.modifier_apply(modifier=modifier.name)
    if mesh_kind == "closed":
        remesh = suzanne.modifiers.new("Remesh", 'REMESH')
        remesh.mode = 'VOXEL'
        remesh.voxel_size = REMESH_VOXEL
        remesh.adaptivity = 0.0
        bpy.ops.object.modifier_apply(modifier=remesh.name)
    bpy.context.view_layer.update()
    return suzanne


def extent_of(obj) -> float:
    v, _ = extension_module().operators.mesh_io.mesh_arrays(obj.data)
    return float((v.max(axis=0) - v.min(axis=0)).max())


def watertight(mesh) -> bool:
    """Every edge of the mesh's triangles on exactly two of them."""
    _, t = extension_module().operators.mesh_io.mesh_arrays(mesh)
    edges = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return bool(len(counts)) and bool((counts == 2).all())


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


def run_gn(source, group, peak=False):
    """One timed evaluation of the node setup on a fresh copy of `source`; (Clock, faces, volume)."""
    copy = source.copy()
    copy.data = source.data.copy()
    copy.name = "Suzanne_GN"
    bpy.context.scene.collection.objects.link(copy)
    bpy.context.view_layer.update()  # the copy itself evaluated before the clock starts
    with Clock(peak) as clock:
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
    """Wraps weather_mesh as the operator's job (core.job.process) calls it, to keep its inputs, result and inner time."""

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


def run_operator(source, n, operator_module, peak=False):
    select_only(source)
    bpy.context.view_layer.update()
    before = set(bpy.data.objects)
    quiet = io.StringIO()  # the operator's background progress lines
    with Capture(operator_module) as capture, contextlib.redirect_stdout(quiet):
        with Clock(peak) as clock:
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


def breakdown(call) -> dict:
    """Where an operator run's time went, from its captured ``weather_mesh`` call."""
    result, inner = call[3], call[4]
    stats = result.stats
    return {"inner": inner, "timings": dict(stats["timings"]), "grid_shape": [int(x) for x in stats["grid_shape"]],
            "voxels_before": int(stats["voxels_before"]), "voxels_after": int(stats["voxels_after"]),
            "tiles": dict(stats["tiles"]) if stats.get("tiles") else None}


def direct_call(job_module, call) -> dict:
    """``core.weather_mesh`` called again on the captured call's arrays, outside the operator."""
    vertices, triangles, settings = call[:3]
    with Clock() as clock:
        again = job_module.weather_mesh(vertices, triangles, settings)
    return {"wall": clock.wall, "cpu": clock.cpu, "timings": dict(again.stats["timings"]), "faces": len(again.faces)}


# --------------------------------------------------------------------------------------------- child processes

def setup(mesh_kind: str):
    """(the source object, the extension's core.job.process, whose weather_mesh the job calls) in a freshly
    built scene."""
    import importlib

    suzanne = build_scene(mesh_kind)
    ext = importlib.import_module(enable_extension())
    return suzanne, importlib.import_module(ext.__name__ + ".core.job.process")


def child_main(kind: str, n: int, band: int, mesh_kind: str, direct: bool):
    """--isolate's child: the scene, a warm-up of its side at N = WARM, then one timed run with its peak RSS;
    the result is the last stdout line, RESULT {json}."""
    suzanne, job_module = setup(mesh_kind)
    extent = extent_of(suzanne)
    h = extent / n
    if kind == "gn":
        group, _ = opening_group(extent / WARM, RADIUS_VOXELS * extent / WARM, band)
        warm = run_gn(suzanne, group)[0].wall
        bpy.data.node_groups.remove(group)
        group, _ = opening_group(h, RADIUS_VOXELS * h, band)
        out = record(*run_gn(suzanne, group, peak=True))
    else:
        warm = run_operator(suzanne, WARM, job_module)[0].wall
        clock, faces, vol, call = run_operator(suzanne, n, job_module, peak=True)
        out = record(clock, faces, vol)
        out.update(breakdown(call))
        if direct:
            out["direct"] = direct_call(job_module, call)
    out["warm"] = warm
    print("RESULT " + json.dumps(out, default=lambda x: x.item() if hasattr(x, "item") else str(x)), flush=True)


def run_child(args, kind: str, n: int, band: int, direct: bool = False) -> dict:
    """One measurement in a fresh child process: its result, or {"error": ...}."""
    cmd = [sys.executable, os.path.abspath(__file__), "--mesh", args.mesh, "--child", kind, str(n), str(band),
           "1" if direct else "0"]
    out = subprocess.run(cmd, capture_output=True, text=True)
    lines = [line for line in out.stdout.splitlines() if line.startswith("RESULT ")]
    if out.returncode or not lines:
        tail = out.stderr.strip().splitlines()
        return {"error": f"child exit {out.returncode}" + (f": {tail[-1]}" if tail else "")}
    return json.loads(lines[-1][len("RESULT "):])


# --------------------------------------------------------------------------------------------- main

def invalid_baseline(m: dict, src_volume: float) -> bool:
    """A node result that is not an opening of the mesh: no faces, or under VALID_VOLUME of its volume."""
    return m["faces"] == 0 or m["volume"] < VALID_VOLUME * src_volume


def gib(x) -> str:
    return "-" if x is None else f"{x / GIB:.2f} GiB"


def run_line(label: str, m: dict, src_volume: float) -> str:
    if "error" in m:
        return f"    {label + ':':16s}FAILED ({m['error']})"
    text = (f"    {label + ':':16s}{m['wall']:7.2f} s wall, {m['cpu']:7.2f} s CPU; {m['faces']:7d} faces, "
            f"volume {m['volume']:.4f} ({m['volume'] / src_volume:.3f} of the original)")
    if m.get("peak") is not None:
        text += f"; peak RSS {gib(m['peak'])}"
    if m.get("warm") is not None:
        text += f" (child's warm-up at N = {WARM}: {m['warm']:.2f} s)"
    return text


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="N = 120 only, one run of each, no band-16 run (with --sizes: only no band-16 run)")
    parser.add_argument("--band", type=int, default=BAND, help=f"band width of the baseline in voxels ({BAND})")
    parser.add_argument("--sizes", help="comma-separated N to time instead (one run of each), e.g. 512,1024")
    parser.add_argument("--mesh", choices=tuple(MESHES), default="suzanne",
                        help="suzanne (default: the published figures) or closed (the same, voxel-remeshed to "
                             "be watertight: the node setup's sign fill leaks on Suzanne from about 400 on)")
    parser.add_argument("--isolate", action="store_true",
                        help="each run in a fresh child process, which also reports its peak RSS")
    parser.add_argument("--child", nargs=4, help=argparse.SUPPRESS)  # kind (gn, op), N, band, direct (0/1)
    args = parser.parse_args(argv)
    if args.child:
        kind, n, band, direct = args.child
        child_main(kind, int(n), int(band), args.mesh, direct == "1")
        return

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
    print(f"Stone Weathering: operator vs Geometry Nodes opening ({'quick' if args.quick else 'full'}; "
          f"mesh {args.mesh}{'; each run in its own process' if args.isolate else ''})")
    print(f"repo {head}{' (core/ or operators/ modified)' if dirty else ''}; "
          f"{time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}; bpy {bpy.app.version_string}; "
          f"numpy {np.__version__}; cpus {os.cpu_count()}")
    print(f"load average at start: {load()}")

    suzanne, job_module = setup(args.mesh)
    operator_module = job_module  # the job calls weather_mesh in this process when run headless

    src_v, _ = extension_module().operators.mesh_io.mesh_arrays(suzanne.data)
    extent = extent_of(suzanne)
    src_faces, src_volume = len(suzanne.data.polygons), volume(suzanne.data)
    print(f"input ({args.mesh}): {MESHES[args.mesh]}: {len(src_v)} vertices, {src_faces} faces, "
          f"volume {src_volume:.4f}, longest extent {extent:.4f}; watertight: "
          f"{'yes' if watertight(suzanne.data) else 'no'}")

    band = max(args.band, RADIUS_VOXELS + 1)  # the offset must stay inside the band: r + 1 is the narrowest that works
    if args.isolate:
        print(f"warm-up: inside each child process at N = {WARM}, before its timed run (the first-call costs are "
              "not timed); peak RSS: the child's VmHWM over the timed run, reset just before it")
    else:
        # Warm-up, untimed against the target: the operator's first call in a session imports scipy.ndimage,
        # scikit-image and edt (lazily, inside core), and the first node evaluation initialises OpenVDB.
        group, _ = opening_group(extent / WARM, RADIUS_VOXELS * extent / WARM, band)
        gn_warm = run_gn(suzanne, group)[0]
        bpy.data.node_groups.remove(group)
        op_warm = run_operator(suzanne, WARM, operator_module)[0]
        op_warm2 = run_operator(suzanne, WARM, operator_module)[0]
        print(f"warm-up at N = {WARM}: GN {gn_warm.wall:.2f} s; operator first call {op_warm.wall:.2f} s, second "
              f"{op_warm2.wall:.2f} s (the difference, {op_warm.wall - op_warm2.wall:.2f} s, is the one-off cost of "
              "the first call in a session: lazy imports of scipy.ndimage, scikit-image, edt)")

    rows = []
    fallback = False
    for n, repeats, op_repeats in sizes:
        h = extent / n
        r_world = RADIUS_VOXELS * h
        group, description = opening_group(h, r_world, band)
        print(f"\n[N = {n}] voxel size {h:.5f}, r = {RADIUS_VOXELS} voxels = {r_world:.4f}; best of {repeats} "
              f"node runs and {op_repeats} operator runs{', each in a fresh process' if args.isolate else ''}"
              f"; load {load()}", flush=True)
        print(f"    baseline: {description}")
        gn = []
        for k in range(repeats):
            m = run_child(args, "gn", n, band) if args.isolate else record(*run_gn(suzanne, group))
            gn.append(m)
            print(run_line(f"GN run {k + 1}", m, src_volume), flush=True)
        bpy.data.node_groups.remove(group)
        wide = None
        if not args.quick and BAND_INFO > band:
            if args.isolate:
                wide = run_child(args, "gn", n, BAND_INFO)
            else:
                group, _ = opening_group(h, r_world, BAND_INFO)
                wide = record(*run_gn(suzanne, group))
                bpy.data.node_groups.remove(group)
            if "error" in wide:
                print(f"    (info) GN, band {BAND_INFO}: FAILED ({wide['error']})")
                wide = None
            else:
                print(f"    (info) GN, band {BAND_INFO}: {wide['wall']:7.2f} s wall, {wide['cpu']:7.2f} s CPU; "
                      f"{wide['faces']:7d} faces, volume {wide['volume']:.4f}"
                      + (f"; peak RSS {gib(wide['peak'])}" if wide.get("peak") is not None else "")
                      + ("; invalid too" if invalid_baseline(wide, src_volume) else ""), flush=True)
        op = []
        for k in range(op_repeats):
            if args.isolate:  # the direct call of the pipeline after the last run's timed part
                m = run_child(args, "op", n, band, direct=k == op_repeats - 1)
            else:
                clock, faces, vol, call = run_operator(suzanne, n, operator_module)
                m = record(clock, faces, vol)
                m["call"] = call
            op.append(m)
            print(run_line(f"operator run {k + 1}", m, src_volume), flush=True)

        good_gn = [m for m in gn if "error" not in m]
        good_op = [m for m in op if "error" not in m]
        if not good_gn or not good_op:
            print(f"    no ratio at N = {n}: {'every node run' if not good_gn else 'every operator run'} failed")
            rows.append((n, None, None, None, None, "failed", None, None, None))
            continue
        g = min(good_gn, key=lambda x: x["wall"])
        o = min(good_op, key=lambda x: x["wall"])
        invalid = [m for m in good_gn if invalid_baseline(m, src_volume)]
        if invalid:
            bad = invalid[0]
            print(f"    BASELINE INVALID at N = {n}: the node setup returned {bad['faces']} faces, volume "
                  f"{bad['volume']:.4f} ({bad['volume'] / src_volume:.3f} of the original; no faces or under "
                  f"{VALID_VOLUME:.0%} of the original's volume is not an opening of it): the ratio is not judged")
            if args.mesh == "suzanne":
                print("    (Suzanne is not watertight: its eyes are separate open parts, and OpenVDB's sign flood "
                      "fill in Mesh to SDF Grid leaks once the voxels are smaller than those gaps; --mesh closed "
                      "is a watertight Suzanne)")
        ratio, cpu_ratio = g["wall"] / o["wall"], g["cpu"] / o["cpu"]
        verdict = "baseline invalid" if invalid else ("PASS" if ratio >= target(n) else "MISS")
        print(f"    best: GN {g['wall']:.2f} s, operator {o['wall']:.2f} s: "
              f"{ratio:.1f}x (target {target_text(n)}) {verdict}; CPU-time ratio {cpu_ratio:.1f}x")
        if args.isolate:
            sources = {m.get("peak_source") for m in (g, o)}
            fallback = fallback or "ru_maxrss" in sources
            print(f"    peak RSS of the timed run ({'/'.join(sorted(s for s in sources if s))}, each in its own "
                  f"process): GN {gib(g['peak'])}, operator {gib(o['peak'])} (RSS as the clock started: "
                  f"GN {gib(g['rss_before'])}, operator {gib(o['rss_before'])})")
            if "ru_maxrss" in sources:
                print("    (/proc/self/clear_refs is not writable here: the peaks are ru_maxrss, each child's whole "
                      "life, its set-up and warm-up included)")
        walls = sorted(x["wall"] for x in good_op)
        median = walls[len(walls) // 2]
        print(f"    (info) operator median {median:.2f} s: {g['wall'] / median:.1f}x the best node run")
        if n in ISSUE_GN:
            lo, hi = ISSUE_GN[n]
            quoted = f"{lo:g} s" if lo == hi else f"{lo:g}-{hi:g} s"
            against = f"{lo / o['wall']:.1f}x" if lo == hi else f"{lo / o['wall']:.1f}-{hi / o['wall']:.1f}x"
            print(f"    (info) against the issue's quoted {quoted} for the node setup: {against}")
        if wide is not None:
            print(f"    (info) against the band-{BAND_INFO} setup: {wide['wall'] / o['wall']:.1f}x"
                  + (" (its result is invalid too)" if invalid_baseline(wide, src_volume) else ""))
        print(f"    sanity: operator volume <= original: {o['volume'] <= src_volume}; "
              f"GN opening below original: {g['volume'] < src_volume}")

        # Where the operator's time goes.
        if args.isolate:
            direct = op[-1].get("direct")
            where = "in the last operator child, after its timed run"
        else:
            o.update(breakdown(o["call"]))
            direct = direct_call(job_module, o["call"])
            where = "on the same arrays"
        steps = ", ".join(f"{k} {v:.2f}" for k, v in o["timings"].items())
        print(f"    operator breakdown: core weather_mesh {o['inner']:.2f} s ({steps}); grid "
              f"{'x'.join(map(str, o['grid_shape']))}, voxels {o['voxels_before']} -> {o['voxels_after']}")
        if o.get("tiles"):
            tiles = ", ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in o["tiles"].items())
            print(f"    operator ran in tiles (stats['tiles']): {tiles}")
        print(f"                        Blender side (read mesh, settings, build object, material) "
              f"{o['wall'] - o['inner']:.2f} s")
        if direct is not None:
            steps = ", ".join(f"{k} {v:.2f}" for k, v in direct["timings"].items())
            print(f"    core.weather_mesh called directly ({where}): {direct['wall']:.2f} s wall, "
                  f"{direct['cpu']:.2f} s CPU ({steps}); {direct['faces']} faces")
        rows.append((n, g["wall"], o["wall"], ratio, cpu_ratio, verdict,
                     None if wide is None else wide["wall"] / o["wall"], g["peak"], o["peak"]))

    print(f"\nload average at end: {load()}")
    print("\nSummary" + (f" (mesh {args.mesh})" if args.mesh != "suzanne" else ""))

    def cell(x, fmt: str, unit: str = "") -> str:
        return "-" if x is None else format(x, fmt) + unit

    # (heading, width, right-aligned); the two peak columns only with --isolate
    columns = [("N", 4, True), (f"GN opening (band {band})", 19, True), ("operator", 8, True),
               ("GN/operator", 11, True), ("(CPU ratio)", 11, True), ("target", 17, False), ("verdict", 16, False),
               (f"(info: vs band {BAND_INFO})", 18, True)]
    if args.isolate:
        columns += [(f"peak RSS GN{' (ru_maxrss)' if fallback else ''}", 11, True), ("operator", 9, True)]

    def table_line(cells) -> str:
        return "  " + "   ".join(c.rjust(w) if right else c.ljust(w) for c, (_, w, right) in zip(cells, columns))

    print(table_line([c[0] for c in columns]).rstrip())
    for n, g, o, ratio, cpu_ratio, verdict, wide_ratio, g_peak, o_peak in rows:
        cells = [str(n), cell(g, ".2f", " s"), cell(o, ".2f", " s"), cell(ratio, ".1f", "x"),
                 cell(cpu_ratio, ".1f", "x"), target_text(n), verdict, cell(wide_ratio, ".1f", "x")]
        if args.isolate:
            cells += [gib(g_peak), gib(o_peak)]
        print(table_line(cells).rstrip())


if __name__ == "__main__":
    main()
