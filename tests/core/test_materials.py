"""Material volumes (core.material) against independent references."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial import cKDTree

from core.material import field, procedural
from core.material.field import MaterialField
from core.material.image_stack import image_stack
from core.material.procedural import MORTAR_MAX, bricks, fbm, grain_features, grains, strata
from core.errors import WeatheringError
from core.volume.grid import Grid
from core.settings import MaterialSource

SOURCES = {
    "grains": MaterialSource(kind="grains", scale=0.3),
    "strata": MaterialSource(kind="strata", scale=0.25, normal=(0.3, -0.2, 1.0), jitter=0.4),
    "bricks": MaterialSource(kind="bricks", brick_size=(0.8, 0.8, 0.6), mortar=0.1, bond_offset=0.5),
    "noise": MaterialSource(kind="noise", scale=0.5, octaves=4),
}


def material_volume(grid, source, *, seed=0, image_box=None, **volume_options):
    return MaterialField(grid, source, seed=seed, image_box=image_box).volume(**volume_options)


def material_at(grid, source, index, *, seed=0, image_box=None):
    return MaterialField(grid, source, seed=seed, image_box=image_box).at(index)


def lattice_points(grid: Grid) -> np.ndarray:
    """Voxel centres as (global lattice index) * voxel size, the convention material_volume documents."""
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in grid.shape], indexing="ij"), axis=-1)
    return (grid.lattice_origin + idx).astype(np.float64) * grid.voxel_size


def random_points(n, seed=0, lo=-3.0, hi=3.0):
    return np.random.default_rng(seed).uniform(lo, hi, size=(n, 3))


POINT_FUNCS = {
    "grains": lambda p, seed: grains(p, 0.3, seed=seed),
    "strata": lambda p, seed: strata(p, 0.25, normal=(0.3, -0.2, 1.0), jitter=0.4, seed=seed),
    "bricks": lambda p, seed: bricks(p, (0.8, 0.8, 0.6), 0.1, seed=seed),
    "fbm": lambda p, seed: fbm(p, 0.5, octaves=4, seed=seed),
}


# ------------------------------------------------------------------------------------- general contracts

@pytest.mark.parametrize("name", sorted(POINT_FUNCS))
def test_point_functions_deterministic_and_seeded(name):
    f = POINT_FUNCS[name]
    p = random_points(5000, seed=1)
    a, b, c = f(p, 7), f(p.copy(), 7), f(p, 8)
    assert a.dtype == np.float32 and a.shape == (5000,)
    np.testing.assert_array_equal(a, b)
    assert np.mean(a != c) > 0.5


@pytest.mark.parametrize("name", sorted(POINT_FUNCS))
def test_point_functions_order_and_shape_independent(name):
    f = POINT_FUNCS[name]
    p = random_points(3000, seed=2)
    perm = np.random.default_rng(3).permutation(3000)
    np.testing.assert_array_equal(f(p, 1)[perm], f(p[perm], 1))
    np.testing.assert_array_equal(f(p, 1).reshape(30, 100), f(p.reshape(30, 100, 3), 1))


@pytest.mark.parametrize("name", sorted(POINT_FUNCS))
def test_value_range(name):
    v = POINT_FUNCS[name](random_points(50_000, seed=4, lo=-6, hi=6), 5)
    assert v.dtype == np.float32
    assert v.min() >= 0.0 and v.max() < 1.0


@pytest.mark.parametrize("kind", sorted(SOURCES))
def test_material_volume_range_and_dtype(kind):
    grid = Grid((-1.0, -0.5, 0.0), 0.05, (24, 20, 22))
    v = material_volume(grid, SOURCES[kind], seed=3)
    assert v.shape == grid.shape and v.dtype == np.float32
    assert v.min() >= 0.0 and v.max() < 1.0
    assert len(np.unique(v)) > 5


@pytest.mark.parametrize("kind", sorted(SOURCES))
def test_world_coherence_overlapping_subgrids(kind):
    h = 0.05
    full = Grid((-1.0, -0.5, 0.25), h, (30, 26, 28))
    vol = material_volume(full, SOURCES[kind], seed=11)
    a = full.crop((0, 0, 0), (20, 18, 28))
    b = full.crop((10, 5, 3), (30, 26, 28))
    va = material_volume(a, SOURCES[kind], seed=11)
    vb = material_volume(b, SOURCES[kind], seed=11)
    np.testing.assert_array_equal(va, vol[0:20, 0:18, 0:28])
    np.testing.assert_array_equal(vb, vol[10:30, 5:26, 3:28])
    # Their overlap agrees exactly.
    np.testing.assert_array_equal(va[10:20, 5:18, 3:28], vb[0:10, 0:13, 0:25])


@pytest.mark.parametrize("kind", sorted(SOURCES))
def test_world_coherence_shifted_origin(kind):
    h = 0.04
    base = Grid((-0.4, 0.2, -0.8), h, (25, 21, 23))
    shifted = Grid((-0.4 + 3 * h, 0.2 - 2 * h, -0.8 + 5 * h), h, (25, 21, 23))
    v0 = material_volume(base, SOURCES[kind], seed=2)
    v1 = material_volume(shifted, SOURCES[kind], seed=2)
    # voxel (i, j, k) of the shifted grid is voxel (i + 3, j - 2, k + 5) of the base grid
    np.testing.assert_array_equal(v1[0:22, 2:21, 0:18], v0[3:25, 0:19, 5:23])


@pytest.mark.parametrize("kind", sorted(SOURCES))
def test_chunking_and_mask_do_not_change_values(kind):
    grid = Grid((0.0, 0.0, 0.0), 0.05, (17, 13, 11))
    v = material_volume(grid, SOURCES[kind], seed=5)
    np.testing.assert_array_equal(v, material_volume(grid, SOURCES[kind], seed=5, chunk_voxels=1))
    np.testing.assert_array_equal(v, material_volume(grid, SOURCES[kind], seed=5, chunk_voxels=300))
    mask = np.zeros(grid.shape, bool)
    mask[3:9, 2:10, 1:7] = True
    vm = material_volume(grid, SOURCES[kind], seed=5, mask=mask, chunk_voxels=200)
    np.testing.assert_array_equal(vm[mask], v[mask])
    assert np.all(vm[~mask] == 0)


def _stack_source(**options):
    imgs = np.random.default_rng(8).random((6, 9, 7)).astype(np.float32)
    return MaterialSource(kind="image_stack", images=list(imgs), **options)


STACKS = {
    "image_stack": dict(permute=True),
    "image_stack nearest": dict(),
    "image_stack interpolated": dict(interpolate=True),
    "image_stack interpolated permuted": dict(interpolate=True, permute=True),
}


@pytest.mark.parametrize("kind", sorted(SOURCES) + sorted(STACKS))
def test_thin_masks_and_material_at_give_the_dense_values(kind):
    """A shell mask (what the weathering reads) takes the voxel-by-voxel path; material_at serves the
    surface attributes. Both must give exactly the dense volume's values, or minerals would shift."""
    source = _stack_source(**STACKS[kind]) if kind in STACKS else SOURCES[kind]
    grid = Grid((-0.4, 0.1, 0.0), 0.04, (30, 26, 28))
    box = ((-0.3, 0.2, 0.1), (0.7, 0.9, 1.0))
    dense = material_volume(grid, source, seed=6, image_box=box)
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in grid.shape], indexing="ij"), axis=-1)
    r = np.linalg.norm(idx - np.array(grid.shape) / 2.0, axis=-1)
    shell = (r > 10) & (r <= 11)
    assert field._POINT_COST * shell.sum() < shell[:, 2:-2, 2:-2].size  # the point path is the one taken
    thin = material_volume(grid, source, seed=6, mask=shell, image_box=box)
    np.testing.assert_array_equal(thin[shell], dense[shell])
    assert np.all(thin[~shell] == 0)
    picked = np.argwhere(shell)[::7]
    np.testing.assert_array_equal(material_at(grid, source, picked, seed=6, image_box=box),
                                  dense[tuple(picked.T)])


def test_material_at_refuses_what_is_not_voxel_indices():
    grid = Grid((0, 0, 0), 0.1, (4, 4, 4))
    with pytest.raises(WeatheringError, match="integer"):
        material_at(grid, MaterialSource(), np.zeros((3, 3)))
    with pytest.raises(WeatheringError, match=r"\(N, 3\)"):
        material_at(grid, MaterialSource(), np.zeros((3, 2), int))


@pytest.mark.parametrize("kind", ["grains", "bricks"])
def test_material_volume_matches_point_function_exactly(kind):
    grid = Grid((-0.6, 0.3, 1.2), 0.03, (21, 19, 23))
    vol = material_volume(grid, SOURCES[kind], seed=9)
    pts = lattice_points(grid)
    ref = POINT_FUNCS[kind](pts, 9)
    np.testing.assert_array_equal(vol, ref)


def test_material_volume_strata_matches_point_function():
    grid = Grid((-0.6, 0.3, 1.2), 0.03, (21, 19, 23))
    pts = lattice_points(grid)
    src0 = MaterialSource(kind="strata", scale=0.25, normal=(0.3, -0.2, 1.0), jitter=0.0)
    np.testing.assert_array_equal(material_volume(grid, src0, seed=4),
                                  strata(pts, 0.25, normal=(0.3, -0.2, 1.0), jitter=0.0, seed=4))
    # With jitter the volume uses a separable evaluation of the same value noise: equal up to rounding,
    # which can only matter for a voxel lying within ~1e-12 of a layer boundary.
    vol = material_volume(grid, SOURCES["strata"], seed=4)
    ref = POINT_FUNCS["strata"](pts, 4)
    assert np.mean(vol == ref) > 0.9999


def test_material_volume_noise_matches_fbm_of_core_value_noise():
    grid = Grid((-0.6, 0.3, 1.2), 0.03, (21, 19, 23))
    vol = material_volume(grid, SOURCES["noise"], seed=4)
    ref = POINT_FUNCS["fbm"](lattice_points(grid), 4)
    np.testing.assert_allclose(vol, ref, rtol=0, atol=1e-6)


def test_material_volume_accepts_any_object_with_the_fields():
    grid = Grid((0.0, 0.0, 0.0), 0.05, (8, 8, 8))
    duck = SimpleNamespace(kind="grains", scale=0.3)
    np.testing.assert_array_equal(material_volume(grid, duck, seed=1),
                                  material_volume(grid, SOURCES["grains"], seed=1))


# ------------------------------------------------------------------------------------------------ grains

def brute_force_grains(points, grain_size, seed, reach=4):
    """Nearest feature point by exhaustive search over every cell within `reach` of the points' cells."""
    cells = np.floor(points / grain_size).astype(np.int64)
    lo, hi = cells.min(0) - reach, cells.max(0) + reach
    all_cells = np.stack(np.meshgrid(*[np.arange(l, h + 1) for l, h in zip(lo, hi)], indexing="ij"),
                         axis=-1).reshape(-1, 3)
    pos, val = grain_features(all_cells, grain_size, seed=seed)
    d, idx = cKDTree(pos).query(points, k=2)
    return val[idx[:, 0]], d, all_cells[idx[:, 0]] - cells


def test_grain_features_are_one_jittered_point_per_cell():
    cells = np.stack(np.meshgrid(np.arange(-5, 5), np.arange(-5, 5), np.arange(-5, 5), indexing="ij"), -1)
    pos, val = grain_features(cells, 0.7, seed=3)
    assert np.all(np.floor(pos / 0.7).astype(int) == cells)  # each point lies in its own cell
    assert val.dtype == np.float32 and val.min() >= 0 and val.max() < 1
    assert len(np.unique(val)) == val.size


@pytest.mark.parametrize("seed", [0, 1, 12345])
def test_grains_equal_brute_force_nearest_feature_on_small_grid(seed):
    grid = Grid((-0.35, 0.1, 0.5), 0.05, (24, 22, 20))
    g = 0.17
    vol = material_volume(grid, MaterialSource(kind="grains", scale=g), seed=seed)
    pts = lattice_points(grid).reshape(-1, 3)
    ref, d, _ = brute_force_grains(pts, g, seed)
    # Exclude only genuine near-ties (float32 distances in the implementation).
    clear = (d[:, 1] - d[:, 0]) > 1e-5 * g
    assert clear.mean() > 0.99
    np.testing.assert_array_equal(vol.reshape(-1)[clear], ref[clear])


@pytest.mark.slow
def test_grains_exact_where_nearest_feature_is_beyond_the_27_cells():
    # Points just inside a cell corner are the likeliest (about 1 in 10^5) to have their nearest feature
    # two cells away, outside the 3x3x3 block; the exact completion must find it.
    g = 1.0
    rng = np.random.default_rng(21)
    pts = rng.integers(-30, 30, size=(500_000, 3)) + rng.uniform(0.0, 0.05, size=(500_000, 3))
    ref, d, offset = brute_force_grains(pts, g, seed=4, reach=3)
    far = np.abs(offset).max(axis=1) >= 2
    assert far.sum() >= 3  # the 27-cell search alone would get these wrong
    clear = (d[:, 1] - d[:, 0]) > 1e-5
    got = grains(pts, g, seed=4)
    np.testing.assert_array_equal(got[clear], ref[clear])
    np.testing.assert_array_equal(got[far], ref[far])


def test_grain_count_follows_grain_size():
    grid = Grid((0.0, 0.0, 0.0), 0.02, (60, 60, 60))  # a 1.2-wide box
    for g in (0.1, 0.2):
        vol = material_volume(grid, MaterialSource(kind="grains", scale=g), seed=1)
        expected = (1.2 / g + 1) ** 3  # one grain per cell, plus the cells the box cuts at its faces
        assert 0.85 * expected < len(np.unique(vol)) < 1.3 * expected


def test_grains_mineral_shares_equal_interval_widths():
    grid = Grid((0.0, 0.0, 0.0), 0.25, (160, 160, 160))  # ~4 voxels per grain, ~64k grains
    vol = material_volume(grid, MaterialSource(kind="grains", scale=1.0), seed=2)
    table = [(0.0, 0.45), (0.45, 0.8), (0.8, 1.0)]
    grain_values = np.unique(vol)
    assert grain_values.size > 50_000
    for lo, hi in table:
        per_grain = np.mean((grain_values >= lo) & (grain_values < hi))
        per_volume = np.mean((vol >= lo) & (vol < hi))
        assert abs(per_grain - (hi - lo)) < 0.01
        assert abs(per_volume - (hi - lo)) < 0.015


# ------------------------------------------------------------------------------------------------ strata

def test_strata_without_jitter_constant_on_planes_and_change_every_thickness():
    t = 0.3
    z = (np.arange(-10, 10) + 0.5) * t  # layer centres
    rng = np.random.default_rng(0)
    xy = rng.uniform(-5, 5, size=(50, 2))
    pts = np.empty((20, 50, 3))
    pts[..., 0:2] = xy[None]
    pts[..., 2] = z[:, None]
    v = strata(pts, t, jitter=0.0, seed=3)
    assert np.all(v == v[:, :1])  # constant on each horizontal plane
    assert np.all(v[1:, 0] != v[:-1, 0])  # and different in the next layer
    # Inside one layer the value holds; crossing z = m * t it changes.
    zz = np.linspace(0.001, 3 * t - 0.001, 301)
    line = strata(np.stack([np.zeros_like(zz), np.zeros_like(zz), zz], -1), t, jitter=0.0, seed=3)
    layer = np.floor(zz / t)
    for m in range(3):
        assert len(np.unique(line[layer == m])) == 1
    assert len(np.unique(line)) == 3


def test_strata_follow_an_oblique_normal():
    n = np.array([1.0, 2.0, -0.5])
    u = n / np.linalg.norm(n)
    a = np.cross(u, [0, 0, 1.0])
    a /= np.linalg.norm(a)
    b = np.cross(u, a)
    t = 0.2
    rng = np.random.default_rng(1)
    s = (np.arange(-6, 6) + rng.uniform(0.05, 0.95, 12)) * t
    st = rng.uniform(-4, 4, size=(40, 2))
    pts = s[:, None, None] * u + st[None, :, 0, None] * a + st[None, :, 1, None] * b
    v = strata(pts, t, normal=tuple(n), jitter=0.0, seed=5)
    assert np.all(v == v[:, :1])
    assert len(np.unique(v[:, 0])) == 12
    # scaling the normal does not matter
    np.testing.assert_array_equal(v, strata(pts, t, normal=tuple(3 * n), jitter=0.0, seed=5))


def test_strata_jitter_displaces_boundaries_by_at_most_jitter_times_thickness():
    t = 0.2
    rng = np.random.default_rng(2)
    pts = rng.uniform(-3, 3, size=(20000, 3))
    # Points within (0.5 - jitter) * t of a layer centre never leave their layer...
    pts[:, 2] = (np.floor(pts[:, 2] / t) + 0.5 + rng.uniform(-0.1, 0.1, 20000)) * t
    ref = strata(pts, t, jitter=0.0, seed=6)
    np.testing.assert_array_equal(strata(pts, t, jitter=0.35, seed=6), ref)
    # ...while points near boundaries do change layer somewhere.
    pts[:, 2] = np.floor(pts[:, 2] / t) * t + rng.uniform(-0.05, 0.05, 20000) * t
    assert np.mean(strata(pts, t, jitter=0.35, seed=6) != strata(pts, t, jitter=0.0, seed=6)) > 0.2


def test_strata_layer_shares_equal_interval_widths():
    s = (np.arange(-20000, 20000) + 0.5) * 0.1
    v = strata(np.stack([np.zeros_like(s), np.zeros_like(s), s], -1), 0.1, jitter=0.0, seed=1)
    for lo, hi in [(0.0, 0.3), (0.3, 0.9), (0.9, 1.0)]:
        assert abs(np.mean((v >= lo) & (v < hi)) - (hi - lo)) < 0.01


# ------------------------------------------------------------------------------------------------ bricks

def test_bricks_mortar_fraction_matches_joint_volume():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-10, 10, size=(400_000, 3))
    for size, m in [((8.0, 8.0, 6.0), 1.0), ((0.4, 0.2, 0.15), 0.03), ((1.0, 2.0, 0.5), 0.0)]:
        v = bricks(pts * (np.array(size) / 8.0 * 4), size, m, seed=1)
        expected = 1 - np.prod([1 - m / b for b in size])
        assert abs(np.mean(v < MORTAR_MAX) - expected) < 0.005


def test_bricks_values_mortar_low_bricks_high_and_constant_per_brick():
    size, m = (0.4, 0.2, 0.15), 0.03
    rng = np.random.default_rng(4)
    v = bricks(rng.uniform(-2, 2, size=(100_000, 3)), size, m, seed=2)
    mortar = v < 0.2
    assert v[mortar].min() >= 0 and v[mortar].max() < 0.2
    assert v[~mortar].min() >= np.float32(0.2) and v[~mortar].max() < 1
    # Interior of one brick (course 0, brick 0 spans x in [0, 0.4), y in [0, 0.2), z in [0, 0.15)).
    inner = rng.uniform([0.02, 0.02, 0.02], [0.38, 0.18, 0.13], size=(500, 3))
    vb = bricks(inner, size, m, seed=2)
    assert np.all(vb == vb[0]) and vb[0] >= 0.2


def test_bricks_running_bond_shifts_alternate_courses():
    size, m, off = (0.4, 0.2, 0.15), 0.03, 0.5
    rng = np.random.default_rng(5)
    pts = rng.uniform(-2, 2, size=(50_000, 3))
    joint = bricks(pts, size, m, bond_offset=off, seed=0) < 0.2
    # One course up and bond_offset bricks along x: the same joint pattern.
    up = pts + [off * size[0], 0.0, size[2]]
    np.testing.assert_array_equal(joint, bricks(up, size, m, bond_offset=off, seed=0) < 0.2)
    # A vertical joint at x = 0 in course 0 meets brick middles in course 1 and joints again in course 2.
    line = np.array([[0.0, 0.1, (k + 0.5) * size[2]] for k in range(4)])
    vals = bricks(line, size, m, bond_offset=off, seed=0)
    assert list(vals < 0.2) == [True, False, True, False]
    # Without offset, joints line up in every course.
    vals0 = bricks(line, size, m, bond_offset=0.0, seed=0)
    assert np.all(vals0 < 0.2)


def test_bricks_castle_size_on_voxel_grid():
    # The paper's castle: bricks of 8x8x6 voxels. With 1-voxel mortar the joint fraction is analytic.
    grid = Grid((0.0, 0.0, 0.0), 1.0, (64, 64, 60))
    vol = material_volume(grid, MaterialSource(kind="bricks", brick_size=(8, 8, 6), mortar=1.0), seed=0)
    # voxel centres at integers: joints (|u| < 0.5 about each boundary) hold exactly one voxel per period
    expected = 1 - (7 / 8) * (7 / 8) * (5 / 6)
    assert abs(np.mean(vol < 0.2) - expected) < 1e-9


# ------------------------------------------------------------------------------------------------- fbm

def test_fbm_is_smooth_and_spans_values():
    p = random_points(20_000, seed=6)
    v = fbm(p, 1.0, octaves=3, seed=1)
    w = fbm(p + 1e-4, 1.0, octaves=3, seed=1)
    assert np.max(np.abs(v - w)) < 0.01
    assert v.std() > 0.05
    assert 0.4 < v.mean() < 0.6


def test_fbm_single_octave_is_rescaled_core_value_noise():
    from core.material.noise import value_noise
    p = random_points(1000, seed=7)
    ref = 0.5 + 0.5 * value_noise(p, 0.8, seed=3, stream=procedural._S_FBM)
    np.testing.assert_allclose(fbm(p, 0.8, octaves=1, seed=3), ref, atol=1e-6)


# ------------------------------------------------------------------------------------------ image stack

def matching_grid(S, H, W, h=0.1):
    return Grid((0.0, 0.0, 0.0), h, (W, H, S))


def test_image_stack_round_trip_reproduces_pixels():
    rng = np.random.default_rng(8)
    imgs = [rng.integers(0, 256, size=(7, 6), dtype=np.uint8) for _ in range(5)]
    vol = image_stack(imgs, matching_grid(5, 7, 6))
    assert vol.shape == (6, 7, 5) and vol.dtype == np.float32
    for k in range(5):
        for j in range(7):
            for i in range(6):
                # column i -> x, row 0 (top) -> largest y, slice k -> z
                assert vol[i, j, k] == np.float32(imgs[k][7 - 1 - j, i] / 255.0)


def test_image_stack_through_material_volume_and_box():
    rng = np.random.default_rng(9)
    imgs = [rng.random((4, 3)) for _ in range(2)]
    grid = Grid((0.0, 0.0, 0.0), 0.1, (6, 8, 4))  # twice the resolution of the stack
    src = MaterialSource(kind="image_stack", images=imgs)
    vol = material_volume(grid, src, seed=0)
    np.testing.assert_array_equal(vol, image_stack(imgs, grid))
    expect = np.repeat(np.repeat(np.repeat(np.stack(imgs)[:, ::-1, :], 2, 0), 2, 1), 2, 2).transpose(2, 1, 0)
    np.testing.assert_array_equal(vol, expect.astype(np.float32))
    # An explicit box covering the lower half in x: columns stretch over that half, clamped beyond it.
    lo, hi = (-0.05, -0.05, -0.05), (0.25, 0.75, 0.35)
    vb = image_stack(imgs, grid, box_lower=lo, box_upper=hi)
    np.testing.assert_array_equal(vb[0:3], expect[0::2].astype(np.float32))
    np.testing.assert_array_equal(vb[3:], np.repeat(vb[2:3], 3, axis=0))
    np.testing.assert_array_equal(vb, material_volume(grid, src, image_box=(lo, hi)))


def test_image_stack_rgb_luminance_and_normalisation():
    rgb = np.zeros((2, 2, 3), dtype=np.uint8)
    rgb[0, 0] = (255, 0, 0)
    rgb[0, 1] = (0, 255, 0)
    rgb[1, 0] = (0, 0, 255)
    rgb[1, 1] = (255, 255, 255)
    vol = image_stack([rgb], matching_grid(1, 2, 2))
    # y flipped: image row 0 is at j = 1
    assert vol[0, 1, 0] == pytest.approx(0.2126, abs=1e-6)
    assert vol[1, 1, 0] == pytest.approx(0.7152, abs=1e-6)
    assert vol[0, 0, 0] == pytest.approx(0.0722, abs=1e-6)
    assert vol[1, 0, 0] == pytest.approx(1.0, abs=1e-6)
    rgba = np.concatenate([rgb, np.zeros((2, 2, 1), np.uint8)], axis=2)
    np.testing.assert_array_equal(image_stack([rgba], matching_grid(1, 2, 2)), vol)
    u16 = np.array([[0, 65535], [32768, 13107]], dtype=np.uint16)
    v16 = image_stack([u16], matching_grid(1, 2, 2))
    assert v16[1, 1, 0] == pytest.approx(1.0) and v16[1, 0, 0] == pytest.approx(0.2, abs=1e-6)
    fl = np.array([[-0.5, 0.25], [1.5, np.inf]])
    vf = image_stack([fl], matching_grid(1, 2, 2))
    assert vf[0, 1, 0] == 0.0 and vf[1, 1, 0] == 0.25 and vf[0, 0, 0] == 1.0 and vf[1, 0, 0] == 1.0


def test_image_stack_permutation_keeps_histogram_and_changes_arrangement():
    rng = np.random.default_rng(10)
    img = rng.integers(0, 256, size=(16, 12), dtype=np.uint8)
    imgs = [img, img, img]
    grid = matching_grid(3, 16, 12)
    plain = image_stack(imgs, grid)
    perm = image_stack(imgs, grid, permute=True, seed=4)
    for k in range(3):
        np.testing.assert_array_equal(np.sort(perm[:, :, k], axis=None), np.sort(plain[:, :, k], axis=None))
        assert np.mean(perm[:, :, k] != plain[:, :, k]) > 0.8
    # per slice index: identical slices get different permutations
    assert np.mean(perm[:, :, 0] != perm[:, :, 1]) > 0.8
    np.testing.assert_array_equal(perm, image_stack(imgs, grid, permute=True, seed=4))
    assert np.mean(perm != image_stack(imgs, grid, permute=True, seed=5)) > 0.8
    src = MaterialSource(kind="image_stack", images=imgs, permute=True)
    np.testing.assert_array_equal(perm, material_volume(grid, src, seed=4))


def neighbour_equality(volume, axis):
    a = np.moveaxis(volume, axis, 0)
    return float(np.mean(a[1:] == a[:-1]))


def test_a_permuted_stack_of_fewer_images_than_layers_piles_up_fresh_permutations():
    # The paper piles one permuted slice per layer: 4 images over 32 layers must not repeat a slice's
    # permutation over its 8 layers (needles along z: equal z-neighbours where x-neighbours differ).
    rng = np.random.default_rng(11)
    imgs = [rng.integers(0, 16, size=(32, 32), dtype=np.uint8) * 17 for _ in range(4)]
    grid = matching_grid(32, 32, 32)
    vol = image_stack(imgs, grid, permute=True, seed=2)
    along_x, along_z = neighbour_equality(vol, 0), neighbour_equality(vol, 2)
    assert along_x > 0.03  # 16 grey levels: about 1/16 of neighbours are equal by chance
    assert along_z <= 2 * along_x
    # Each layer is a permutation of its nearest slice (the grid reads every pixel once per layer), and
    # layers sharing a slice differ.
    stack = np.stack(imgs)[:, ::-1, :].astype(np.float32) / np.float32(255.0)
    for k in range(32):
        np.testing.assert_array_equal(np.sort(vol[:, :, k], axis=None), np.sort(stack[k // 8], axis=None))
    assert np.mean(vol[:, :, 0] != vol[:, :, 1]) > 0.8
    # Without permute, the nearest slice repeats, as a CT stack is read.
    plain = image_stack(imgs, grid)
    np.testing.assert_array_equal(plain[:, :, 8:16], np.repeat(plain[:, :, 8:9], 8, axis=2))


def test_permuted_layers_do_not_depend_on_the_cropping():
    # The permutation is keyed on the world lattice layer: a grid cut from a larger one on the same
    # lattice, with the stack over the same world box, reads the same values; another seed does not.
    rng = np.random.default_rng(12)
    imgs = [rng.random((12, 10)) for _ in range(3)]
    h = 0.1
    big = Grid((0.0, 0.0, 0.0), h, (10, 12, 20))
    box = ((-0.05, -0.05, -0.05), (0.95, 1.15, 1.95))
    src = MaterialSource(kind="image_stack", images=imgs, permute=True)
    full = material_volume(big, src, seed=7, image_box=box)
    crop = Grid((0.3, 0.2, 0.7), h, (5, 6, 9))
    np.testing.assert_array_equal(material_volume(crop, src, seed=7, image_box=box), full[3:8, 2:8, 7:16])
    np.testing.assert_array_equal(material_volume(big, src, seed=7, image_box=box), full)
    assert np.mean(material_volume(big, src, seed=8, image_box=box) != full) > 0.8


def test_interpolated_stack_blends_the_slices_that_bracket_each_layer():
    # Reference: np.interp along z through the slice centres, per pixel (clamped beyond the outer ones).
    rng = np.random.default_rng(13)
    imgs = [rng.random((5, 4)) for _ in range(3)]
    grid = Grid((0.0, 0.0, 0.0), 0.1, (4, 5, 12))  # 4 layers per slice
    vol = image_stack(imgs, grid, interpolate=True)
    stack = np.stack(imgs)[:, ::-1, :]  # (S, H, W), row 0 at the bottom
    lower, upper = -0.05, 1.15
    centres = lower + (np.arange(3) + 0.5) * (upper - lower) / 3
    z = np.arange(12) * 0.1
    for i in range(4):
        for j in range(5):
            np.testing.assert_allclose(vol[i, j], np.interp(z, centres, stack[:, j, i]), rtol=0, atol=1e-6)
    # Between slices it is neither: the nearest-slice volume is a different thing.
    assert np.abs(vol - image_stack(imgs, grid)).max() > 0.05
    assert vol.min() >= 0.0 and vol.max() <= 1.0
    # Interpolated then permuted per layer: each layer keeps the histogram of its blended slice.
    perm = image_stack(imgs, grid, interpolate=True, permute=True, seed=3)
    for k in range(12):
        np.testing.assert_array_equal(np.sort(perm[:, :, k], axis=None), np.sort(vol[:, :, k], axis=None))
    src = MaterialSource(kind="image_stack", images=imgs, interpolate=True)
    np.testing.assert_array_equal(material_volume(grid, src), vol)


def test_a_png_top_row_lands_at_plus_y(tmp_path):
    # The orientation contract with image files: a picture as pillow reads it (row 0 = top) spans the
    # object's box with its top row at the box's +y side, its first column at -x.
    from PIL import Image

    pixels = np.zeros((6, 4), np.uint8)
    pixels[:3] = 255  # top half white
    pixels[:, 0] = 100  # first column grey
    Image.fromarray(pixels).save(tmp_path / "s.png")
    with Image.open(tmp_path / "s.png") as image:
        read = np.asarray(image)
    grid = Grid((1.0, -2.0, 0.0), 0.5, (4, 6, 2))
    box = ((0.75, -2.25, -0.25), (2.75, 0.75, 0.75))
    vol = material_volume(grid, MaterialSource(kind="image_stack", images=[read, read]), image_box=box)
    y = grid.origin[1] + np.arange(6) * grid.voxel_size
    assert np.all(vol[1:, y > -0.75] == 1.0) and np.all(vol[1:, y < -0.75] == 0.0)
    assert np.all(vol[0] == np.float32(100 / 255))


def test_image_stack_errors():
    grid = matching_grid(2, 4, 4)
    good = np.zeros((4, 4), np.uint8)
    with pytest.raises(WeatheringError, match="empty"):
        image_stack([], grid)
    with pytest.raises(WeatheringError, match="empty"):
        material_volume(grid, MaterialSource(kind="image_stack", images=None))
    with pytest.raises(WeatheringError, match=r"slice 2 is 5x4 .* slice 0 is 4x4"):
        image_stack([good, good, np.zeros((5, 4), np.uint8)], grid)
    with pytest.raises(WeatheringError, match="slice 1 has shape"):
        image_stack([good, np.zeros((4, 4, 2, 2))], grid)
    with pytest.raises(WeatheringError, match="slice 0 has shape"):
        image_stack([np.zeros(4)], grid)
    bad = np.zeros((4, 4))
    bad[1, 2] = np.nan
    with pytest.raises(WeatheringError, match="slice 1 contains NaN"):
        image_stack([good, bad], grid)
    with pytest.raises(WeatheringError, match="pixel type"):
        image_stack([np.zeros((4, 4), np.complex64)], grid)
    with pytest.raises(WeatheringError, match="positive size"):
        image_stack([good], grid, box_lower=(0, 0, 0), box_upper=(1, 0, 1))


# ------------------------------------------------------------------------------------------------ errors

@pytest.mark.parametrize("source, message", [
    (MaterialSource(kind="marble"), "unknown material kind"),
    (MaterialSource(kind="grains", scale=0.0), "grain size"),
    (MaterialSource(kind="grains", scale=float("nan")), "grain size"),
    (MaterialSource(kind="strata", scale=-1.0), "thickness"),
    (MaterialSource(kind="strata", normal=(0, 0, 0)), "zero vector"),
    (MaterialSource(kind="strata", jitter=-0.1), "jitter"),
    (MaterialSource(kind="bricks", brick_size=(0.4, 0.0, 0.1)), "brick size"),
    (MaterialSource(kind="bricks", brick_size=(0.4, 0.2, 0.1), mortar=0.1), "smaller than the smallest"),
    (MaterialSource(kind="bricks", mortar=-0.01), "mortar"),
    (MaterialSource(kind="noise", scale=0.0), "noise scale"),
    (MaterialSource(kind="noise", octaves=0), "octaves"),
    (SimpleNamespace(kind="grains"), "no 'scale'"),
])
def test_material_volume_bad_parameters(source, message):
    with pytest.raises(WeatheringError, match=message):
        material_volume(Grid((0, 0, 0), 0.1, (4, 4, 4)), source)


def test_bad_arguments_of_point_functions():
    p = np.zeros((3, 3))
    with pytest.raises(WeatheringError, match="points must have shape"):
        grains(np.zeros((3, 2)), 1.0)
    with pytest.raises(WeatheringError, match="seed"):
        fbm(p, 1.0, seed=1.5)
    with pytest.raises(WeatheringError, match="mask shape"):
        material_volume(Grid((0, 0, 0), 0.1, (4, 4, 4)), MaterialSource(), mask=np.ones((4, 4, 3), bool))
    with pytest.raises(WeatheringError, match="chunk_voxels"):
        material_volume(Grid((0, 0, 0), 0.1, (4, 4, 4)), MaterialSource(), chunk_voxels=0)


def test_grains_smaller_than_a_voxel_stay_bounded_and_consistent():
    grid = Grid((0.0, 0.0, 0.0), 0.1, (6, 5, 4))
    vol = material_volume(grid, MaterialSource(kind="grains", scale=0.004), seed=2)
    np.testing.assert_array_equal(vol, grains(lattice_points(grid), 0.004, seed=2))


def test_noise_octaves_finer_than_half_a_voxel_are_left_out():
    grid = Grid((0.0, 0.0, 0.0), 0.1, (12, 10, 8))
    # feature sizes 0.7, 0.35, 0.175, 0.0875, then 0.04375 < half a voxel: four octaves resolvable
    vol = material_volume(grid, MaterialSource(kind="noise", scale=0.7, octaves=6), seed=2)
    ref = fbm(lattice_points(grid), 0.7, octaves=4, seed=2)
    np.testing.assert_allclose(vol, ref, atol=1e-6)
    with pytest.raises(WeatheringError, match="below half a voxel"):
        material_volume(grid, MaterialSource(kind="noise", scale=0.01), seed=2)
    with pytest.raises(WeatheringError, match="strata thickness"):
        material_volume(grid, MaterialSource(kind="strata", scale=0.001, jitter=0.3), seed=2)
