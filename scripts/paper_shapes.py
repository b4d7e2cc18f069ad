"""The paper's input objects, built by code: the CSG bell (Fig. 7), the castle wall (Fig. 12), the ancient doll
(Fig. 11), each meshed into a Blender object the operator then weathers."""
from __future__ import annotations

from blender_setup import ext


def mesh_object(name: str, vertices, faces, collection):
    import bpy

    obj = bpy.data.objects.new(name, ext("operators.mesh_io").build_mesh(name, vertices, faces))
    collection.objects.link(obj)
    return obj


def bell_object(n: int, collection):
    """The paper's CSG bell voxelised at n³ (core.volume.shapes.bell), meshed into a 1-unit-tall-ish object.

    The volume is the same one the core tests use, meshed with the engine's own marching cubes and
    lightly smoothed so the operator re-voxelises a clean CSG surface rather than voxel steps.
    """
    volume = ext("core.volume.shapes").bell(n)
    h = 1.0 / n  # the bell grid spans 1 world unit
    centre = (n - 1) / 2.0
    from_grid = ext("core.volume.grid").Grid((-centre * h, -centre * h, 0.0), h, volume.shape)
    vertices, faces = ext("core.volume.meshing").mesh_volume(volume, from_grid, smoothing=1.0)
    obj = mesh_object("Bell", vertices, faces, collection)
    obj.location.z -= float(vertices[:, 2].min())  # stand on the ground
    return obj


def castle_object(plan, collection):
    """A crenellated castle wall with an arched-free rectangular window, as exact Boolean CSG of boxes.

    Sizes are in bricks so that, voxelised at ``plan.castle_resolution`` along its length, bricks are
    ``plan.brick_voxels`` voxels: 24 bricks long, 4 deep, 28 courses tall, a window of 5 × 9 bricks and
    merlons of 3 bricks with 2-brick crenels.
    """
    import bmesh
    import bpy

    length = 2.0
    h = length / plan.castle_resolution
    bx, by, bz = (v * h for v in plan.brick_voxels)
    depth = 3.0 * by
    height = 26.0 * bz
    merlon_h = 4.0 * bz

    def box(name, lo, hi):
        mesh = bpy.data.meshes.new(name)
        bm = bmesh.new()
        bmesh.ops.create_cube(bm, size=1.0)
        for v in bm.verts:
            v.co = [lo[a] + (v.co[a] + 0.5) * (hi[a] - lo[a]) for a in range(3)]
        bm.to_mesh(mesh)
        bm.free()
        obj = bpy.data.objects.new(name, mesh)
        collection.objects.link(obj)
        return obj

    wall = box("Castle wall (CSG)", (-length / 2, -depth / 2, 0.0), (length / 2, depth / 2, height + merlon_h))
    cutters = []
    # Window: 5 bricks wide, 9 courses tall, centred, sill at course 9.
    cutters.append(box("window", (-2.5 * bx, -depth, 9 * bz), (2.5 * bx, depth, 18 * bz)))
    # Crenels: gaps between merlons along the top.
    pitch = 5.0 * bx
    x = -length / 2 + 3.0 * bx
    while x + 2.0 * bx < length / 2 - bx:
        cutters.append(box("crenel", (x, -depth, height), (x + 2.0 * bx, depth, height + merlon_h * 2)))
        x += pitch
    for c in cutters:
        mod = wall.modifiers.new(c.name, "BOOLEAN")
        mod.operation = "DIFFERENCE"
        mod.solver = "EXACT"
        mod.object = c
    depsgraph = bpy.context.evaluated_depsgraph_get()
    mesh = bpy.data.meshes.new_from_object(wall.evaluated_get(depsgraph))
    for c in cutters:
        bpy.data.objects.remove(c)
    old = wall.data
    wall.modifiers.clear()
    wall.data = mesh
    bpy.data.meshes.remove(old)
    # Triangulate so every importer/voxeliser sees the same surface.
    bm = bmesh.new()
    bm.from_mesh(wall.data)
    bmesh.ops.triangulate(bm, faces=bm.faces)
    bm.to_mesh(wall.data)
    bm.free()
    wall.name = "Castle"
    return wall, h


def torso(bm, *, centre, half, top, bottom):
    """A bust's torso, a superellipsoid: shoulders falling gently from the neck and rounding off into the
    arms above, straight sides cut flat below (where it stands on the socle); ``top``/``bottom`` are its
    heights above and below ``centre``, ``half`` its half width and depth."""
    import bmesh

    geom = bmesh.ops.create_uvsphere(bm, u_segments=96, v_segments=64, radius=1.0)
    for v in geom["verts"]:
        x, y, z = v.co
        ring = max(0.0, 1.0 - z * z) ** 0.5
        lift = 0.55 if z > 0 else 0.3  # the superellipsoid's vertical exponent
        around = (x * x + y * y) ** 0.5 or 1.0
        cos_w, sin_w = x / around, y / around
        r = ring ** lift
        across = r * _signed_power(cos_w, 0.8)
        # The trapezius: the shoulders fall from the neck towards the arms.
        fall = 0.35 * top * abs(across) * max(z, 0.0) ** 0.5
        v.co = (centre[0] + half[0] * across,
                centre[1] + half[1] * r * _signed_power(sin_w, 0.8),
                centre[2] + (top if z > 0 else bottom) * _signed_power(z, lift) - fall)


def _signed_power(value: float, exponent: float) -> float:
    return (1.0 if value >= 0 else -1.0) * abs(value) ** exponent


def doll_object(collection):
    """The ancient doll of Fig. 11: a bust 1 unit tall, Suzanne's head on a neck, shoulders and a round
    socle, upright and facing -y (the cameras' side). Overlapping closed parts in one mesh: the voxeliser's
    winding-number vote makes their union solid (and closes Suzanne's open eye rims).

    Proportions give the paper's 168 × 240 × 168 at 240 voxels tall: the shoulders and the socle's round
    plate are 0.7 of the height across.
    """
    import bmesh
    import bpy
    import numpy as np
    from mathutils import Matrix

    mesh_io = ext("operators.mesh_io")
    # Suzanne's own units: her ears reach x ±1.367. The shoulders are a little wider than the ears and set
    # the width, 0.7 of the height.
    half_width = 1.05 * 1.367
    height = 2.0 * half_width / 0.7

    head_mesh = bpy.data.meshes.new("Doll head")
    bm = bmesh.new()
    bmesh.ops.create_monkey(bm)
    bm.to_mesh(head_mesh)
    bm.free()
    head = bpy.data.objects.new("Doll head", head_mesh)
    collection.objects.link(head)
    subsurf = head.modifiers.new("Subdivision", "SUBSURF")
    subsurf.levels = subsurf.render_levels = 2
    parts = [head]
    # The subdivided head is lower than Suzanne's cage: measure it, so the doll is exactly `height` tall.
    top = mesh_io.world_mesh(head, bpy.context.evaluated_depsgraph_get())[0][:, 2].max()
    bottom = top - height

    body_mesh = bpy.data.meshes.new("Doll body")
    bm = bmesh.new()

    def cylinder(radius, z0, z1, y=0.0):
        bmesh.ops.create_cone(bm, cap_ends=True, segments=96, radius1=radius, radius2=radius, depth=z1 - z0,
                              matrix=Matrix.Translation((0.0, y, 0.5 * (z0 + z1))))

    cylinder(half_width, bottom, bottom + 0.25)  # socle: a plate and a moulding
    cylinder(0.92 * half_width, bottom + 0.23, bottom + 0.38)
    waist = -1.85
    torso(bm, centre=(0.0, 0.05, waist), half=(half_width, 0.75), top=0.9, bottom=waist - (bottom + 0.36))
    cylinder(0.4, -1.6, -0.3, y=0.02)  # the neck rises behind the chin into the cranium
    bmesh.ops.triangulate(bm, faces=bm.faces)
    bm.to_mesh(body_mesh)
    bm.free()
    body = bpy.data.objects.new("Doll body", body_mesh)
    collection.objects.link(body)
    parts.append(body)

    depsgraph = bpy.context.evaluated_depsgraph_get()
    vertices, faces, offset = [], [], 0
    for part in parts:
        v, t = mesh_io.world_mesh(part, depsgraph)
        vertices.append(v)
        faces.append(t + offset)
        offset += len(v)
    for part in parts:
        data = part.data
        bpy.data.objects.remove(part)
        bpy.data.meshes.remove(data)
    vertices = (np.concatenate(vertices) - (0.0, 0.0, bottom)) / height  # 1 unit tall, standing at z = 0
    return mesh_object("Doll", vertices, np.concatenate(faces), collection)
