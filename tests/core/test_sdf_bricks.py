"""The voxeliser's sub-voxel distance on bricks (core.volume.sdf_bricks) reads as the whole grid's, bit for bit:
its values, its boxes, its minimum and its linear interpolation; and a job that keeps it on bricks gives the
results recorded for the whole grid's."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy import ndimage

from core.volume import sdf_bricks
from core.volume import voxelise as vx
from core.volume.bricks import BRICK
from core.volume.sdf_bricks import BrickSdf, sdf_at
from core.volume.voxelise import SDF_BAND
from tests.core.test_result_hashes import result_hashes
from tests.core.test_voxelise import messy_sphere, plain_signed_distance, soup


def meshes():
    s = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    shell = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    shell.apply_scale([0.3, 1.0, 1.0])
    shell.apply_transform(trimesh.transformations.rotation_matrix(0.2, [0, 1, 1]))
    return {
        "sphere": (s.vertices, s.faces),
        "messy": messy_sphere(),
        "soup": soup(),
        "overlap": (np.vstack([s.vertices, s.vertices * 0.5 + 0.4]), np.vstack([s.faces, s.faces + len(s.vertices)])),
        "shell": (shell.vertices, shell.faces),
    }


def bits(a):
    return np.asarray(a, np.float32).view(np.uint32)


@pytest.fixture(scope="module")
def sphere_bricks():
    v, f = meshes()["sphere"]
    # 0.037: a grid of 58 or so across, not a whole number of bricks along any axis
    p, grid = vx.index_triangles(v, f, voxel_size=0.037)
    assert all(n % BRICK for n in grid.shape)
    hits, occupancy = vx._rays(p, grid.shape)
    return vx._signed_distance(occupancy, hits), vx._signed_distance(occupancy, hits, bricks=True)


@pytest.mark.parametrize("threads", [True, False])
@pytest.mark.parametrize("mesh", ["sphere", "messy", "soup", "overlap", "shell"])
def test_the_distance_on_bricks_is_the_plain_scatters_bit_for_bit(mesh, threads):
    v, f = meshes()[mesh]
    p, grid = vx.index_triangles(v, f, voxel_size=0.045 if mesh != "shell" else 2 / 230)
    hits, occupancy = vx._rays(p, grid.shape)
    sdf = vx._signed_distance(occupancy, hits, threads, bricks=True)
    assert isinstance(sdf, BrickSdf) and sdf.shape == grid.shape
    np.testing.assert_array_equal(bits(np.asarray(sdf)), bits(plain_signed_distance(occupancy, hits)))
    # every brick no crossing reaches reads one of the two constant rows, and there are such bricks
    far = sdf.table >= len(sdf.store) - 2
    assert far.any() and (~far).any()
    assert np.all(sdf.store[-2] == np.float32(SDF_BAND)) and np.all(sdf.store[-1] == -np.float32(SDF_BAND))


def test_a_box_of_the_grid_keeps_its_distance_on_bricks_too():
    v, f = meshes()["messy"]
    p, grid = vx.index_triangles(v, f, voxel_size=0.045)
    rng = np.random.default_rng(3)
    for _ in range(3):
        lo = rng.integers(0, np.array(grid.shape) - 9)
        hi = lo + rng.integers(9, np.array(grid.shape) - lo + 1)
        _, signed_distance = vx.solid_box(p[vx.triangles_near(p, lo, hi)], grid.shape, lo, hi)
        np.testing.assert_array_equal(bits(np.asarray(signed_distance(bricks=True))), bits(signed_distance()))


def test_the_bricks_hold_far_less_than_the_grid_at_a_real_size():
    # the point of them: a sphere 200 across stores a third of its grid's float32 (the surface's bricks and
    # their neighbours), the 1024 stone of the benchmarks a fourteenth
    v, f = meshes()["sphere"]
    occupancy, grid, signed_distance = vx.solid(v, f, resolution=200)
    sdf = signed_distance(bricks=True)
    assert sdf.nbytes < 0.4 * occupancy.size * 4
    np.testing.assert_array_equal(bits(np.asarray(sdf)), bits(signed_distance()))


def test_boxes_and_minima_read_as_the_grids(sphere_bricks):
    dense, sdf = sphere_bricks
    rng = np.random.default_rng(0)
    n = np.array(dense.shape)
    boxes = [(slice(None),), (slice(-9, None), slice(3, -2)), (slice(0, 1), slice(5, 6), slice(7, 8)),
             (slice(-100, 1000), slice(None), slice(2, None))]
    for _ in range(30):
        lo = rng.integers(0, n - 1)
        hi = lo + rng.integers(1, n - lo + 1)
        boxes.append(tuple(slice(int(a), int(b)) for a, b in zip(lo, hi)))
    for box in boxes:
        np.testing.assert_array_equal(bits(sdf[box]), bits(dense[box]))
        assert bits(sdf.min(box)) == bits(dense[box].min())
    assert sdf[5:5, :, :].shape == dense[5:5, :, :].shape
    assert sdf.min() == dense.min()
    with pytest.raises(ValueError):
        sdf.min((slice(5, 5),))
    with pytest.raises(TypeError):
        sdf[::2]


@pytest.mark.parametrize("run", [None, 999])
def test_interpolation_is_scipys_on_the_grid_bit_for_bit(sphere_bricks, run, monkeypatch):
    # run: the points split into runs of that many, on every thread, as a big surface's are
    if run is not None:
        monkeypatch.setattr(sdf_bricks, "INTERPOLATE_RUN", run)
    dense, sdf = sphere_bricks
    rng = np.random.default_rng(1)
    n = np.array(dense.shape)
    points = [rng.uniform(-2.5, n + 1.5, (20000, 3)),  # inside, past every face and edge of the grid
              np.rint(rng.uniform(-1, n, (3000, 3))),  # on voxel centres
              rng.uniform(0, 1, (2000, 3)) * (n - 1) // 8 * 8 + rng.integers(0, 2, (2000, 3)) * 7.5,  # brick edges
              np.array([[0, 0, 0], n - 1, n - 1.0 + 1e-9, [-1e-12, 0, 3]], dtype=np.float64)]
    for p in points:
        expected = ndimage.map_coordinates(dense, p.T, order=1, mode="nearest")
        got = sdf_at(sdf, p)
        assert got.dtype == expected.dtype
        np.testing.assert_array_equal(bits(got), bits(expected))
        np.testing.assert_array_equal(bits(sdf_at(dense, p)), bits(expected))
    assert sdf.interpolate(np.zeros((0, 3))).shape == (0,)


def test_every_fixed_job_gives_the_recorded_result_with_the_distance_on_bricks(monkeypatch):
    # The fixed jobs are small, so they keep the grid's distance; from 0 voxels on every dense job keeps it on
    # bricks, and meshes and reads its depths from them: the recorded hashes hold.
    import json

    from core.volume.sdf_bricks import BrickSdf as Bricks

    recorded = json.loads(result_hashes.HASHES.read_text())
    env = result_hashes.environment()
    if env not in recorded:
        pytest.skip(f"no hashes recorded for {env}")
    made = []
    monkeypatch.setattr(sdf_bricks, "ON_BRICKS_FROM", 0)
    monkeypatch.setattr(Bricks, "__init__", lambda self, *a, _init=Bricks.__init__: made.append(1) or _init(self, *a))
    now = result_hashes.compute()
    assert made  # the jobs did keep it on bricks
    changed = sorted(name for name in now if now[name] != recorded[env][name])
    assert not changed, f"with the distance on bricks these jobs changed: {changed}"


@pytest.mark.parametrize("smoothing", [0.0, 1.5])
def test_meshes_and_depths_from_the_bricks_are_the_grids(smoothing, monkeypatch):
    # The chunked mesher reads the original's distance by chunk boxes, the depth by points and by the boxes
    # of its groups: from bricks, the same arrays bit for bit, with the occupancy given or read from them.
    import core.volume.meshing as meshing
    from core.volume.morphology import squared_distance_to_background
    from core.weathering.minerals import Mineral

    v, f = meshes()["sphere"]
    occupancy, grid, signed_distance = vx.solid(v, f, resolution=70)
    dense, sdf = signed_distance(), signed_distance(bricks=True)
    # hollows a few voxels deep and a ball freed inside one
    c = np.indices(grid.shape).transpose(1, 2, 3, 0)
    vol = occupancy.copy()
    for centre, radius in (((35, 35, 62), 9.0), ((12, 30, 30), 6.0), ((52, 50, 20), 7.5)):
        vol &= np.linalg.norm(c - centre, axis=-1) >= radius
    vol |= occupancy & (np.linalg.norm(c - (35, 35, 62), axis=-1) < 2.5)
    monkeypatch.setattr(meshing, "CHUNKED_FROM", 0)
    monkeypatch.setattr(meshing, "CHUNK", 16)
    material = np.linspace(0, 1, vol.size, dtype=np.float32).reshape(vol.shape)
    minerals = [Mineral("a", 0.0, 0.5, 1, 0), Mineral("b", 0.5, 1.0, 2, 0)]
    distance = squared_distance_to_background(occupancy)
    for inside in (None, occupancy):
        expected = mesh_volume_(meshing, vol, grid, dense, smoothing, inside)
        got = mesh_volume_(meshing, vol, grid, sdf, smoothing, inside)
        for a, b in zip(got, expected):
            np.testing.assert_array_equal(a, b)
    verts, _, normals = expected
    for d in (None, distance):
        want = meshing.surface_attributes(verts, grid, material, minerals, dense, normals=normals, distance=d)
        have = meshing.surface_attributes(verts, grid, material, minerals, sdf, normals=normals, distance=d)
        assert want[1].max() > 3 * grid.voxel_size  # depths past the stored band were read
        for a, b in zip(have, want):
            np.testing.assert_array_equal(a, b)


def mesh_volume_(meshing, vol, grid, sdf, smoothing, inside):
    return meshing.mesh_volume(vol, grid, original_sdf=sdf, smoothing=smoothing, normals=True, original_inside=inside)


@pytest.mark.parametrize("thickness, settings", [
    (0.05, dict(resolution=32, radius=3)),  # under a voxel's worth of depth: the resolution is the limit
    (0.2, dict(resolution=32, radius=9)),
    (0.2, dict(resolution=32, mode="spheroidal", steps=60, bubble_radius=4)),
])
def test_a_stone_worn_away_is_told_the_same_from_the_bricks(thickness, settings, monkeypatch):
    # The message reads the original's deepest value (BrickSdf.min): the same words either way.
    from core.errors import WeatheringError
    from core.job.run import weather_mesh
    from core.settings import WeatherSettings

    m = trimesh.creation.box(extents=(1.0, 1.0, thickness))
    messages = []
    for start in (1 << 62, 0):
        monkeypatch.setattr(sdf_bricks, "ON_BRICKS_FROM", start)
        with pytest.raises(WeatheringError, match="removed the whole object") as caught:
            weather_mesh(np.asarray(m.vertices), np.asarray(m.faces), WeatherSettings(**settings))
        messages.append(str(caught.value))
    assert messages[0] == messages[1]
