"""Spheroidal and cavernous weathering (Jones et al. 2010): the curvature count against a direct
convolution, the done-when shapes (a cube rounding towards a sphere, a pit deepening faster than a flat
face), durability from the mineral table, reproducibility and refusals."""
import numpy as np
import pytest
from scipy import ndimage
from skimage.measure import marching_cubes, mesh_surface_area

from core.volume import morphology as mo
from core.weathering import tafoni as T
from core.errors import WeatheringError
from core.weathering.tafoni import durability_from_minerals, tafoni
from core.weathering.minerals import Mineral


def sphericity(volume):
    """π^⅓ (6V)^⅔ / A with V and A both from one marching-cubes mesh of the volume blurred by σ = 1 voxel
    (level ½), so the stair-steps of the voxels do not count as area: 1 for a ball, 0.806 for a sharp cube."""
    field = ndimage.gaussian_filter(np.pad(volume, 3).astype(np.float32), 1.0)
    verts, faces, _, _ = marching_cubes(field, 0.5)
    tri = verts[faces]
    v = abs(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()) / 6
    return np.pi ** (1 / 3) * (6 * v) ** (2 / 3) / mesh_surface_area(verts, faces)


@pytest.fixture(scope="module")
def cube():
    a = np.zeros((48, 48, 48), bool)
    a[4:44, 4:44, 4:44] = True
    return a


def test_the_curvature_count_is_the_air_in_the_ball():
    rng = np.random.default_rng(1)
    solid = ndimage.binary_opening(rng.random((26, 23, 21)) < 0.7, iterations=1)
    surface = np.flatnonzero(T._surface(solid))
    for radius in (1.5, 3, 4.5):
        counter = T._BallCounter(solid.shape, radius)
        se = mo.ball(radius)
        r = int(np.abs(se).max())
        kernel = np.zeros((2 * r + 1,) * 3)
        kernel[tuple((se + r).T)] = 1
        stone = ndimage.convolve(solid.astype(float), kernel, mode="constant", cval=0.0)
        air = counter.air_fraction(solid, surface)
        np.testing.assert_array_equal(np.rint((1 - air) * len(se)), stone.reshape(-1)[surface])
        # a flat face: the ball's half above the voxel's own plane
        flat = np.zeros((2 * r + 3,) * 3, bool)
        flat[..., : r + 1] = True
        middle = np.ravel_multi_index((r + 1, r + 1, r), flat.shape)
        c = T._BallCounter(flat.shape, radius).air_fraction(flat, np.array([middle]))
        assert c[0] == pytest.approx(counter.flat_air) and counter.flat_air == np.mean(se[:, 2] > 0)
    assert np.array_equal(T._surface(solid), solid & ~ndimage.binary_erosion(solid, border_value=0))


def test_spheroidal_steps_round_a_cube_towards_a_sphere(cube):
    before = sphericity(cube)
    out = tafoni(cube, 1.0, mode="spheroidal", steps=30, bubble_radius=4)
    assert out.dtype == bool and not (out & ~cube).any()
    assert sphericity(out) > before + 0.03
    assert out.sum() > 0.3 * cube.sum()
    # corners go first: the corner octant loses more than the middle of a face
    lost = cube & ~out
    assert lost[4:12, 4:12, 4:12].sum() > 3 * lost[20:28, 20:28, 4:12].sum()


def test_cavernous_steps_deepen_a_pit_faster_than_a_flat_face():
    a = np.zeros((64, 64, 40), bool)
    a[4:60, 4:60, 4:34] = True
    a[14:22, 14:22, 28:34] = False  # a square pit in the top face, 8 wide and 6 deep
    out = tafoni(a, 1.0, mode="cavernous", steps=30, bubble_radius=4)
    assert not (out & ~a).any()
    lost = a & ~out
    around_pit = lost[10:26, 10:26].sum()
    flat = lost[38:54, 38:54].sum()  # the same footprint on the plain top face
    assert around_pit > 0 and around_pit >= 1.5 * flat
    # spheroidal weathering does the opposite: the pit's rim (convex) goes, its floor stays
    sph = a & ~tafoni(a, 1.0, mode="spheroidal", steps=30, bubble_radius=4)
    assert sph[14:22, 14:22, 22:28].sum() < 0.5 * lost[14:22, 14:22, 22:28].sum()


def test_durability_scales_the_erosion(cube):
    soft = cube & ~tafoni(cube, 0.5, mode="spheroidal", steps=20, bubble_radius=3)
    hard = cube & ~tafoni(cube, 4.0, mode="spheroidal", steps=20, bubble_radius=3)
    assert soft.sum() > 2 * hard.sum()
    assert np.array_equal(tafoni(cube, np.inf, mode="cavernous", steps=10, bubble_radius=3), cube)
    # a volume: the soft half of the cube loses more than the hard half
    d = np.where(np.indices(cube.shape)[0] < 24, 0.5, 4.0).astype(np.float32)
    lost = cube & ~tafoni(cube, d, mode="spheroidal", steps=20, bubble_radius=3)
    assert lost[:24].sum() > 2 * lost[24:].sum()


def test_the_same_seed_gives_the_same_stone_wherever_it_is_cropped(cube):
    kw = dict(mode="cavernous", steps=30, bubble_radius=3)
    one = tafoni(cube, 1.0, seed=3, **kw)
    assert (cube & ~one).sum() > 100
    assert np.array_equal(one, tafoni(cube, 1.0, seed=3, **kw))
    assert not np.array_equal(one, tafoni(cube, 1.0, seed=4, **kw))
    padded = np.pad(cube, ((5, 0), (0, 7), (3, 2)))
    moved = tafoni(padded, 1.0, seed=3, lattice_origin=(-5, 0, -3), **kw)
    assert np.array_equal(moved[5:, :-7, 3:-2], one)
    assert np.array_equal(tafoni(cube, 1.0, seed=3, mode="spheroidal", steps=0, bubble_radius=3), cube)


def test_durability_from_the_mineral_table_and_a_height_curve():
    minerals = [Mineral("hard", 0.0, 0.5, 2.0, 0.5), Mineral("soft", 0.5, 1.0, 6.0, 1.0),]
    material = np.zeros((4, 4, 11), np.float32)
    material[2:] = 0.75
    d = durability_from_minerals(material, minerals)
    # the mean radius 4 over each mineral's own: larger radius, less durable
    assert d.dtype == np.float32
    np.testing.assert_allclose(d[0, 0, 0], 2.0)
    np.testing.assert_allclose(d[3, 3, 3], 4 / 6)
    given = durability_from_minerals(material, minerals, durabilities=[5.0, np.inf])
    assert given[0, 0, 0] == 5 and np.isinf(given[3, 0, 0])
    curve = durability_from_minerals(material, minerals, height_curve=[(0.0, 1.0), (1.0, 3.0)])
    np.testing.assert_allclose(curve[0, 0, :], 2.0 * np.linspace(1, 3, 11), rtol=1e-6)
    # over the stone's height, held flat beyond it
    stone = np.zeros(material.shape, bool)
    stone[..., 3:8] = True
    over = durability_from_minerals(material, minerals, height_curve=[(0.0, 1.0), (1.0, 3.0)], shape=stone)
    np.testing.assert_allclose(over[0, 0, :], 2.0 * np.interp(np.arange(11), [3, 7], [1, 3]), rtol=1e-6)
    zero = [Mineral("never", 0.0, 1.0, 0.0, 0.0)]
    assert np.isinf(durability_from_minerals(material, zero)).all()
    with pytest.raises(WeatheringError, match="one durability per mineral"):
        durability_from_minerals(material, minerals, durabilities=[1.0])
    with pytest.raises(WeatheringError, match="increase"):
        durability_from_minerals(material, minerals, height_curve=[(0.5, 1.0), (0.2, 2.0)])
    with pytest.raises(WeatheringError, match="positive"):
        durability_from_minerals(material, minerals, height_curve=[(0.0, 1.0), (1.0, 0.0)])
    with pytest.raises(WeatheringError, match="covered by no mineral"):
        durability_from_minerals(material + 1, minerals)


@pytest.mark.parametrize("kwargs, message", [
    (dict(mode="hollow"), "mode"),
    (dict(steps=-1), "steps"),
    (dict(steps=1.5), "steps"),
    (dict(bubble_radius=0.5), "bubble radius"),
    (dict(durability=0.0), "durability"),
    (dict(durability=np.nan), "durability"),
    (dict(durability=np.ones((3, 3, 3))), "shape"),
    (dict(durability=-np.ones((8, 8, 8))), "durability"),
    (dict(flat_rate=2.0), "fractions"),
    (dict(jitter=-0.1), "jitter"),
])
def test_bad_tafoni_settings_are_refused(kwargs, message):
    a = np.zeros((8, 8, 8), bool)
    a[2:6, 2:6, 2:6] = True
    args = dict(durability=1.0, mode="spheroidal", steps=3, bubble_radius=2)
    args.update(kwargs)
    durability = args.pop("durability")
    with pytest.raises(WeatheringError, match=message):
        tafoni(a, durability, **args)


@pytest.mark.parametrize("mode", ["spheroidal", "cavernous"])
def test_an_intensity_directs_each_step_and_every_step_is_what_fewer_steps_give(cube, mode):
    kw = dict(mode=mode, steps=20, bubble_radius=3, seed=5)
    full = tafoni(cube, 1.0, **kw)
    assert np.array_equal(tafoni(cube, 1.0, intensity=np.zeros(cube.shape, np.float32), **kw), cube)
    assert np.array_equal(tafoni(cube, 1.0, intensity=np.ones(cube.shape, np.float32), **kw), full)
    # the half x ≥ 24 painted: the other half keeps every voxel (each reads its own nearest surface),
    # the painted half away from the edge wears as without the intensity
    half = np.zeros(cube.shape, np.float32)
    half[24:] = 1.0
    out = tafoni(cube, 1.0, intensity=half, **kw)
    assert not (out & ~cube).any()
    assert np.array_equal(out[:22], cube[:22])
    assert np.array_equal(out[30:], full[30:])
    steps = {}
    tafoni(cube, 1.0, intensity=half, each_step=lambda k, s: steps.__setitem__(k, s.copy()), **kw)
    assert sorted(steps) == list(range(1, 21))
    for k in (1, 7, 20):
        np.testing.assert_array_equal(steps[k], tafoni(cube, 1.0, intensity=half, **{**kw, "steps": k}))
