"""Exposure to rain and wind, and accessibility (issue 13), against analytic shapes: a table whose slab
shelters its base, flat faces and a sphere under n·d, shadows cast along a known direction, slots and
V-grooves of known width."""
import numpy as np
import pytest
from scipy import ndimage

from core.errors import WeatheringError
from core.weathering.exposure import accessibility, accessibility_at, directional_exposure
from core.volume.grid import Grid
from core.material.field import MaterialField
from core.settings import MaterialSource
from core.weathering.minerals import Mineral
from core.weathering.opening import weather

# the table: a base slab, a pillar, a top slab narrower than the base so the base keeps an open rim
BASE = (slice(6, 58), slice(6, 58), slice(4, 12))
PILLAR = (slice(26, 38), slice(26, 38), slice(12, 36))
SLAB = (slice(14, 50), slice(14, 50), slice(36, 44))


def table():
    t = np.zeros((64, 64, 56), bool)
    for part in (BASE, PILLAR, SLAB):
        t[part] = True
    return t


def footprint(x0, x1, y0, y1, shape=(64, 64)):
    m = np.zeros(shape, bool)
    m[x0:x1, y0:y1] = True
    return m


@pytest.fixture(scope="module")
def rain_on_table():
    return directional_exposure(table(), (0, 0, 1))


def test_the_slab_shelters_the_base_and_undersides_stay_dry(rain_on_table):
    e = rain_on_table
    base_top, slab_top, slab_bottom, base_bottom = 11, 43, 36, 4
    # under the slab, away from its edge and from the pillar; the rim, away from the slab's edge
    under = footprint(17, 47, 17, 47) & ~footprint(24, 40, 24, 40)
    rim = footprint(6, 58, 6, 58) & ~footprint(10, 54, 10, 54)
    assert e[..., base_top][under].mean() < 0.5 * e[..., base_top][rim].mean()
    assert e[..., base_top][rim].mean() > 0.6
    tops = np.concatenate([e[..., base_top][rim], e[..., slab_top][footprint(14, 50, 14, 50)]])
    undersides = np.concatenate([e[..., slab_bottom][footprint(14, 50, 14, 50) & ~footprint(26, 38, 26, 38)],
                                 e[..., base_bottom][footprint(6, 58, 6, 58)]])
    assert undersides.mean() < 0.5 * tops.mean()
    assert e[..., slab_top][footprint(20, 44, 20, 44)].min() > 0.95  # open, facing: 1
    assert e.dtype == np.float32 and e.min() >= 0 and e.max() <= 1


@pytest.mark.parametrize("theta, phi", [(0, 0), (30, 0), (60, 0), (45, 120)])
def test_an_open_flat_face_gets_the_cosine_of_the_weather(theta, phi):
    a = np.zeros((80, 80, 40), bool)
    a[8:72, 8:72, 10:26] = True
    t, p = np.radians(theta), np.radians(phi)
    d = (np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t))
    e = directional_exposure(a, d)
    middle = (slice(24, 56), slice(24, 56))
    np.testing.assert_allclose(e[middle + (25,)], np.cos(t), atol=0.03)
    assert e[middle + (10,)].max() == 0  # the underside faces away
    below = directional_exposure(a, (0, 0, -1))
    assert below[middle + (25,)].max() == 0 and below[middle + (10,)].min() > 0.97


def test_a_sphere_follows_n_dot_d_without_stair_steps():
    n, r = 72, 26.0
    c = (n - 1) / 2
    i, j, k = np.indices((n, n, n))
    ball = (i - c) ** 2 + (j - c) ** 2 + (k - c) ** 2 <= r * r
    d = np.array([0.3, -0.2, 1.0])
    d /= np.linalg.norm(d)
    e = directional_exposure(ball, d)
    surface = ball & ~ndimage.binary_erosion(ball)
    p = np.stack([i[surface] - c, j[surface] - c, k[surface] - c], axis=1)
    expected = np.clip(p @ d / np.linalg.norm(p, axis=1), 0, 1)
    err = e[surface] - expected
    assert np.abs(err).mean() < 0.02
    assert np.abs(err[expected > 0.2]).max() < 0.1  # no voxel-sized jumps where the face is lit


def test_an_oblique_wind_casts_the_slab_s_shadow_downwind():
    # Wind and rain from +x and above at 45°: the line from a point on the base top at x crosses the slab
    # (z from 36 to 44) at x + 24.5 to x + 32.5, so x < 25.5 is sheltered across the slab's width and the
    # base beyond the pillar's shadow (x ≥ 38) is open, facing the weather at 45°.
    e = directional_exposure(table(), (1, 0, 1))
    top = e[..., 11]
    sheltered = footprint(8, 20, 18, 46)
    open_ = footprint(42, 56, 16, 48)
    assert top[sheltered].max() < 0.15
    np.testing.assert_allclose(top[open_].mean(), np.sqrt(0.5), atol=0.08)
    assert top[open_].min() > 0.5


def test_the_exposure_turns_with_the_shape():
    t = table()
    d = np.array([0.4, -0.3, 1.0])
    e = directional_exposure(t, d)
    swapped = directional_exposure(t.transpose(1, 0, 2), d[[1, 0, 2]])
    np.testing.assert_allclose(swapped.transpose(1, 0, 2), e, atol=1e-5)
    lying = directional_exposure(t.transpose(2, 0, 1), d[[2, 0, 1]])  # the scan now runs along axis 0
    np.testing.assert_allclose(lying.transpose(1, 2, 0), e, atol=1e-5)
    mirrored = directional_exposure(t[::-1], d * (-1, 1, 1))
    np.testing.assert_allclose(mirrored[::-1], e, atol=1e-5)


def test_a_stone_at_the_array_s_edge_is_exposed_as_with_room_around_it():
    # beyond the array is open air: cropping the air away changes nothing
    t = table()
    roomy = np.pad(t, 12)
    d = (0.3, 0.5, 1.0)
    tight = directional_exposure(t[6:58, 6:58, 4:44], d)
    np.testing.assert_allclose(tight, directional_exposure(roomy, d)[18:70, 18:70, 16:56], atol=1e-6)
    assert tight[..., -1].max() > 0.9  # the slab's top, in the last slice


@pytest.mark.parametrize("kwargs, message", [
    (dict(direction=(0, 0, 0)), "0, 0, 0"),
    (dict(direction=(0, 1)), "three"),
    (dict(direction=(np.nan, 0, 1)), "finite"),
    (dict(direction="up"), "three"),
    (dict(direction=(0, 0, 1), smoothing=0), "smoothing"),
    (dict(direction=(0, 0, 1), shelter=-1), "shelter"),
])
def test_bad_exposure_settings_are_refused(kwargs, message):
    with pytest.raises(WeatheringError, match=message):
        directional_exposure(table(), **kwargs)


def test_an_empty_shape_is_exposed_nowhere():
    e = directional_exposure(np.zeros((8, 9, 10), bool), (0, 0, 1))
    assert e.shape == (8, 9, 10) and e.dtype == np.float32 and not e.any()


def test_rain_from_above_wears_the_top_of_a_grained_cube_first():
    a = np.zeros((56, 56, 56), bool)
    a[8:48, 8:48, 8:48] = True
    grid = Grid((0.0, 0.0, 0.0), 1.0, a.shape)
    material = MaterialField(grid, MaterialSource(kind="grains", scale=5.0), seed=4).volume()
    minerals = [Mineral("hard", 0.0, 0.4, 3.0, 1.0), Mineral("mid", 0.4, 0.75, 4.0, 1.0),
                Mineral("soft", 0.75, 1.0, 6.0, 1.5)]
    rain = directional_exposure(a, (0, 0, 1))
    out = weather(a, material, minerals, 4, seed=1, correlation_length=5, intensity=rain)
    lost = a & ~out
    top, bottom = lost[..., 28:].sum(), lost[..., :28].sum()
    assert top > 100 and top >= 2 * bottom
    unmasked = a & ~weather(a, material, minerals, 4, seed=1, correlation_length=5)
    assert unmasked[..., 28:].sum() < 1.5 * unmasked[..., :28].sum()  # the cube alone wears evenly


# ------------------------------------------------------------------------------------------ accessibility

def air_next_to(stone):
    return ~stone & ndimage.binary_dilation(stone)


def test_an_open_face_is_accessible_to_the_largest_probe():
    a = np.zeros((48, 48, 40), bool)
    a[4:44, 4:44, 4:20] = True
    acc = accessibility(a, max_radius=10)
    assert np.all(acc[10:38, 10:38, 20] == 10)
    assert not acc[a].any() and not acc[:, :, 30].any()  # stone, and air far from it, carry nothing


@pytest.mark.parametrize("gap", [6, 9])
def test_a_slot_takes_a_ball_of_half_its_width(gap):
    a = np.zeros((64, 64, 20 + gap), bool)
    a[:, :, :10] = True
    a[:, :, 10 + gap:] = True
    acc = accessibility(a, max_radius=16)
    middle = (slice(20, 44), slice(20, 44))
    for z in (10, 9 + gap):  # air next to the floor and next to the ceiling
        np.testing.assert_allclose(acc[middle + (z,)], gap / 2, atol=0.3)


@pytest.mark.parametrize("half_angle", [30, 45])
def test_a_v_groove_takes_balls_growing_with_the_height_above_its_apex(half_angle):
    # Air where z > apex + |x - cx| / tan(α) (voxel centres); the largest ball tangent to a face at
    # distance s from the apex along it fits the wedge with radius s · tan(α), measured to the plane of
    # the stone's centres: half a voxel less to the voxels' surface, as the slot's g / 2 is measured.
    tan = np.tan(np.radians(half_angle))
    n, cx, apex = 72, 35.5, 6.0
    i, _, k = np.indices((n, 24, 64))
    stone = k <= apex + np.abs(i - cx) / tan
    acc = accessibility(stone, max_radius=14)
    # faces: the plane through the apex line at angle α from the vertical; s along it for each air voxel
    air = air_next_to(stone) & (np.abs(np.indices(stone.shape)[1] - 12) < 6)
    x, z = np.abs(i[air] - cx), k[air] - apex
    normal = np.array([1.0, -tan]) / np.hypot(1.0, tan)  # out of the face x = z·tan α, into the groove
    depth = x * normal[0] + z * normal[1]  # signed distance of the voxel from the face (negative: air side)
    s = (x * tan + z) / np.hypot(1.0, tan)  # the foot of the voxel along the face
    expected = s * tan - 0.5
    value = acc[air]
    use = (expected > 2) & (expected < 11) & (depth < 0)
    assert use.sum() > 100
    assert np.abs(value[use] - expected[use]).mean() < 0.25
    assert np.abs(value[use] - expected[use]).max() < 0.6


def test_accessibility_at_mesh_vertices_is_in_world_units():
    from core.volume.meshing import mesh_volume

    gap, h = 8, 0.05
    a = np.zeros((48, 48, 28 + gap), bool)
    a[4:44, 4:44, 4:14] = True
    a[4:44, 4:44, 14 + gap:24 + gap] = True
    a[20:28, 20:28, 14:14 + gap] = True  # a post keeps it one piece
    grid = Grid((1.0, -2.0, 0.5), h, a.shape)
    acc = accessibility(a, max_radius=12)
    vertices, _ = mesh_volume(a, grid, smoothing=1.0)
    values = accessibility_at(vertices, acc, grid)
    u = (vertices - np.asarray(grid.origin)) / h
    in_slot = ((np.abs(u[:, 2] - 13.5) < 0.6) | (np.abs(u[:, 2] - (13.5 + gap + 1)) < 0.6)) \
        & (np.abs(u[:, 0] - 24) < 12) & (np.abs(u[:, 1] - 24) < 12) \
        & ((np.abs(u[:, 0] - 23.5) > 8) | (np.abs(u[:, 1] - 23.5) > 8))
    assert in_slot.sum() > 100
    np.testing.assert_allclose(values[in_slot], gap / 2 * h, atol=0.5 * h)
    on_top = u[:, 2] > 24 + gap - 0.5 + 0.3
    assert np.all(values[on_top & (np.abs(u[:, 0] - 24) < 14) & (np.abs(u[:, 1] - 24) < 14)] == pytest.approx(12 * h))
    assert values.dtype == np.float32 and values.min() > 0


def test_bad_accessibility_input_is_refused():
    a = np.zeros((8, 8, 8), bool)
    a[2:6, 2:6, 2:6] = True
    with pytest.raises(WeatheringError, match="max radius"):
        accessibility(a, max_radius=0)
    with pytest.raises(WeatheringError, match="grid"):
        accessibility_at(np.zeros((1, 3)), np.zeros((8, 8, 8), np.float32), Grid((0, 0, 0), 1.0, (8, 8, 9)))
    with pytest.raises(WeatheringError, match=r"\(n, 3\)"):
        accessibility_at(np.zeros((3,)), np.zeros((8, 8, 8), np.float32), Grid((0, 0, 0), 1.0, (8, 8, 8)))
