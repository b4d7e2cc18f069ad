"""The weathering operator (§3.2, §4.2): its guarantees, reproducibility and refusals."""
import itertools
import types

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy import ndimage

from core.volume import morphology as mo
from core.weathering import opening
from core.errors import WeatheringError
from core.volume.grid import Grid
from core.material.field import MaterialField
from core.settings import MaterialSource
from core.material.noise import hash_uniform
from core.volume.shapes import bell
from core.weathering.minerals import Mineral, mineral_index
from core.weathering.opening import erosion_p, weather


def blocky_material(shape, grain, seed=7, offset=(0, 0, 0)):
    i, j, k = np.indices(shape)
    return hash_uniform((i + offset[0]) // grain, (j + offset[1]) // grain, (k + offset[2]) // grain,
                        seed=seed).astype(np.float32)


THREE = [Mineral("hard", 0.0, 0.4, 3.0, 1.0), Mineral("mid", 0.4, 0.75, 4.0, 1.0), Mineral("soft", 0.75, 1.0, 6.0, 1.0)]


@pytest.fixture(scope="module")
def cube():
    a = np.zeros((48, 48, 48), bool)
    a[6:42, 6:42, 6:42] = True
    return a


@pytest.fixture(scope="module")
def small_bell():
    return bell(96)


def test_result_inside_opening_inside_shape(small_bell):
    m = blocky_material(small_bell.shape, 6)
    o = mo.opening(small_bell, mo.ball(4))
    for corr in (0, 3, 8):
        w = weather(small_bell, m, THREE, 4, seed=3, correlation_length=corr)
        assert not (w & ~o).any()
        assert not (o & ~small_bell).any()


def brute_erosion_p(a, m, minerals, eps):
    """Eq. (1) literally: keep x when every integer offset within W(m(x)) + ε(x) stays inside A."""
    out = np.zeros_like(a)
    idx = mineral_index(m, minerals)
    for x in np.argwhere(a):
        mi = minerals[idx[tuple(x)]]
        r = max(0.0, mi.radius + mi.spread * eps[tuple(x)])
        pts = x + mo.ball(r)
        ok = np.all((pts >= 0) & (pts < a.shape), axis=1)
        out[tuple(x)] = ok.all() and a[tuple(pts.T)].all()
    return out


def test_erosion_p_matches_equation_1():
    rng = np.random.default_rng(2)
    a = ndimage.binary_closing(rng.random((18, 17, 16)) < 0.75, iterations=2)
    m = blocky_material(a.shape, 3)
    minerals = [Mineral("a", 0, 0.5, 1.5, 0.0), Mineral("b", 0.5, 1.0, 2.6, 0.0)]
    assert np.array_equal(erosion_p(a, m, minerals), brute_erosion_p(a, m, minerals, np.zeros(a.shape)))


def reference_epsilon(shape, offset, seed, iteration, corr):
    """ε / s as the weathering builds it (§5: hashed, not drawn): a hash of (seed, world lattice index,
    iteration) per voxel, or with a correlation length value noise of those hashes (smoothstep blend of
    the lattice values every `corr` voxels), scaled by the gain and clipped to [-1, 1]."""
    stream = opening._EPSILON_STREAM + iteration
    g = [np.arange(n)[tuple(slice(None) if a == b else None for b in range(3))] + o
         for a, (n, o) in enumerate(zip(shape, offset))]
    if corr < 0.5:
        return np.broadcast_to(2.0 * hash_uniform(*g, seed=seed, stream=stream) - 1.0, shape)
    p = [x / corr for x in g]
    base = [np.floor(x).astype(np.int64) for x in p]
    w = [(x - b) ** 2 * (3 - 2 * (x - b)) for x, b in zip(p, base)]
    noise = np.zeros(shape)
    for corner in itertools.product((0, 1), repeat=3):
        weight = np.ones(shape)
        for a, c in enumerate(corner):
            weight = weight * (w[a] if c else 1 - w[a])
        lattice = 2.0 * hash_uniform(*(b + c for b, c in zip(base, corner)), seed=seed, stream=stream) - 1.0
        noise += weight * lattice
    return np.clip(opening._NOISE_GAIN * noise, -1.0, 1.0)


@pytest.mark.parametrize("corr", [0, 3.5])
def test_erosion_p_with_spread_matches_equation_1(corr):
    rng = np.random.default_rng(4)
    a = ndimage.binary_closing(rng.random((18, 17, 16)) < 0.8, iterations=2)
    m = blocky_material(a.shape, 3)
    minerals = [Mineral("a", 0, 0.5, 1.6, 0.9), Mineral("b", 0.5, 1.0, 2.4, 1.3)]
    offset, seed, iteration = (5, -3, 11), 9, 1
    eps = reference_epsilon(a.shape, offset, seed, iteration, corr)
    got = erosion_p(a, m, minerals, seed=seed, iteration=iteration, correlation_length=corr, lattice_origin=offset)
    expect = brute_erosion_p(a, m, minerals, eps)
    # float32 noise against the float64 reference: only a radius² within rounding of a whole number could
    # tell them apart, so such voxels (none are expected) are left out.
    idx = mineral_index(m, minerals)
    r2 = np.square(np.maximum(0, np.array([x.radius for x in minerals])[idx]
                              + np.array([x.spread for x in minerals])[idx] * eps))
    tie = np.abs(r2 - np.rint(r2)) < 1e-4
    assert tie.sum() <= 2
    assert np.array_equal(got[~tie], expect[~tie])
    # ε decides voxels: without it, or with another seed's, Eq. 1 keeps other voxels.
    assert (brute_erosion_p(a, m, minerals, np.zeros(a.shape)) != expect).sum() > 20
    other = reference_epsilon(a.shape, offset, seed + 1, iteration, corr)
    assert (brute_erosion_p(a, m, minerals, other) != expect).sum() > 20


@pytest.mark.parametrize("corr", [0, 3, 8])
def test_epsilon_stays_within_the_spread_and_uses_most_of_it(corr):
    shape, offset = (96, 96, 40), np.array([5, -3, 11])
    where = np.nonzero(np.ones(shape, bool))
    unit = opening._epsilon(where, (0, shape[0]), shape, 9, 0, corr, offset).reshape(shape)  # ε / s
    np.testing.assert_allclose(unit, reference_epsilon(shape, offset, 9, 0, corr), rtol=0, atol=1e-6)
    assert np.abs(unit).max() <= 1.0  # |ε| ≤ s(m), Eq. 1
    # A good part of [-s, s]: spread like a uniform's (std 0.58), both ends reached, little piled on the clip.
    assert unit.std() > 0.45
    assert np.quantile(unit, 0.05) < -0.75 and np.quantile(unit, 0.95) > 0.75
    assert np.mean(np.abs(unit) > 0.5) > 0.3
    assert np.mean(np.abs(unit) == 1.0) < 0.2


def test_spread_zero_is_dilation_of_erosion_p_and_opening(small_bell):
    m = blocky_material(small_bell.shape, 5)
    minerals = [Mineral("a", 0, 0.5, 3.0, 0.0), Mineral("b", 0.5, 1.0, 5.5, 0.0)]
    e = mo.ball(4)
    expected = mo.dilation(erosion_p(small_bell, m, minerals), e) & mo.opening(small_bell, e)
    assert np.array_equal(weather(small_bell, m, minerals, 4), expected)


@pytest.mark.parametrize("iterations", [1, 2])
def test_weathering_matches_its_definition_through_scipys_morphology(small_bell, iterations):
    """weather = dilation(erosion_p(A), E) ∩ opening(A, E), pass after pass, with the dilations and the
    opening taken by scipy's binary morphology with the ball as structure (independent of the distance
    transforms the operator uses), and erosion_p from the equation-1 function tested above."""
    m = blocky_material(small_bell.shape, 5)
    radius = 4
    ball = np.zeros((2 * radius + 1,) * 3, bool)
    ball[tuple((mo.ball(radius) + radius).T)] = True
    expected = small_bell
    for it in range(iterations):
        eroded_p = opening.erosion_p(expected, m, THREE, seed=3, iteration=it, correlation_length=4)
        opened = ndimage.binary_opening(expected, structure=ball)
        expected = ndimage.binary_dilation(eroded_p, structure=ball) & opened
    got = weather(small_bell, m, THREE, radius, seed=3, iterations=iterations, correlation_length=4)
    assert got.sum() < small_bell.sum()
    assert np.array_equal(got, expected)


@pytest.mark.parametrize("radius", [0, 2, 3.5, 5])
def test_uniform_minerals_without_spread_give_the_opening(small_bell, radius):
    m = blocky_material(small_bell.shape, 5)
    minerals = [Mineral("a", 0, 0.5, radius, 0.0), Mineral("b", 0.5, 1.0, radius, 0.0)]
    assert np.array_equal(weather(small_bell, m, minerals, radius), mo.opening(small_bell, mo.ball(radius)))


def test_same_seed_same_voxels_other_seed_other_voxels(small_bell):
    m = blocky_material(small_bell.shape, 6)
    a = weather(small_bell, m, THREE, 4, seed=1)
    assert np.array_equal(a, weather(small_bell, m, THREE, 4, seed=1))
    assert not np.array_equal(a, weather(small_bell, m, THREE, 4, seed=2))


def test_randomness_does_not_depend_on_cropping(small_bell):
    # The same world lattice position gets the same ε whether the volume is cropped or not.
    m = blocky_material(small_bell.shape, 6)
    full = weather(small_bell, m, THREE, 4, seed=5, correlation_length=0)
    pad = np.pad(small_bell, ((7, 3), (0, 5), (2, 0)))
    mp = np.pad(m, ((7, 3), (0, 5), (2, 0)), mode="edge")
    shifted = weather(pad, mp, THREE, 4, seed=5, correlation_length=0, lattice_origin=(-7, 0, -2))
    assert np.array_equal(shifted[7:-3, :-5, 2:], full)
    assert not shifted[:7].any() and not shifted[-3:].any()


def test_iterating_keeps_eroding(small_bell):
    m = blocky_material(small_bell.shape, 6)
    counts = [int(weather(small_bell, m, THREE, 3, seed=4, iterations=k).sum()) for k in range(4)]
    assert counts[0] == small_bell.sum()
    assert counts[0] > counts[1] > counts[2] > counts[3]
    # Each step is inside the previous one (weathering of the last result, Fig. 9).
    w1 = weather(small_bell, m, THREE, 3, seed=4, iterations=1)
    w2 = weather(small_bell, m, THREE, 3, seed=4, iterations=2)
    assert not (w2 & ~w1).any()


def test_opening_is_idempotent_but_weathering_is_not(small_bell):
    m = blocky_material(small_bell.shape, 6)
    e = mo.ball(3)
    o = mo.opening(small_bell, e)
    assert np.array_equal(mo.opening(o, e), o)
    w1 = weather(small_bell, m, THREE, 3, seed=4)
    assert not np.array_equal(weather(w1, m, THREE, 3, seed=4), w1)


def test_weathering_again_with_the_same_seed_reuses_epsilon_unlike_two_iterations(small_bell):
    # What weather's docstring and the README promise: ε is keyed on the iteration index, which restarts
    # at 0 in every call.
    m = blocky_material(small_bell.shape, 6)
    e = mo.ball(3)
    w1 = weather(small_bell, m, THREE, 3, seed=4)
    again = weather(w1, m, THREE, 3, seed=4)
    twice = weather(small_bell, m, THREE, 3, seed=4, iterations=2)
    opened = mo.opening(w1, e)
    assert np.array_equal(again, mo.dilation(erosion_p(w1, m, THREE, seed=4, iteration=0), e) & opened)
    assert np.array_equal(twice, mo.dilation(erosion_p(w1, m, THREE, seed=4, iteration=1), e) & opened)
    assert not np.array_equal(again, twice)


def test_correlated_perturbation_departs_from_the_opening_where_independent_does_not(cube):
    # The design finding: independent per-voxel ε is papered over by the dilation.
    m = np.zeros(cube.shape, np.float32)
    minerals = [Mineral("stone", 0, 1, 4.0, 2.0)]  # only ε varies
    o = mo.opening(cube, mo.ball(4))
    surface = o & ~mo.erosion(o, mo.ball(1))
    literal = weather(cube, m, minerals, 4, correlation_length=0)
    coherent = weather(cube, m, minerals, 4, correlation_length=8)
    frac = lambda w: (surface & ~w).sum() / surface.sum()
    assert frac(literal) < 0.01
    assert frac(coherent) > 0.05


def test_fragile_grains_dig_pits_where_they_sit(cube):
    m = blocky_material(cube.shape, 8)
    minerals = [Mineral("hard", 0, 0.75, 4.0, 0.0), Mineral("soft", 0.75, 1, 7.0, 0.0)]
    w = weather(cube, m, minerals, 4)
    o = mo.opening(cube, mo.ball(4))
    lost = o & ~w
    soft = mineral_index(m, minerals) == 1
    # Removed voxels lie on or right next to soft grains (within the SE radius).
    near_soft = mo.dilation(soft, mo.ball(4))
    assert lost.sum() > 0 and not (lost & ~near_soft).any()


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10**6), st.floats(0, 4), st.floats(0, 2), st.floats(0, 6))
def test_guarantees_hold_for_random_settings(seed, radius, spread, corr):
    rng = np.random.default_rng(seed)
    a = ndimage.binary_closing(rng.random((20, 20, 20)) < 0.7, iterations=2)
    m = rng.random(a.shape).astype(np.float32)
    minerals = [Mineral("a", 0, 0.3, radius * 0.8, spread), Mineral("b", 0.3, 1.0, radius * 1.3, spread)]
    w = weather(a, m, minerals, radius, seed=seed, correlation_length=corr)
    assert not (w & ~mo.opening(a, mo.ball(radius))).any()


def test_inputs_are_not_modified(small_bell):
    m = blocky_material(small_bell.shape, 6)
    a0, m0 = small_bell.copy(), m.copy()
    weather(small_bell, m, THREE, 4, iterations=2)
    assert np.array_equal(small_bell, a0) and np.array_equal(m, m0)


def test_zero_iterations_returns_a_copy(cube):
    m = np.zeros(cube.shape, np.float32)
    out = weather(cube, m, THREE, 4, iterations=0)
    assert np.array_equal(out, cube) and out is not cube


def test_mineral_index_and_topmost_interval_includes_its_bound():
    minerals = [Mineral("b", 0.5, 1.0, 1, 0), Mineral("a", 0.0, 0.5, 1, 0)]
    assert mineral_index(np.array([0.0, 0.49, 0.5, 1.0, 1.01, -0.1]), minerals).tolist() == [1, 1, 0, 0, -1, -1]


@pytest.mark.parametrize("make, message", [
    (lambda a, m: weather(a, m[:-1], THREE, 3), "shape"),
    (lambda a, m: weather(a, np.where(a, np.nan, m), THREE, 3), "NaN"),
    (lambda a, m: weather(a, m * 1.5, THREE, 3), "covered by no mineral"),
    (lambda a, m: weather(a, m, [Mineral("x", 0, 0.6, 1, 0), Mineral("y", 0.5, 1, 1, 0)], 3), "overlap"),
    (lambda a, m: weather(a, m, [Mineral("x", 0, 0.4, 1, 0), Mineral("y", 0.5, 1, 1, 0)], 3), "0.4 to"),
    (lambda a, m: weather(a, m, THREE, -1), "radius"),
    (lambda a, m: weather(a[0], m[0], THREE, 3), "3-D"),
    (lambda a, m: weather(a, m, THREE, 3, iterations=-1), "iterations"),
    (lambda a, m: weather(a, m, [], 3), "empty"),
    (lambda a, m: Mineral("x", 0, 1, -2, 0), "radius"),
    (lambda a, m: Mineral("x", 0, 1, 2, -1), "spread"),
    (lambda a, m: Mineral("x", 1, 1, 2, 0), "empty"),
])
def test_bad_input_is_refused_with_a_message(make, message):
    rng = np.random.default_rng(0)
    a = rng.random((10, 10, 10)) < 0.8
    m = np.linspace(0, 1, a.size).reshape(a.shape).astype(np.float32)
    with pytest.raises(WeatheringError, match=message):
        make(a, m)


def test_default_settings_depart_visibly_from_the_opening_on_the_bell(small_bell):
    # §4.1 with the product's defaults: the pipeline's mineral table and grains a few voxels wide.
    # At 230³ with radius 6 the same check gives 18,039 of 113,728 surface voxels (15.9 %).
    from core.volume.grid import Grid
    from core.settings import MaterialSource, WeatherSettings
    from core.job.units import core_minerals

    radius = 2.5  # 6 voxels at 230³, scaled to 96³
    material = MaterialField(Grid((0.0, 0.0, 0.0), 1.0, small_bell.shape), MaterialSource("grains", scale=4.0)).volume()
    w = weather(small_bell, material, core_minerals(WeatherSettings(radius=radius)), radius, correlation_length=4.0)
    o = mo.opening(small_bell, mo.ball(radius))
    surface = o & ~mo.erosion(o, mo.ball(1))
    assert (surface & ~w).sum() > 0.05 * surface.sum()


@pytest.mark.parametrize("on_bricks", [False, True], ids=["grid", "bricks"])
def test_drop_fragments_removes_broken_off_pieces_but_keeps_separate_stones(on_bricks, monkeypatch):
    # the pieces labelled over the grid and, as a big volume is, on its bricks: the same rule, the same voxels
    from core.volume import pieces as pieces_module
    from core.weathering.opening import drop_fragments

    monkeypatch.setattr(pieces_module, "ON_BRICKS_FROM", 0 if on_bricks else 1 << 62)

    original = np.zeros((40, 40, 40), bool)
    original[2:30, 2:30, 2:30] = True  # a block
    original[33:38, 33:38, 33:38] = True  # a pebble of its own, 125 voxels
    weathered = original.copy()
    weathered[10:20, 10:20, 10:12] = False  # a cut that frees a slab piece ...
    weathered[10:20, 10:20, 2:10] = False
    weathered[12:14, 12:14, 4:6] = True  # ... leaving an 8-voxel crumb floating in the hole
    out = drop_fragments(weathered, original, 0.01)
    assert not out[12:14, 12:14, 4:6].any()  # the crumb: 8 of the block's 21,952 voxels
    assert out[33:38, 33:38, 33:38].all()  # the pebble is judged against itself
    assert np.array_equal(out & ~weathered, np.zeros_like(out))
    assert np.array_equal(drop_fragments(weathered, original, 0.0), weathered)
    # copy=False hands back the job's own array where nothing falls, a new one where something does
    assert drop_fragments(original, original, 0.01, copy=False) is original
    assert drop_fragments(original, original, 0.01) is not original
    fallen = drop_fragments(weathered, original, 0.01, copy=False)
    assert fallen is not weathered and np.array_equal(fallen, out)
    with pytest.raises(WeatheringError, match="fraction"):
        drop_fragments(weathered, original, 2.0)
    # against the definition, with the parts' sizes counted label by label, for an original of one part
    # (sized without its labels) and of two
    for whole in (original & ~np.pad(np.ones((5, 5, 5), bool), ((33, 2),) * 3), original):
        labels, count = mo.label_pieces(whole)
        part_size = np.bincount(labels.ravel(), minlength=count + 1)
        for fraction in (0.0003, 0.01, 0.5):
            cut = weathered & whole
            pieces, n = mo.label_pieces(cut)
            size = np.bincount(pieces.ravel(), minlength=n + 1)
            expected = np.zeros_like(cut)
            for k in range(1, n + 1):
                part = labels[pieces == k][0]
                if size[k] >= fraction * part_size[part]:
                    expected |= pieces == k
            assert np.array_equal(drop_fragments(cut, whole, fraction), expected)


class RecordingField:
    """A material field that records what it is asked for and leaves NaN where it was not asked."""

    def __init__(self, m, fill=np.nan):
        self.m, self.fill, self.asked = m, fill, []
        self.grid = types.SimpleNamespace(shape=m.shape)

    def volume(self, *, mask, box):
        full = np.zeros(self.m.shape, bool)
        full[box] = mask
        self.asked.append(full)
        return np.where(mask, self.m[box], np.float32(self.fill))


@pytest.mark.parametrize("iterations", [1, 3])
def test_a_material_field_is_asked_only_for_the_band(small_bell, iterations):
    """The pipeline passes a MaterialField so only the band a mineral decides gets evaluated: asked once per
    iteration for a thin mask, with NaN elsewhere, it must give the voxels the full volume gives."""
    m = blocky_material(small_bell.shape, 6)
    field = RecordingField(m)
    kwargs = dict(seed=4, iterations=iterations, correlation_length=5)
    expected = weather(small_bell, m, THREE, 4, **kwargs)
    np.testing.assert_array_equal(weather(small_bell, field, THREE, 4, **kwargs), expected)
    assert len(field.asked) == iterations
    # THREE draws radii from 2 to 7: exactly the voxels 2 < d <= 7 from the background are asked for
    d2 = mo.squared_distance_to_background(small_bell)
    np.testing.assert_array_equal(field.asked[0], (d2 > 4) & (d2 <= 49))
    assert field.asked[0].sum() < 0.6 * small_bell.sum()
    with pytest.raises(WeatheringError, match="grid"):
        weather(small_bell, RecordingField(m[:-1]), THREE, 4)
    with pytest.raises(WeatheringError, match="NaN"):
        weather(small_bell, RecordingField(np.full_like(m, np.nan)), THREE, 4)
    # a shape too thin for any band: nothing is asked for that needs a value
    sliver = np.zeros((9, 9, 9), bool)
    sliver[4, 2:7, 2:7] = True
    assert not weather(sliver, RecordingField(np.zeros(sliver.shape, np.float32)), THREE, 4).any()


def test_a_real_material_field_weathers_like_its_dense_volume(small_bell):
    grid = Grid((0.1, -0.2, 0.3), 0.05, small_bell.shape)
    field = MaterialField(grid, MaterialSource(kind="grains", scale=0.3), seed=3)
    kwargs = dict(seed=2, iterations=2, correlation_length=4)
    np.testing.assert_array_equal(weather(small_bell, field, THREE, 4, **kwargs),
                                  weather(small_bell, field.volume(), THREE, 4, **kwargs))
