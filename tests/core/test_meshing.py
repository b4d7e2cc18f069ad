"""Round trips mesh -> voxels -> mesh against analytic shapes, weathered features through the smoothing,
and the per-vertex stone: mineral, colour and weathering depth."""
import types
from dataclasses import dataclass

import numpy as np
import pytest
import trimesh

from core.errors import WeatheringError
from core.volume.grid import Grid
from core.volume.meshing import mesh_volume, mineral_colours, surface_attributes
from core.volume.voxelise import SDF_BAND, voxelise
from core.weathering.minerals import Mineral


def centres(grid):
    return grid.slab_points(0, grid.shape[0])


def box_distance(points, half, rotation=np.eye(3), centre=(0, 0, 0)):
    q = (np.asarray(points) - centre) @ rotation
    a = np.abs(q) - np.asarray(half)
    return np.linalg.norm(np.maximum(a, 0), axis=-1) + np.minimum(a.max(axis=-1), 0)


def as_trimesh(v, f):
    # process=False: judge the mesh as produced, without trimesh merging anything
    return trimesh.Trimesh(v, f, process=False)


def assert_closed_and_outward(v, f, genus=0):
    assert v.dtype == np.float64 and v.shape[1] == 3
    assert f.dtype == np.int32 and f.shape[1] == 3
    tm = as_trimesh(v, f)
    assert tm.is_watertight
    assert tm.is_winding_consistent
    assert tm.volume > 0  # outward normals
    assert tm.euler_number == 2 - 2 * genus
    # merging coincident vertices (as Blender's "merge by distance" would) must not open cracks
    assert trimesh.Trimesh(v, f).is_watertight
    return tm


def normal_error_degrees(tm, true_normals):
    cos = np.clip(np.sum(tm.vertex_normals * true_normals, axis=1), -1, 1)
    return np.degrees(np.arccos(cos))


@pytest.fixture(scope="module")
def sphere_voxels():
    m = trimesh.creation.icosphere(subdivisions=5, radius=1.5)
    return voxelise(m.vertices, m.faces, resolution=100)


# --- round trips ----------------------------------------------------------------------------------


def test_sphere_round_trip_has_no_stair_steps(sphere_voxels):
    vox = sphere_voxels
    h = vox.grid.voxel_size
    v, f = mesh_volume(vox.occupancy, vox.grid, original_sdf=vox.sdf)
    tm = assert_closed_and_outward(v, f)
    r = np.linalg.norm(v, axis=1)
    assert np.sqrt(np.mean((r - 1.5) ** 2)) / h < 0.15
    assert normal_error_degrees(tm, v / r[:, None]).mean() < 5.0
    assert tm.volume == pytest.approx(4 / 3 * np.pi * 1.5**3, rel=0.005)


def test_the_accuracy_criterion_does_see_stair_steps(sphere_voxels):
    # the same measurement on the raw voxels fails, so the round-trip test above has teeth
    vox = sphere_voxels
    v, f = mesh_volume(vox.occupancy, vox.grid, smoothing=0)
    r = np.linalg.norm(v, axis=1)
    assert np.sqrt(np.mean((r - 1.5) ** 2)) / vox.grid.voxel_size > 0.15
    assert normal_error_degrees(as_trimesh(v, f), v / r[:, None]).mean() > 5.0


def test_cube_keeps_its_faces_and_sharp_corners():
    half = np.array([1.0, 0.7, 0.5])
    r = trimesh.transformations.rotation_matrix(0.3, [1, 2, 3])
    m = trimesh.creation.box(extents=2 * half)
    m.apply_transform(r)
    rot = r[:3, :3]
    vox = voxelise(m.vertices, m.faces, resolution=80)
    h = vox.grid.voxel_size
    v, f = mesh_volume(vox.occupancy, vox.grid, original_sdf=vox.sdf)
    tm = assert_closed_and_outward(v, f)
    d = box_distance(v, half, rot) / h
    assert np.sqrt(np.mean(d**2)) < 0.05
    assert np.abs(d).max() < 0.5  # marching cubes bevels edges within a cell, never more
    assert tm.volume == pytest.approx(8 * half.prod(), rel=0.005)
    # every corner is reached to within a voxel: no rounding from the meshing
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half @ rot.T
    gap = np.linalg.norm(v[None, :, :] - corners[:, None, :], axis=-1).min(axis=1) / h
    assert gap.max() < 1.0


def test_faces_through_voxel_centres_round_trip():
    # the surface passes exactly through rows of voxel centres, where marching cubes would otherwise
    # put several coincident vertices
    half = np.array([1.0, 0.7, 0.5])
    m = trimesh.creation.box(extents=2 * half)
    vox = voxelise(m.vertices, m.faces, resolution=80)
    v, f = mesh_volume(vox.occupancy, vox.grid, original_sdf=vox.sdf)
    tm = assert_closed_and_outward(v, f)
    d = box_distance(v, half) / vox.grid.voxel_size
    assert np.abs(d).max() < 0.01
    assert tm.volume == pytest.approx(8 * half.prod(), rel=0.005)


def test_torus_round_trip():
    m = trimesh.creation.torus(major_radius=1.0, minor_radius=0.35, major_sections=128, minor_sections=64)
    vox = voxelise(m.vertices, m.faces, resolution=100)
    h = vox.grid.voxel_size
    v, f = mesh_volume(vox.occupancy, vox.grid, original_sdf=vox.sdf)
    tm = assert_closed_and_outward(v, f, genus=1)
    ring = np.hypot(v[:, 0], v[:, 1]) - 1.0
    d = (np.hypot(ring, v[:, 2]) - 0.35) / h
    assert np.sqrt(np.mean(d**2)) < 0.1
    tube = np.stack([ring * v[:, 0] / np.hypot(v[:, 0], v[:, 1]), ring * v[:, 1] / np.hypot(v[:, 0], v[:, 1]), v[:, 2]], 1)
    assert normal_error_degrees(tm, tube / np.linalg.norm(tube, axis=1, keepdims=True)).mean() < 5.0


def test_thin_plate_round_trip_keeps_its_thickness():
    half = np.array([1.0, 1.0, 0.03])  # 3 voxels thick at 100 across
    r = trimesh.transformations.rotation_matrix(0.2, [1, 0, 0])
    m = trimesh.creation.box(extents=2 * half)
    m.apply_transform(r)
    vox = voxelise(m.vertices, m.faces, resolution=100)
    h = vox.grid.voxel_size
    v, f = mesh_volume(vox.occupancy, vox.grid, original_sdf=vox.sdf)
    tm = assert_closed_and_outward(v, f)
    d = box_distance(v, half, r[:3, :3]) / h
    assert np.sqrt(np.mean(d**2)) < 0.1
    assert tm.volume == pytest.approx(8 * half.prod(), rel=0.02)


def test_open_mesh_round_trip_is_closed():
    s = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    faces = s.faces[s.triangles_center[:, 2] < 0.8]
    vox = voxelise(s.vertices, faces, resolution=60)
    v, f = mesh_volume(vox.occupancy, vox.grid, original_sdf=vox.sdf)
    assert_closed_and_outward(v, f)
    r = np.linalg.norm(v, axis=1)
    below_rim = v[:, 2] < 0.7
    assert np.sqrt(np.mean((r[below_rim] - 1.0) ** 2)) / vox.grid.voxel_size < 0.15


def test_without_original_the_bool_volume_is_smoothed(sphere_voxels):
    vox = sphere_voxels
    h = vox.grid.voxel_size
    v, f = mesh_volume(vox.occupancy, vox.grid)
    tm = assert_closed_and_outward(v, f)
    r = np.linalg.norm(v, axis=1)
    assert normal_error_degrees(tm, v / r[:, None]).mean() < 5.0
    assert np.sqrt(np.mean((r - 1.5) ** 2)) / h < 0.15


def test_volume_touching_the_border_is_still_closed():
    grid = Grid((0.0, 0.0, 0.0), 0.1, (12, 10, 8))
    vol = np.zeros(grid.shape, bool)
    vol[:6, 2:8, 0:5] = True  # touches three faces of the array
    v, f = mesh_volume(vol, grid, smoothing=0)
    tm = assert_closed_and_outward(v, f)
    assert tm.volume == pytest.approx(6 * 6 * 5 * 0.1**3, rel=0.15)


# --- weathered surfaces ---------------------------------------------------------------------------


@dataclass
class Slab:
    vox: object
    top: float  # world z of the original top face
    volume: np.ndarray
    recess_floor: float  # world z of the receded floor's raw voxel surface (midway between centres)
    pit_centre: tuple
    pit_depth: float  # raw voxel depth of the pit below the top, world
    bump_centre: tuple


@pytest.fixture(scope="module")
def weathered_slab():
    """A box whose top face has a ball pit (radius 5 voxels) on the left and, on the right, a floor receded
    by ~4 voxels with a hemispherical bump (radius 4 voxels) left standing on it."""
    half = np.array([1.0, 1.0, 0.5])
    offset = np.array([0.0013, 0.0021, 0.0017])  # keep voxel centres off the faces
    m = trimesh.creation.box(extents=2 * half)
    m.apply_translation(offset)
    vox = voxelise(m.vertices, m.faces, resolution=80)
    g = vox.grid
    h = g.voxel_size
    p = centres(g)
    top = 0.5 + offset[2]
    k_top = np.floor((top - g.origin[2]) / h)  # last voxel centre below the top
    floor = g.origin[2] + (k_top - 4 + 0.5) * h  # halfway between centres: where raw voxels put the surface
    pit_c = (-0.4, 0.0, top)
    pit = np.linalg.norm(p - pit_c, axis=-1) < 5 * h
    bump_c = (0.6, 0.0, floor)
    recess = (p[..., 0] > 0.2) & (p[..., 2] > floor)
    bump = np.linalg.norm(p - bump_c, axis=-1) < 4 * h
    vol = vox.occupancy & ~pit & ~(recess & ~bump)
    # raw pit depth along its axis: the deepest removed centre plus half a voxel
    axis_cells = pit[np.argmin(np.abs(p[:, 0, 0, 0] + 0.4)), np.argmin(np.abs(p[0, :, 0, 1])), :]
    deepest = p[0, 0, np.flatnonzero(axis_cells)[0], 2]
    return Slab(vox, top, vol, floor, pit_c, top - (deepest - 0.5 * h), bump_c)


def test_default_smoothing_keeps_pits_and_bumps(weathered_slab):
    s = weathered_slab
    g = s.vox.grid
    h = g.voxel_size
    v, f = mesh_volume(s.volume, g, original_sdf=s.vox.sdf)
    assert_closed_and_outward(v, f)
    pit_axis = (np.hypot(v[:, 0] - s.pit_centre[0], v[:, 1]) < h) & (v[:, 2] > s.top - 10 * h)
    assert s.top - v[pit_axis, 2].min() == pytest.approx(s.pit_depth, abs=0.5 * h)
    bump_axis = (np.hypot(v[:, 0] - s.bump_centre[0], v[:, 1]) < h) & (v[:, 2] > s.top - 8 * h)
    bump_height = v[bump_axis, 2].max() - s.recess_floor
    assert bump_height > 3.0 * h  # of its 4 voxels
    flat = (v[:, 0] > 0.3) & (np.hypot(v[:, 0] - 0.6, v[:, 1]) > 8 * h) & (np.abs(v[:, 0]) < 0.9) \
        & (np.abs(v[:, 1]) < 0.9) & (v[:, 2] > s.top - 8 * h)
    assert np.abs(v[flat, 2] - s.recess_floor).max() < 0.05 * h


def test_skipping_cells_without_surface_changes_nothing(weathered_slab, monkeypatch):
    """mesh_volume tells marching cubes which cells hold surface; the mesh must be the one a scan of every
    cell gives (this breaks if scikit-image changes which corner of a cell it reads the mask at)."""
    import core.volume.meshing as meshing

    s = weathered_slab
    assert meshing._surface_cells(s.volume).mean() < 0.5  # it does skip most of the box
    v, f = mesh_volume(s.volume, s.vox.grid, original_sdf=s.vox.sdf)
    monkeypatch.setattr(meshing, "_surface_cells", lambda inside: None)
    v_all, f_all = mesh_volume(s.volume, s.vox.grid, original_sdf=s.vox.sdf)
    np.testing.assert_array_equal(v, v_all)
    np.testing.assert_array_equal(f, f_all)


def test_untouched_surface_stays_exactly_where_it_was(weathered_slab):
    s = weathered_slab
    g = s.vox.grid
    h = g.voxel_size
    v, f = mesh_volume(s.volume, g, original_sdf=s.vox.sdf)
    far = (v[:, 0] < -0.1) & (np.hypot(v[:, 0] - s.pit_centre[0], v[:, 1]) > 9 * h) \
        & (np.abs(v[:, 0]) < 0.9) & (np.abs(v[:, 1]) < 0.9) & (v[:, 2] > s.top - 0.5 * h)
    assert far.sum() > 100
    assert np.abs(v[far, 2] - s.top).max() < 1e-3 * h
    # and nothing anywhere pokes out of the original
    out = box_distance(v, [1.0, 1.0, 0.5], centre=[0.0013, 0.0021, 0.0017]) / h
    assert out.max() < 1e-3


def test_smoothing_strength_is_exposed():
    # a sphere whose upper half lost a 3-voxel shell: raw voxels show steps, smoothing removes them,
    # and stronger smoothing rounds the seam more
    m = trimesh.creation.icosphere(subdivisions=5, radius=1.5)
    vox = voxelise(m.vertices, m.faces, resolution=100)
    h = vox.grid.voxel_size
    p = centres(vox.grid)
    eroded = vox.occupancy & ~((p[..., 2] > 0) & (np.linalg.norm(p, axis=-1) > 1.5 - 3 * h))
    errors = {}
    for sigma in (0.0, 1.0):
        v, f = mesh_volume(eroded, vox.grid, original_sdf=vox.sdf, smoothing=sigma)
        tm = assert_closed_and_outward(v, f)
        r = np.linalg.norm(v, axis=1)
        cap = v[:, 2] > 10 * h
        errors[sigma] = normal_error_degrees(tm, v / r[:, None])[cap].mean()
        assert np.median(r[cap]) == pytest.approx(1.5 - 3 * h, abs=0.3 * h)
    assert errors[0.0] > 8.0
    assert errors[1.0] < 5.0


def test_inputs_are_left_alone(sphere_voxels):
    vox = sphere_voxels
    occ = vox.occupancy.copy()
    occ[40:, 40:, 60:] = False
    sdf = vox.sdf.copy()
    before_occ, before_sdf = occ.copy(), sdf.copy()
    occ.flags.writeable = False
    sdf.flags.writeable = False
    mesh_volume(occ, vox.grid, original_sdf=sdf)
    assert np.array_equal(occ, before_occ) and np.array_equal(sdf, before_sdf)


@pytest.mark.parametrize(
    "make, words",
    [
        (lambda g, s: dict(volume=np.zeros((3, 3, 3), bool)), "shape"),
        (lambda g, s: dict(volume=np.ones(g.shape, np.uint8)), "bool"),
        (lambda g, s: dict(volume=np.zeros(g.shape, bool)), "empty"),
        (lambda g, s: dict(smoothing=-1.0), "smoothing"),
        (lambda g, s: dict(smoothing="lots"), "smoothing"),
        (lambda g, s: dict(original_sdf=s[:-1]), "original_sdf"),
        (lambda g, s: dict(original_sdf=(s < 0)), "original_sdf"),
    ],
)
def test_bad_input_is_refused_with_a_reason(make, words):
    m = trimesh.creation.box(extents=[1, 1, 1])
    vox = voxelise(m.vertices, m.faces, resolution=10)
    kwargs = dict(volume=vox.occupancy, original_sdf=vox.sdf)
    kwargs.update(make(vox.grid, vox.sdf))
    volume = kwargs.pop("volume")
    with pytest.raises(WeatheringError, match=words):
        mesh_volume(volume, vox.grid, **kwargs)


# --- surface attributes ---------------------------------------------------------------------------


TWO_MINERALS = (Mineral("a", 0.0, 0.5, 1.0), Mineral("b", 0.5, 1.0, 1.0))


def test_two_minerals_are_carried_to_their_vertices(sphere_voxels):
    vox = sphere_voxels
    g = vox.grid
    h = g.voxel_size
    p = centres(g)
    material = np.where(p[..., 0] < 0, 0.2, 0.8)  # west half mineral 0, east half mineral 1
    v, f = mesh_volume(vox.occupancy, g, original_sdf=vox.sdf)
    index, depth = surface_attributes(v, g, material, TWO_MINERALS, vox.sdf, faces=f)
    assert index.dtype == np.int32 and index.shape == (len(v),)
    assert np.all(index[v[:, 0] < -h] == 0)
    assert np.all(index[v[:, 0] > h] == 1)
    # nothing receded
    assert depth.dtype == np.float32
    assert np.abs(depth).max() < 0.02 * h
    rgba = mineral_colours(index, [(1.0, 0.0, 0.0), (0.0, 0.0, 1.0)])
    assert rgba.shape == (len(v), 4) and rgba.dtype == np.float32
    assert np.all(rgba[v[:, 0] < -h] == (1, 0, 0, 1))
    assert np.all(rgba[v[:, 0] > h] == (0, 0, 1, 1))


def test_the_exposed_grain_is_reported_not_the_air_in_front(sphere_voxels):
    # material differs inside and outside the (weathered) solid: the vertex belongs to the stone
    vox = sphere_voxels
    g = vox.grid
    p = centres(g)
    eroded = vox.occupancy & (p[..., 2] < 0.7)
    material = np.where(eroded, 0.2, 0.9)
    v, f = mesh_volume(eroded, g, original_sdf=vox.sdf)
    index, _ = surface_attributes(v, g, material, TWO_MINERALS, vox.sdf, faces=f)
    assert np.mean(index == 0) > 0.99
    # the marching-cubes normals the pipeline passes instead: outward and unit, so the same probe
    v2, f2, n2 = mesh_volume(eroded, g, original_sdf=vox.sdf, normals=True)
    np.testing.assert_array_equal(v2, v)
    assert n2.shape == v.shape and np.allclose(np.linalg.norm(n2, axis=1), 1.0, atol=1e-5)
    from core.volume.meshing import _vertex_normals
    assert np.mean(np.sum(n2 * _vertex_normals(v, f), axis=1) > 0.9) > 0.99
    index2, _ = surface_attributes(v, g, material, TWO_MINERALS, vox.sdf, normals=n2)
    assert np.mean(index2 == 0) > 0.99
    # without faces the nearest voxel is read, which is as often air as stone
    index_nearest, _ = surface_attributes(v, g, material, TWO_MINERALS, vox.sdf)
    assert np.mean(index_nearest == 0) < 0.9


@pytest.mark.parametrize("recession", [2, 6])  # within the stored band, and beyond it
def test_depth_is_how_far_the_surface_receded(weathered_slab, recession):
    s = weathered_slab
    g = s.vox.grid
    h = g.voxel_size
    p = centres(g)
    k_top = np.floor((s.top - g.origin[2]) / h)
    floor = g.origin[2] + (k_top - recession + 0.5) * h
    vol = s.vox.occupancy & ~((p[..., 0] > 0.0) & (p[..., 2] > floor))
    v, f = mesh_volume(vol, g, original_sdf=s.vox.sdf)
    material = np.full(g.shape, 0.3)
    index, depth = surface_attributes(v, g, material, TWO_MINERALS, s.vox.sdf, faces=f)
    assert np.all(index == 0)
    hollow = (v[:, 0] > 0.2) & (np.abs(v[:, 0]) < 0.8) & (np.abs(v[:, 1]) < 0.8) & (v[:, 2] > s.top - 10 * h)
    untouched = (v[:, 0] < -0.2) & (np.abs(v[:, 0]) < 0.8) & (np.abs(v[:, 1]) < 0.8) & (v[:, 2] > s.top - 0.5 * h)
    assert recession > SDF_BAND or recession < SDF_BAND - 0.5
    # the floor is where the voxels put it (the blur lifts a thin removed layer by a fraction of a voxel)
    assert v[hollow, 2] == pytest.approx(floor, abs=0.15 * h)
    # and depth is the distance from each vertex to the original top face: within a tenth of a voxel
    # (the distance estimate reads the side faces a few voxels away), exact away from them
    assert depth[hollow] == pytest.approx(s.top - v[hollow, 2], abs=0.1 * h)
    inner = hollow & (np.abs(v[:, 1]) < 0.6) & (v[:, 0] < 0.6)
    assert depth[inner] == pytest.approx(s.top - v[inner, 2], abs=0.02 * h)
    assert np.abs(depth[untouched]).max() < 0.01 * h
    assert depth.min() >= 0
    # what the pipeline passes instead: the weathering's own distance transform and a material function
    from core.volume.morphology import squared_distance_to_background
    d2 = squared_distance_to_background(s.vox.occupancy)
    asked = []
    field = types.SimpleNamespace(at=lambda cells: asked.append(cells) or material[tuple(cells.T)])
    index2, depth2 = surface_attributes(v, g, field, TWO_MINERALS, s.vox.sdf, faces=f, distance=d2)
    np.testing.assert_array_equal(index2, index)
    np.testing.assert_allclose(depth2, depth, atol=1e-6 * h)
    assert len(asked) == 1 and len(np.unique(asked[0], axis=0)) == len(asked[0]) < len(v)


def receded_by_six(s):
    """The slab's right half receded six voxels (a hollow deeper than the stored band): its grid, mesh, a
    material of one mineral and the original's whole distance to the air."""
    from core.volume.morphology import squared_distance_to_background

    g = s.vox.grid
    p = centres(g)
    k_top = np.floor((s.top - g.origin[2]) / g.voxel_size)
    floor = g.origin[2] + (k_top - 6 + 0.5) * g.voxel_size
    v, f = mesh_volume(s.vox.occupancy & ~((p[..., 0] > 0.0) & (p[..., 2] > floor)), g, original_sdf=s.vox.sdf)
    return g, v, f, np.full(g.shape, 0.3), squared_distance_to_background(s.vox.occupancy)


def test_a_narrow_distance_gives_the_wide_ones_depths(weathered_slab):
    """The band job's depth attribute reads a distance exact only up to a limit, and the grid's wider one
    where a depth would read a clipped voxel: its depths are the wide distance's, bit for bit, whether the
    narrow one sufficed or not. (Reading the clipped distance without the fallback fails the first case.)"""
    from core.weathering.band import band_distance

    s = weathered_slab
    g, v, f, material, wide = receded_by_six(s)
    _, want = surface_attributes(v, g, material, TWO_MINERALS, s.vox.sdf, faces=f, distance=wide)
    assert want.max() > SDF_BAND * g.voxel_size  # the hollow is deeper than the stored band: the distance is read
    for limit, widened in ((16, True), (60, None), (90, None), (200, False)):
        calls = []
        narrow = band_distance(s.vox.occupancy, limit)
        _, got = surface_attributes(v, g, material, TWO_MINERALS, s.vox.sdf, faces=f, distance=narrow,
                                    distance_limit=limit, wider_distance=lambda: calls.append(1) or wide)
        np.testing.assert_array_equal(got, want)
        assert widened is None or len(calls) == int(widened), limit
        if widened:  # the clipped distance alone gives other depths
            _, clipped = surface_attributes(v, g, material, TWO_MINERALS, s.vox.sdf, faces=f, distance=narrow)
            assert not np.array_equal(clipped, want)


@pytest.mark.parametrize("group", [4, 16])
def test_depths_read_in_groups_of_points_are_one_boxs(weathered_slab, group, monkeypatch):
    # each group of hollow points reads the distance on its own small box: bit for bit one box's depths
    import core.volume.meshing as meshing

    s = weathered_slab
    g, v, f, material, wide = receded_by_six(s)
    monkeypatch.setattr(meshing, "DEPTH_GROUP", 1 << 20)
    _, one_box = surface_attributes(v, g, material, TWO_MINERALS, s.vox.sdf, faces=f, distance=wide)
    assert one_box.max() > SDF_BAND * g.voxel_size  # hollow points deeper than the band: the distance is read
    monkeypatch.setattr(meshing, "DEPTH_GROUP", group)
    _, grouped = surface_attributes(v, g, material, TWO_MINERALS, s.vox.sdf, faces=f, distance=wide)
    np.testing.assert_array_equal(grouped, one_box)


def test_minerals_cover_their_intervals_and_the_top_bound():
    g = Grid((0.0, 0.0, 0.0), 1.0, (4, 1, 1))
    material = np.array([0.0, 0.5, 1.0, 1.7]).reshape(4, 1, 1)
    v = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0]])
    sdf = np.zeros(g.shape, np.float32)
    index, depth = surface_attributes(v, g, material, TWO_MINERALS, sdf)
    # 0.0 -> first, 0.5 starts the second, 1.0 is the top bound (included), 1.7 is beyond: nearest
    assert index.tolist() == [0, 1, 1, 1]


def test_attribute_refusals(sphere_voxels):
    vox = sphere_voxels
    g = vox.grid
    v = np.zeros((3, 3))
    with pytest.raises(WeatheringError, match="material"):
        surface_attributes(v, g, np.zeros((2, 2, 2)), TWO_MINERALS, vox.sdf)
    with pytest.raises(WeatheringError, match="mineral"):
        surface_attributes(v, g, np.zeros(g.shape), (), vox.sdf)
    with pytest.raises(WeatheringError, match="Mineral"):
        surface_attributes(v, g, np.zeros(g.shape), ("granite",), vox.sdf)
    with pytest.raises(WeatheringError, match="colours"):
        mineral_colours(np.array([0, 1, 2]), [(1, 0, 0), (0, 1, 0)])
    with pytest.raises(WeatheringError, match="colours"):
        mineral_colours(np.array([0]), [(1, 0)])


@pytest.mark.parametrize("sigma", [0.4, 1.0, 2.3])
@pytest.mark.parametrize("mode", ["constant", "nearest"])
@pytest.mark.parametrize("n0", [3, 17, 64])
def test_blur_on_threads_is_one_gaussian_filter(sigma, mode, n0, monkeypatch):
    """The meshing blurs in slabs on every core; the voxels must be exactly one scipy call's."""
    from scipy import ndimage

    import core.volume.meshing as meshing

    monkeypatch.setattr(meshing, "THREADS", 3)  # more slabs than this machine may have cores
    v = np.random.default_rng(n0).random((n0, 11, 9)).astype(np.float32)
    expected = ndimage.gaussian_filter(v, sigma, mode=mode, truncate=3.0)
    np.testing.assert_array_equal(meshing._blur(v.copy(), sigma, mode), expected)


def test_a_solid_whose_voxels_all_lie_on_its_surface_is_refused_not_a_scikit_image_error():
    # A slab from a plane of voxel centres up 0.6 voxel: the voxels it holds are on its surface.
    h = 1 / 32
    box = trimesh.creation.box((1.0, 1.0, 0.6 * h))
    box.apply_translation((0.5, 0.5, 0.3 * h))
    vox = voxelise(box.vertices, box.faces, voxel_size=h)
    assert vox.occupancy.any()
    with pytest.raises(WeatheringError, match="nothing is left to mesh: .*raise the resolution"):
        mesh_volume(vox.occupancy, vox.grid, original_sdf=vox.sdf)


@pytest.mark.parametrize("sigma", [0.4, 1.0, 2.3, 4.0])
@pytest.mark.parametrize("row", [5, 4096])
def test_sparse_blur_is_one_gaussian_filter(sigma, row, monkeypatch):
    """The meshing blurs only the runs of voxels within reach of a change; those voxels must be exactly one
    scipy call's, and every other voxel zero (lines shorter than the reach, changes at the array's ends,
    packed rows shorter than the reach included)."""
    from scipy import ndimage

    import core.volume.meshing as meshing

    monkeypatch.setattr(meshing, "_PACKED_ROW", row)
    monkeypatch.setattr(meshing, "_SPARSE_LIMIT", 1000)
    rng = np.random.default_rng(int(sigma * 10) + row)
    for shape, density in [((14, 15, 22), 0.01), ((3, 17, 9), 0.3), ((20, 1, 7), 0.05), ((9, 8, 30), 0.002)]:
        changed = rng.random(shape) < density
        changed[0, 0, 0] = changed[-1, -1, -1] = True
        volume = np.where(rng.random(shape) < 0.3, -1, 1).astype(np.float32) * changed
        expected = ndimage.gaussian_filter(volume, sigma, mode="constant", truncate=3.0)
        index, value = meshing._blur_sparse(np.flatnonzero(changed), volume[changed], shape, sigma)
        assert np.all(np.diff(index) > 0)
        got = np.zeros(shape, np.float32)
        got.reshape(-1)[index] = value
        np.testing.assert_array_equal(got, expected)


@pytest.mark.parametrize("added", [False, True])
def test_the_dense_blur_of_a_large_change_gives_the_same_field(weathered_slab, added, monkeypatch):
    """A change too large for the sparse blur takes the dense one; both must give the same field."""
    import core.volume.meshing as meshing

    s = weathered_slab
    vol = s.volume.copy()
    if added:  # a caller's volume may also grow past the original
        vol[tuple(n // 2 for n in vol.shape)] = True
        vol[:, :, -3] = True
    sparse = meshing._blended_field(vol, s.vox.sdf, 1.3)
    monkeypatch.setattr(meshing, "_SPARSE_LIMIT", 0)
    changed = vol != (s.vox.sdf < 0)
    assert changed.sum() > 1024  # past the sparse blur's floor, so it refuses
    assert meshing._blur_sparse(np.flatnonzero(changed), np.ones(changed.sum(), np.float32), vol.shape, 1.3) is None
    dense = meshing._blended_field(vol, s.vox.sdf, 1.3)
    np.testing.assert_array_equal(sparse, dense)


def test_the_meshers_threaded_whole_box_passes_are_numpys():
    """mesh_volume's whole-box passes in slabs on every thread give what numpy's one call gives: the changed
    voxels' flat indices (on a box's non-contiguous view, as the mesher passes them), where the distance is
    below zero, and the box of vol | was as the union of their boxes (either empty too)."""
    from core.volume import meshing
    from core.volume.morphology import bounding_box

    rng = np.random.default_rng(4)
    big = rng.random((43, 38, 41)) < 0.3
    other = rng.random(big.shape) < 0.3
    box = (slice(2, 40), slice(5, 37), slice(0, 39))
    vol, was = big[box], other[box]
    assert not vol.flags.c_contiguous
    assert np.array_equal(meshing._changed(vol, was), np.flatnonzero(vol != was))
    assert np.array_equal(meshing._changed(vol[:1], vol[:1]), np.zeros(0, np.int64))
    field = rng.normal(size=big.shape).astype(np.float32)
    field[::3] = 0.0
    field[1::7] = -0.0
    assert np.array_equal(meshing._below_zero(field), field < 0)
    for margin in (0, 3):
        for a, b in ((big, other), (np.zeros_like(big), other), (big, np.zeros_like(big))):
            a, b = a.copy(), b.copy()
            a[:10], b[20:], b[:, :7] = False, False, False
            for x, y in ((a, b), (b, a)):
                assert meshing._union_box(bounding_box(x, margin), bounding_box(y, margin)) == bounding_box(x | y, margin)
    empty = np.zeros_like(big)
    assert meshing._union_box(bounding_box(empty), bounding_box(empty)) is None


def test_the_depths_quick_check_of_a_narrow_distance_is_sure():
    """The depth attribute skips its exact check of a narrow distance where the voxel at each point's floor
    is far enough inside the limit: then no voxel any of its reads touches (up to 2 voxels along each axis) was
    clipped, checked against every such voxel; and it does skip somewhere (not a check that is never true)."""
    from core.volume import meshing
    from core.volume.morphology import squared_distance_to_background

    rng = np.random.default_rng(8)
    a = np.zeros((40, 36, 38), bool)
    a[3:37, 4:33, 2:35] = True
    exact = squared_distance_to_background(a)
    said = []
    for limit in (4, 20, 40, 60, 90, 130):
        for trial in range(30):
            centre = rng.uniform(4, np.array(a.shape) - 5)
            local = centre + rng.uniform(-1.5, 1.5, (50, 3))
            sure = meshing._all_within(np.minimum(exact, limit + 1).astype(np.float32), local, limit)
            said.append(sure)
            if sure:
                base = np.floor(local).astype(int)
                for offset in np.ndindex(4, 4, 4):
                    at = np.clip(base + np.array(offset) - 1, 0, np.array(a.shape) - 1)
                    assert (exact[at[:, 0], at[:, 1], at[:, 2]] <= limit).all(), (limit, offset)
    assert any(said) and not all(said)


def lattice_order(v, f, grid):
    """Vertices, normals' order and faces in a form two meshes of one surface share: vertices sorted by the
    lattice edge they lie on, each face as its sorted vertices' ranks from its smallest, winding kept."""
    from core.volume.meshing import lattice_edge_keys

    keys = lattice_edge_keys(grid.voxel_index(v), grid.shape)
    order = np.argsort(keys)
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    faces = rank[f]
    faces = np.take_along_axis(faces, (np.argmin(faces, axis=1)[:, None] + np.arange(3)) % 3, axis=1)
    return keys[order], order, faces[np.lexsort(faces.T[::-1])]


@pytest.mark.parametrize("smoothing", [0.0, 1.0, 2.0])
def test_a_big_volume_meshed_in_chunks_is_the_whole_boxs_surface(weathered_slab, smoothing, monkeypatch):
    # From CHUNKED_FROM voxels the cells are marched in chunks, only those the surface may cross, and welded on
    # the lattice edges: the same vertices (up to float32 rounding of a corner index plus its fraction), the
    # same faces and normals as one march over the box. Chunks of 16 here, so most seams cross the surface.
    import core.volume.meshing as meshing

    s = weathered_slab
    g = s.vox.grid
    h = g.voxel_size
    # a crumb the weathering left loose, its own small piece of surface inside one chunk
    vol = s.volume.copy()
    vol[40:43, 40:43, 5:8] = False
    vol[41, 41, 6] = True
    whole = mesh_volume(vol, g, original_sdf=s.vox.sdf, smoothing=smoothing, normals=True)
    calls = []
    cells = meshing.mesh_cells
    monkeypatch.setattr(meshing, "mesh_cells", lambda *a, **k: calls.append(1) or cells(*a, **k))
    monkeypatch.setattr(meshing, "CHUNKED_FROM", 0)
    monkeypatch.setattr(meshing, "CHUNK", 16)
    chunked = mesh_volume(vol, g, original_sdf=s.vox.sdf, smoothing=smoothing, normals=True)
    chunks = int(np.prod(-(-(np.array(g.shape) - 1) // 16)))
    assert 0 < len(calls) < chunks  # the chunks the surface cannot cross are skipped
    kw, ow, fw = lattice_order(whole[0], whole[1], g)
    kc, oc, fc = lattice_order(chunked[0], chunked[1], g)
    np.testing.assert_array_equal(kc, kw)
    np.testing.assert_allclose(chunked[0][oc], whole[0][ow], rtol=0, atol=1e-4 * h)
    np.testing.assert_array_equal(fc, fw)
    np.testing.assert_allclose(chunked[2][oc], whole[2][ow], rtol=0, atol=1e-5)
    # closed and outward, with the whole box's pieces: the slab, the hollow the crumb was freed in, and the crumb
    # unless the blur took it
    assert_closed_and_outward(chunked[0], chunked[1], genus=(2 - as_trimesh(*whole[:2]).euler_number) // 2)
    # without normals, and given the original's inside (the occupancy), the same two arrays
    for inside in (None, s.vox.occupancy):
        v, f = mesh_volume(vol, g, original_sdf=s.vox.sdf, smoothing=smoothing, original_inside=inside)
        np.testing.assert_array_equal(v, chunked[0])
        np.testing.assert_array_equal(f, chunked[1])
    monkeypatch.setattr(meshing, "CHUNKED_FROM", 1 << 62)
    v, f = mesh_volume(vol, g, original_sdf=s.vox.sdf, smoothing=smoothing, original_inside=s.vox.occupancy)
    np.testing.assert_array_equal(v, whole[0])
    np.testing.assert_array_equal(f, whole[1])


def chunks_of_16(monkeypatch):
    """core.volume.meshing, meshing every volume in chunks of 16 cells (most seams then cross the surface)."""
    import core.volume.meshing as meshing

    monkeypatch.setattr(meshing, "CHUNKED_FROM", 0)
    monkeypatch.setattr(meshing, "CHUNK", 16)
    return meshing


def with_a_crumb(volume):
    """A copy of the weathered slab's volume with a crumb left loose in a hollow, inside one chunk."""
    vol = volume.copy()
    vol[40:43, 40:43, 5:8] = False
    vol[41, 41, 6] = True
    return vol


@pytest.mark.parametrize("smoothing", [0.0, 1.0])
def test_a_chunked_mesh_meshed_again_after_a_change_is_the_fresh_one(weathered_slab, smoothing, monkeypatch):
    # A chunk's piece depends on its region's voxels alone: meshing a changed volume again keeps the pieces
    # the change cannot reach and gives, bit for bit, the mesh of the changed volume meshed afresh. Changes:
    # a crumb removed (what dropping a fragment does), a corner of the slab cut, a cut just below a seam, and
    # none.
    meshing = chunks_of_16(monkeypatch)
    s = weathered_slab
    g = s.vox.grid
    vol = with_a_crumb(s.volume)
    before = meshing.mesh_chunks(vol, g, original_sdf=s.vox.sdf, smoothing=smoothing)
    assert before is not None
    crumb = vol.copy()
    crumb[41, 41, 6] = False
    cut = vol.copy()
    cut[:12, :12, :] = False
    # just below a seam: the next chunk's cells start at 16, and their blur and normals read these voxels
    seam = vol.copy()
    seam[14:16, 16:32, :] = False
    for changed in (crumb, cut, seam, vol.copy()):
        calls = []
        cells = meshing.mesh_cells
        monkeypatch.setattr(meshing, "mesh_cells", lambda *a, **k: calls.append(1) or cells(*a, **k))
        again = before.again(changed)
        monkeypatch.setattr(meshing, "mesh_cells", cells)
        fresh = meshing.mesh_chunks(changed, g, original_sdf=s.vox.sdf, smoothing=smoothing)
        assert len(calls) < len(fresh.pieces)  # only the chunks within reach of the change
        assert (len(calls) == 0) == np.array_equal(changed, vol)
        for a, b in zip(again.mesh(), fresh.mesh()):
            np.testing.assert_array_equal(a, b)
        for a, b in zip(again.mesh(), mesh_volume(changed, g, original_sdf=s.vox.sdf, smoothing=smoothing,
                                                   normals=True)):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("falls", [True, False])
def test_fragments_dropped_beside_the_mesh_give_the_dropped_stones_mesh(weathered_slab, falls, monkeypatch):
    # the dense job finds its fragments while it meshes the weathered stone, then meshes again where pieces
    # fell: the same stone and, bit for bit, the same mesh as dropping first and meshing after
    from core.job.dense import drop_and_mesh
    from core.settings import WeatherSettings
    from core.weathering.opening import drop_fragments

    chunks_of_16(monkeypatch)
    s = weathered_slab
    g = s.vox.grid
    # a loose crumb in a hollow: 1 voxel of the slab's thousands
    vol = with_a_crumb(s.volume) if falls else s.volume.copy()
    settings = WeatherSettings(drop_fragments=0.01)
    kept, mesh = drop_and_mesh(vol, s.vox.occupancy, g, s.vox.sdf, settings)
    want = drop_fragments(vol, s.vox.occupancy, 0.01)
    np.testing.assert_array_equal(kept, want)
    assert np.array_equal(kept, vol) != falls
    for a, b in zip(mesh, mesh_volume(want, g, original_sdf=s.vox.sdf, original_inside=s.vox.occupancy,
                                      smoothing=float(settings.smoothing), normals=True)):
        np.testing.assert_array_equal(a, b)
    # a stone whose every piece falls (two crumbs; a single piece never does) gets no mesh: the job tells the
    # stone it wore away
    crumbs = np.zeros_like(vol)
    crumbs[41, 41, 6] = crumbs[20, 20, 6] = True
    assert drop_and_mesh(crumbs, s.vox.occupancy, g, s.vox.sdf, settings)[1] is None


def test_a_volume_at_the_grids_border_is_meshed_whole_and_closed(monkeypatch):
    # the whole box's march pads a border the stone reaches; chunks would leave it open, so they are not used
    import core.volume.meshing as meshing

    grid = Grid((0.0, 0.0, 0.0), 0.1, (40, 36, 30))
    vol = np.zeros(grid.shape, bool)
    vol[:20, 5:30, 3:25] = True
    sdf = np.where(vol, -1.0, 1.0).astype(np.float32)
    expected = mesh_volume(vol, grid, original_sdf=sdf, smoothing=1.0)
    monkeypatch.setattr(meshing, "CHUNKED_FROM", 0)
    monkeypatch.setattr(meshing, "CHUNK", 16)
    v, f = mesh_volume(vol, grid, original_sdf=sdf, smoothing=1.0)
    np.testing.assert_array_equal(v, expected[0])
    np.testing.assert_array_equal(f, expected[1])
    assert_closed_and_outward(v, f)


def test_threads_started_from_a_thread_of_map_threads_run_in_it():
    # a pool per small inner call costs more than its work: inner calls run inline, in order, same results
    import threading

    from core.parallel import THREADS, map_threads

    seen = []

    def inner(k):
        seen.append(threading.get_ident())
        return k * k

    def outer(k):
        mine = threading.get_ident()
        out = map_threads(inner, range(k, k + 5))
        assert all(ident == mine for ident in seen[-5:]) or THREADS == 1
        return out

    assert map_threads(outer, range(4)) == [[j * j for j in range(k, k + 5)] for k in range(4)]
    assert map_threads(inner, range(3)) == [0, 1, 4]
