"""Directable weathering (issue 13): `weather(..., intensity=...)`, the blend between the stone and its
unmasked weathering. Each guarantee of the docstring is checked against the unmasked operator and
distances computed here with scipy."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy import ndimage

from core.errors import WeatheringError
from core.volume.grid import Grid
from core.material.field import MaterialField
from core.material.noise import hash_uniform
from core.settings import MaterialSource
from core.weathering.minerals import Mineral
from core.weathering.opening import weather

THREE = [Mineral("hard", 0.0, 0.4, 3.0, 1.0), Mineral("mid", 0.4, 0.75, 4.0, 1.0), Mineral("soft", 0.75, 1.0, 6.0, 1.0)]
RADIUS = 4.0
# m = max(radius, largest W + s): each pass removes only voxels within m of its air
REACH = max(RADIUS, max(x.radius + x.spread for x in THREE))


def blocky_material(shape, grain, seed=7):
    i, j, k = np.indices(shape)
    return hash_uniform(i // grain, j // grain, k // grain, seed=seed).astype(np.float32)


def smooth_field(shape, scale, seed):
    """A smooth random field in [0, 1]."""
    rng = np.random.default_rng(seed)
    f = ndimage.gaussian_filter(rng.random(shape), scale)
    f -= f.min()
    return (f / max(f.max(), 1e-9)).astype(np.float32)


@pytest.fixture(scope="module")
def cube():
    a = np.zeros((48, 48, 48), bool)
    a[6:42, 6:42, 6:42] = True
    return a


@pytest.fixture(scope="module")
def material(cube):
    return blocky_material(cube.shape, 6)


@pytest.mark.parametrize("iterations", [1, 2])
def test_intensity_zero_is_the_shape_and_one_is_the_unmasked_result(cube, material, iterations):
    kw = dict(seed=3, iterations=iterations)
    unmasked = weather(cube, material, THREE, RADIUS, **kw)
    assert (cube & ~unmasked).sum() > 1000  # something to blend
    assert np.array_equal(weather(cube, material, THREE, RADIUS, intensity=np.zeros(cube.shape, np.float32), **kw),
                          cube)
    for one in (np.ones(cube.shape, np.float32), np.ones(cube.shape, np.int64), np.ones(cube.shape, bool)):
        assert np.array_equal(weather(cube, material, THREE, RADIUS, intensity=one, **kw), unmasked)
    # the masked path (a single voxel of the air below 1) gives the same voxels as the unmasked one
    almost = np.ones(cube.shape, np.float32)
    almost[0, 0, 0] = 0.5
    assert np.array_equal(weather(cube, material, THREE, RADIUS, intensity=almost, **kw), unmasked)


@pytest.mark.parametrize("iterations", [1, 2])
def test_voxels_far_from_any_intensity_are_untouched(cube, material, iterations):
    # intensity > 0 only in a ball around one corner of the cube's top face
    i, j, k = np.indices(cube.shape)
    support = (i - 40) ** 2 + (j - 40) ** 2 + (k - 41) ** 2 <= 8 ** 2
    intensity = np.where(support, smooth_field(cube.shape, 2, 1) * 0.9 + 0.1, 0).astype(np.float32)
    out = weather(cube, material, THREE, RADIUS, seed=3, iterations=iterations, intensity=intensity)
    far = ndimage.distance_transform_edt(~support) > iterations * REACH + 1
    assert np.array_equal(out[far], cube[far])
    # The brief's bound for one pass, radius + largest W + s + 1, is looser and holds a fortiori.
    assert (cube & ~out).sum() > 100  # it did weather where asked


@pytest.mark.parametrize("iterations", [1, 2])
def test_where_the_intensity_is_one_far_from_its_edge_the_result_is_unmasked(cube, material, iterations):
    i = np.indices(cube.shape)[0]
    intensity = np.where(i < 26, 1.0, smooth_field(cube.shape, 3, 2) * (i >= 30)).astype(np.float32)
    kw = dict(seed=3, iterations=iterations)
    out = weather(cube, material, THREE, RADIUS, intensity=intensity, **kw)
    unmasked = weather(cube, material, THREE, RADIUS, **kw)
    inside = ndimage.distance_transform_edt(intensity == 1) > iterations * REACH + 1
    assert np.array_equal(out[inside], unmasked[inside])
    assert (inside & cube & ~unmasked).sum() > 500  # the region does hold weathered voxels
    assert not np.array_equal(out, unmasked)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 10**6), st.floats(0.5, 4), st.floats(0, 2), st.integers(1, 2), st.floats(0.5, 6))
def test_result_lies_between_the_unmasked_result_and_the_shape_and_nests(seed, radius, spread, iterations, scale):
    rng = np.random.default_rng(seed)
    a = ndimage.binary_closing(rng.random((22, 22, 22)) < 0.7, iterations=2)
    m = rng.random(a.shape).astype(np.float32)
    minerals = [Mineral("a", 0, 0.4, radius * 0.8, spread), Mineral("b", 0.4, 1.0, radius * 1.4, spread)]
    kw = dict(seed=seed, iterations=iterations, correlation_length=3)
    low = smooth_field(a.shape, scale, seed)
    high = np.clip(low + rng.random(a.shape).astype(np.float32) * 0.5, 0, 1)  # ≥ low everywhere
    unmasked = weather(a, m, minerals, radius, **kw)
    out_low = weather(a, m, minerals, radius, intensity=low, **kw)
    out_high = weather(a, m, minerals, radius, intensity=high, **kw)
    for out in (out_low, out_high):
        assert not (out & ~a).any()
        assert not (unmasked & ~out).any()
    assert not (out_high & ~out_low).any()  # more intensity never keeps more stone


def test_on_a_ramp_the_depth_eaten_grows_with_the_intensity():
    # A slab whose top face is eaten about five voxels deep by the unmasked operator (minerals larger
    # than the SE), under an intensity that ramps from 0 to 1 along x.
    a = np.zeros((96, 40, 40), bool)
    a[:, :, 4:30] = True
    m = blocky_material(a.shape, 5)
    minerals = [Mineral("a", 0, 0.5, 8.0, 1.5), Mineral("b", 0.5, 1.0, 10.0, 1.5)]
    ramp = np.broadcast_to(np.linspace(0, 1, a.shape[0], dtype=np.float32)[:, None, None], a.shape)
    kw = dict(seed=2, correlation_length=4)
    unmasked = weather(a, m, minerals, 4, **kw)
    out = weather(a, m, minerals, 4, intensity=ramp, **kw)
    top = (slice(None), slice(10, 30), slice(17, 30))  # the top face's middle, away from the side faces
    eaten = (a & ~out)[top].sum(axis=(1, 2)) / 20.0  # mean depth per column, for each x
    full = (a & ~unmasked)[top].sum(axis=(1, 2)) / 20.0
    assert full.mean() > 3
    bins = np.array_split(np.arange(a.shape[0]), 6)
    depth = [eaten[b].mean() for b in bins]
    assert all(x < y for x, y in zip(depth, depth[1:])), depth
    assert depth[0] < 0.5 and eaten[-1] == full[-1]
    # and roughly in proportion: the share of the unmasked depth follows the intensity (a little below it
    # mid-way, where the nearest bump of W is closer than the column's own depth)
    share = np.array(depth) / np.array([full[b].mean() for b in bins])
    middle = np.array([ramp[b, 0, 0].mean() for b in bins])
    assert np.all(np.abs(share - middle) < 0.3), (share, middle)


def test_the_intensity_is_read_at_the_surface_above_each_voxel(cube, material):
    # A mask painted on the surface voxels alone still wears the whole eaten layer under them.
    deep = [Mineral("a", 0, 0.5, 7.0, 1.0), Mineral("b", 0.5, 1.0, 9.0, 1.0)]  # faces eaten 3-6 deep
    surface = cube & ~ndimage.binary_erosion(cube)
    unmasked = weather(cube, material, deep, RADIUS, seed=3)
    out = weather(cube, material, deep, RADIUS, seed=3, intensity=surface.astype(np.float32))
    eaten = cube & ~unmasked
    assert (eaten & ~surface).sum() > 0.5 * eaten.sum()  # most of the eaten layer lies below the surface
    assert (eaten & ~out).sum() > 0.95 * eaten.sum()
    # a mask that spares the surface above keeps what lies beneath: no cavity under an untouched skin
    inner = (~surface & cube).astype(np.float32)
    kept = weather(cube, material, deep, RADIUS, seed=3, intensity=inner)
    assert (eaten & ~kept).sum() < 0.05 * eaten.sum()


def test_a_material_field_and_its_volume_agree_with_an_intensity(cube):
    grid = Grid((0.0, 0.0, 0.0), 0.1, cube.shape)
    field = MaterialField(grid, MaterialSource(kind="grains", scale=0.5), seed=3)
    intensity = smooth_field(cube.shape, 4, 5)
    kw = dict(seed=2, iterations=2, correlation_length=4, intensity=intensity)
    np.testing.assert_array_equal(weather(cube, field, THREE, RADIUS, **kw),
                                  weather(cube, field.volume(), THREE, RADIUS, **kw))


def test_a_distance_given_by_the_caller_gives_the_same_voxels(cube, material):
    from core.volume.morphology import squared_distance_to_background

    intensity = smooth_field(cube.shape, 4, 7)
    kw = dict(seed=5, iterations=2, intensity=intensity)
    np.testing.assert_array_equal(
        weather(cube, material, THREE, RADIUS, distance=squared_distance_to_background(cube), **kw),
        weather(cube, material, THREE, RADIUS, **kw))


def test_progress_is_reported_and_inputs_are_left_alone(cube, material):
    intensity = smooth_field(cube.shape, 4, 6)
    i0, a0 = intensity.copy(), cube.copy()
    seen = []
    weather(cube, material, THREE, RADIUS, iterations=3, intensity=intensity, on_iteration=seen.append)
    assert seen == [1, 2, 3]
    assert np.array_equal(intensity, i0) and np.array_equal(cube, a0)
    seen.clear()
    weather(cube, material, THREE, RADIUS, iterations=2, intensity=np.zeros_like(intensity), on_iteration=seen.append)
    assert seen == [1, 2]


@pytest.mark.parametrize("intensity, message", [
    (np.ones((47, 48, 48), np.float32), "shape"),
    (np.full((48, 48, 48), 1.5, np.float32), "from 0"),
    (np.full((48, 48, 48), -0.1, np.float32), "from 0"),
    (np.where(np.indices((48, 48, 48))[0] == 3, np.nan, 0.5).astype(np.float32), "NaN"),
    (np.full((48, 48, 48), "a"), "numbers"),
])
def test_bad_intensity_is_refused_with_a_message(cube, material, intensity, message):
    with pytest.raises(WeatheringError, match=message):
        weather(cube, material, THREE, RADIUS, intensity=intensity)
