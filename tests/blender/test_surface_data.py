"""The source's UV maps, material slots and point attributes on the weathered result (issue 12), in bpy.

References come from Blender itself: mathutils' BVH tree finds each nearest source point and
barycentric_transform interpolates the source's UVs there, independently of core.surface.
"""
from __future__ import annotations

import bpy
import numpy as np
import pytest
from mathutils import Vector
from mathutils.bvhtree import BVHTree
from mathutils.geometry import barycentric_transform


def two_material_cube():
    """The default cube (UV map "UVMap", Blender's cross layout) with two materials: faces with a normal
    pointing to -x, -y or +z get "Rock", the others "Moss"."""
    cube = bpy.data.objects["Cube"]
    mesh = cube.data
    mesh.materials.clear()
    for name in ("Rock", "Moss"):
        mesh.materials.append(bpy.data.materials.new(name))
    for poly in mesh.polygons:
        n = poly.normal
        poly.material_index = 0 if (n.x < -0.5 or n.y < -0.5 or n.z > 0.5) else 1
    return cube


def weather(select, obj, **props):
    select(obj)
    props.setdefault("resolution", 64)
    assert bpy.ops.object.weather_stone(**props) == {'FINISHED'}
    return bpy.context.active_object


def arrays(obj):
    mesh = obj.data
    co = np.empty(len(mesh.vertices) * 3, np.float32)
    mesh.vertices.foreach_get("co", co)
    m = np.array([tuple(r) for r in obj.matrix_world])
    world = co.reshape(-1, 3).astype(float) @ m[:3, :3].T + m[:3, 3]
    corners = np.empty(len(mesh.loops), np.int32)
    mesh.loops.foreach_get("vertex_index", corners)
    sizes = np.empty(len(mesh.polygons), np.int32)
    mesh.polygons.foreach_get("loop_total", sizes)
    return world, corners, np.repeat(np.arange(len(sizes)), sizes)


def source_reference(obj):
    """(BVH over the source's loop triangles, the triangles' UVs by map, their polygons) in world space."""
    mesh = obj.data
    mesh.calc_loop_triangles()
    world = [obj.matrix_world @ v.co for v in mesh.vertices]
    tris = [tuple(t.vertices) for t in mesh.loop_triangles]
    uvs = {layer.name: [[Vector((*layer.uv[i].vector, 0.0)) for i in t.loops] for t in mesh.loop_triangles]
           for layer in mesh.uv_layers}
    polygons = [t.polygon_index for t in mesh.loop_triangles]
    return BVHTree.FromPolygons(world, tris), world, tris, uvs, polygons


def uv_at(reference, name, point):
    bvh, world, tris, uvs, _ = reference
    location, _, index, _ = bvh.find_nearest(Vector(point))
    a, b, c = (world[i] for i in tris[index])
    return np.array(barycentric_transform(location, a, b, c, *uvs[name][index]))[:2]


def away_from_edges(points, margin):
    """Points of the 2-unit cube's result whose two largest coordinates differ: not within `margin` of an
    edge of the cube (where two faces are equally near)."""
    s = np.sort(np.abs(points), axis=1)
    return s[:, 2] - s[:, 1] > margin


def test_a_weathered_cube_keeps_its_uv_map_and_its_two_materials(select):
    cube = two_material_cube()
    reference = source_reference(cube)
    result = weather(select, cube, radius=2.0, seed=3)
    mesh = result.data
    assert [layer.name for layer in mesh.uv_layers] == ["UVMap"]
    assert mesh.uv_layers.active.name == "UVMap"
    assert [m.name for m in mesh.materials] == ["Rock", "Moss"]

    world, corners, corner_faces = arrays(result)
    voxel = 2.0 / 64
    got = np.empty(len(mesh.loops) * 2, np.float32)
    mesh.uv_layers["UVMap"].uv.foreach_get("vector", got)
    got = got.reshape(-1, 2)
    away = np.flatnonzero(away_from_edges(world[corners], 2 * voxel))
    rng = np.random.default_rng(0)
    sample = rng.choice(away, min(3000, len(away)), replace=False)
    want = np.array([uv_at(reference, "UVMap", world[corners[i]]) for i in sample])
    close = np.linalg.norm(got[sample] - want, axis=1) <= 0.02
    assert close.mean() >= 0.95, close.mean()

    # Every face away from the edges has the material of the source face under it.
    bvh, _, _, _, polygons = reference
    material = np.empty(len(mesh.polygons), np.int32)
    mesh.polygons.foreach_get("material_index", material)
    centres = np.stack([np.bincount(corner_faces, weights=world[corners, d]) for d in range(3)], axis=1)
    centres /= np.bincount(corner_faces)[:, None]
    faces = np.flatnonzero(away_from_edges(centres, 2 * voxel))
    faces = rng.choice(faces, min(3000, len(faces)), replace=False)
    source_material = [cube.data.polygons[polygons[bvh.find_nearest(Vector(c))[2]]].material_index
                       for c in centres[faces]]
    np.testing.assert_array_equal(material[faces], source_material)
    assert set(np.unique(material)) == {0, 1}
    # The result's own attributes stay.
    for name in ("mineral_colour", "mineral_index", "weathering_depth"):
        assert name in mesh.attributes


def test_faces_across_the_cubes_seams_stay_in_one_island(select):
    cube = bpy.data.objects["Cube"]
    reference = source_reference(cube)
    result = weather(select, cube, radius=2.0)
    world, corners, corner_faces = arrays(result)
    uv = np.empty(len(result.data.loops) * 2, np.float32)
    result.data.uv_layers["UVMap"].uv.foreach_get("vector", uv)
    # Marching-cubes triangles: three corners each. A face spanning two of the default cube's UV squares
    # that do not touch in the layout would have a UV edge of a quarter or more; within one square, or
    # across the edges where squares touch, a face is a few hundredths at most (near a rounded edge the
    # nearest points of its corners lie on both sides of it, up to twice the depth apart).
    tri_uv = uv.reshape(-1, 3, 2)
    uv_edge = np.linalg.norm(tri_uv - np.roll(tri_uv, 1, axis=1), axis=2).max(axis=1)
    assert uv_edge.max() < 0.1
    # Taken corner by corner at the nearest points, some faces would span a seam: the test can tell.
    seams = np.flatnonzero(~away_from_edges(world[corners], 2.0 / 64)[::3])[:400]
    naive = np.array([[uv_at(reference, "UVMap", world[corners[3 * f + k]]) for k in range(3)] for f in seams])
    assert (np.linalg.norm(naive - np.roll(naive, 1, axis=1), axis=2).max(axis=1) > 0.2).any()


def test_point_attributes_carry_over_interpolated(select):
    cube = bpy.data.objects["Cube"]
    mesh = cube.data
    heat = mesh.attributes.new("heat", 'FLOAT', 'POINT')
    xs = np.array([v.co.x for v in mesh.vertices], np.float32)
    heat.data.foreach_set("value", xs)  # linear in x: exact anywhere on a face
    tint = mesh.color_attributes.new("tint", 'FLOAT_COLOR', 'POINT')
    tint.data.foreach_set("color", np.repeat(np.array([[0.2, 0.4, 0.6, 1.0]], np.float32), len(xs), 0).ravel())
    result = weather(select, cube, radius=1.5)
    world, _, _ = arrays(result)
    out = result.data
    assert {"heat", "tint", "mineral_colour", "mineral_index", "weathering_depth"} <= set(out.attributes.keys())
    values = np.empty(len(out.vertices), np.float32)
    out.attributes["heat"].data.foreach_get("value", values)
    bvh = BVHTree.FromObject(cube, bpy.context.evaluated_depsgraph_get())
    sample = np.random.default_rng(1).choice(len(world), 2000, replace=False)
    nearest_x = np.array([bvh.find_nearest(Vector(world[i]))[0].x for i in sample])
    np.testing.assert_allclose(values[sample], nearest_x, atol=1e-4)
    colours = np.empty(len(out.vertices) * 4, np.float32)
    out.attributes["tint"].data.foreach_get("color", colours)
    assert np.abs(colours.reshape(-1, 4) - [0.2, 0.4, 0.6, 1.0]).max() < 1e-5


def test_minerals_option_and_a_source_without_materials_give_stone_weathering(select):
    cube = two_material_cube()
    result = weather(select, cube, radius=1.5, materials='MINERALS')
    assert [m.name for m in result.data.materials] == ["StoneWeathering"]
    assert "UVMap" in result.data.uv_layers  # UVs come along whatever the materials
    cube.data.materials.clear()
    result = weather(select, cube, radius=1.5)
    assert [m.name for m in result.data.materials] == ["StoneWeathering"]


def test_every_uv_map_comes_with_its_name_and_the_active_one_stays_active(select):
    cube = bpy.data.objects["Cube"]
    second = cube.data.uv_layers.new(name="Detail")
    uv = np.empty(len(cube.data.loops) * 2, np.float32)
    cube.data.uv_layers["UVMap"].uv.foreach_get("vector", uv)
    second.uv.foreach_set("vector", (uv * 0.5 + 0.25).astype(np.float32))
    cube.data.uv_layers.active = second
    result = weather(select, cube, radius=1.5)
    layers = result.data.uv_layers
    assert [layer.name for layer in layers] == ["UVMap", "Detail"]
    assert layers.active.name == "Detail"
    a = np.empty(len(result.data.loops) * 2, np.float32)
    b = np.empty_like(a)
    layers["UVMap"].uv.foreach_get("vector", a)
    layers["Detail"].uv.foreach_get("vector", b)
    np.testing.assert_allclose(b, a * 0.5 + 0.25, atol=1e-5)  # interpolation is linear in the UVs


def test_a_sphere_without_uvs_keeps_the_stone_material_and_gets_no_uv_map(select):
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=3, calc_uvs=False)
    sphere = bpy.context.active_object
    assert len(sphere.data.uv_layers) == 0
    result = weather(select, sphere, resolution=32, radius=1.0)
    assert len(result.data.uv_layers) == 0
    assert [m.name for m in result.data.materials] == ["StoneWeathering"]


@pytest.mark.parametrize("keep_original", [True, False])
def test_a_replaced_mesh_takes_the_surface_data_too(select, keep_original):
    cube = two_material_cube()
    result = weather(select, cube, radius=1.5, keep_original=keep_original)
    assert (result == cube) is (not keep_original)
    assert "UVMap" in result.data.uv_layers and [m.name for m in result.data.materials] == ["Rock", "Moss"]


def test_a_result_of_quads_takes_the_uv_map_face_by_face(ext):
    # carry_over on a mesh of quads (not marching cubes' triangles): its faces read their corner counts.
    import bmesh

    cube = bpy.data.objects["Cube"]
    reference = source_reference(cube)
    surface = ext.operators.transfer.read_source(cube, bpy.context.evaluated_depsgraph_get())
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=1.96)
    bmesh.ops.subdivide_edges(bm, edges=bm.edges[:], cuts=15, use_grid_fill=True)
    mesh = bpy.data.meshes.new("quads")
    bm.to_mesh(mesh)
    bm.free()
    quads = bpy.data.objects.new("quads", mesh)
    bpy.context.scene.collection.objects.link(quads)
    assert len(mesh.loops) == 4 * len(mesh.polygons)
    done = ext.operators.transfer.carry_over(quads, surface, 'SOURCE', 2.0 / 64)
    assert done["uv_maps"] == ["UVMap"] and done["materials"]
    world, corners, _ = arrays(quads)
    got = np.empty(len(mesh.loops) * 2, np.float32)
    mesh.uv_layers["UVMap"].uv.foreach_get("vector", got)
    got = got.reshape(-1, 2)
    away = np.flatnonzero(away_from_edges(world[corners], 0.1))
    want = np.array([uv_at(reference, "UVMap", world[corners[i]]) for i in away])
    np.testing.assert_allclose(got[away], want, atol=1e-5)


def test_a_source_with_nothing_to_carry_makes_no_surface_query(ext, monkeypatch):
    # no UV map, no attribute, no material: carry_over returns at once (the query costs a second or more on
    # a big result) and the result keeps its own material
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=3, calc_uvs=False)
    sphere = bpy.context.active_object
    surface = ext.operators.transfer.read_source(sphere, bpy.context.evaluated_depsgraph_get())
    assert not surface.uv_maps and not surface.attributes and not surface.has_materials
    copy = sphere.copy()
    copy.data = sphere.data.copy()
    bpy.context.scene.collection.objects.link(copy)

    def no_query(*args, **kw):
        raise AssertionError("a surface query with nothing to carry")

    monkeypatch.setattr(ext.core.surface.carry.SurfaceIndex, "for_voxels", no_query)  # where the mapping queries
    done = ext.operators.transfer.carry_over(copy, surface, 'SOURCE', 0.05)
    assert done["uv_maps"] == [] and done["attributes"] == [] and not done["materials"]
    assert len(copy.data.uv_layers) == 0
