"""Joint sets (issue 24): planes written out here, world-space determinism, and blocks opening along them."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from core.errors import WeatheringError
from core.material.field import MaterialField
from core.material.joints import joint_mask
from core.settings import JointSet, MaterialSource, WeatherSettings, check_settings, settings_from_dict
from core.volume.grid import Grid
from core.weathering.minerals import Mineral
from core.weathering.opening import weather

H = 0.05


def field(source, shape=(40, 40, 40), origin=(0.0, 0.0, 0.0), seed=3):
    return MaterialField(Grid(origin, H, shape), source, seed=seed)


def test_jitter_free_joints_are_the_planes_written_out():
    src = MaterialSource("grains", scale=0.3, joints=(JointSet((0, 0, 1), spacing=0.5, jitter=0.0, width=0.11),),
                         joint_value=0.97)
    v = field(src).volume()
    z = np.arange(40) * H
    # within 0.055 of a multiple of 0.5
    planes = np.abs(z - 0.5 * np.round(z / 0.5)) < 0.055
    assert np.all(v[:, :, planes] == np.float32(0.97))
    plain = field(dataclasses.replace(src, joints=())).volume()
    np.testing.assert_array_equal(v[:, :, ~planes], plain[:, :, ~planes])


def test_each_joint_is_shifted_by_at_most_half_the_jitter_and_the_sets_cross():
    sets = (JointSet((1, 0, 0), 0.4, 0.5, 0.06, seed=1), JointSet((0, 1, 1), 0.3, 0.2, 0.06, seed=2))
    src = MaterialSource("grains", scale=0.3, joints=sets)
    v = field(src, shape=(64, 48, 48)).volume()
    x = np.arange(64) * H
    hit = (v == np.float32(0.95)).reshape(64, -1)
    # along x the first set's joints: columns of x fully jointed, each within spacing·jitter/2 of its plane
    full = np.flatnonzero(hit.all(axis=1))
    assert len(full) >= 5
    centres = [np.mean(run) for run in np.split(x[full], np.flatnonzero(np.diff(full) > 1) + 1)]
    off = np.array(centres) / 0.4 - np.round(np.array(centres) / 0.4)
    assert np.all(np.abs(off) <= 0.25 + 0.06 / 0.4)
    assert np.ptp(off) > 0.02  # not evenly spaced
    # the second set is there too (oblique planes through every x)
    assert hit[~hit.all(axis=1)].any(axis=1).all()


def test_joints_are_deterministic_world_space_and_the_same_on_points():
    src = MaterialSource("strata", scale=0.2, joints=(JointSet((1, 1, 0), 0.35, 0.4, 0.07, 5),))
    big = field(src, shape=(40, 40, 40)).volume()
    shifted = field(src, shape=(20, 20, 20), origin=(10 * H, 15 * H, 5 * H)).volume()
    np.testing.assert_array_equal(shifted, big[10:30, 15:35, 5:25])
    idx = np.argwhere(np.ones((40, 40, 40), bool))[::7]
    np.testing.assert_array_equal(field(src).at(idx), big[tuple(idx.T)])
    other = field(src, seed=4).volume()
    assert not np.array_equal(other == 0.95, big == 0.95)
    points = idx * H
    assert np.array_equal(joint_mask(points, [(np.array([1, 1, 0]) / np.sqrt(2), 0.35, 0.4, 0.07, 5)], 3),
                          big[tuple(idx.T)] == np.float32(0.95))


def test_blocks_open_along_the_joints():
    """A cube of hard stone with three orthogonal joint sets: the weathering cuts grooves along them."""
    n = 48
    sets = tuple(JointSet(nrm, 0.6, 0.0, 0.2) for nrm in ((1, 0, 0), (0, 1, 0), (0, 0, 1)))
    src = MaterialSource("grains", scale=0.3, joints=sets, joint_value=0.95)
    a = np.zeros((n, n, n), bool)
    a[4:44, 4:44, 4:44] = True
    m = field(src, shape=(n, n, n)).volume()
    m = np.where(m == np.float32(0.95), m, np.float32(0.2))  # one hard mineral but for the joints
    minerals = [Mineral("hard", 0.0, 0.8, 1.0, 0.0), Mineral("joint", 0.8, 1.0001, 5.0, 0.0)]
    # (a joint only opens where it is wider than the dilation's two radii: E = ball(1) here, joints 3 voxels)
    w = weather(a, m, minerals, 1.0)
    top = 43
    depth = top - np.array([[np.flatnonzero(w[i, j]).max() if w[i, j].any() else 0 for j in range(n)]
                            for i in range(n)])
    x = np.arange(n) * H
    on = np.abs(x - 0.6 * np.round(x / 0.6)) < 0.03  # the joints' middle voxels
    inner = (x > 8 * H) & (x < 40 * H)
    along = depth[np.ix_(on & inner, ~on & inner)].mean()
    off = np.abs(x - 0.6 * np.round(x / 0.6)) > 0.15  # the blocks, clear of the joints
    block = depth[np.ix_(off & inner, off & inner)]
    assert along >= 2, along
    assert along > 3 * max(block.mean(), 0.3), (along, block.mean())


def test_bad_joint_sets_are_refused():
    for bad, message in ((JointSet(spacing=0.0), "spacing"), (JointSet(jitter=1.0), "jitter"),
                         (JointSet(width=0.6, spacing=0.5), "width"), (JointSet(normal=(0, 0, 0)), "normal")):
        with pytest.raises(WeatheringError, match=message):
            check_settings(WeatherSettings(material=MaterialSource(joints=(bad,))))
    with pytest.raises(WeatheringError, match="at most 3"):
        check_settings(WeatherSettings(material=MaterialSource(joints=(JointSet(),) * 4)))
    with pytest.raises(WeatheringError, match="raise the resolution"):
        field(MaterialSource(joints=(JointSet(spacing=0.04, width=0.01),)))


def test_joints_thinner_than_a_voxel_are_one_voxel_wide():
    thin = MaterialSource("grains", 0.3, joints=(JointSet((0, 0, 1), 0.5, 0.0, 0.001),))
    v = field(thin).volume()
    layers = np.flatnonzero((v == np.float32(0.95)).all(axis=(0, 1)))
    z = layers * H
    # every joint plane (z = 0, 0.5, 1.0, 1.5) shows, as one voxel layer (two where a plane falls midway)
    assert set(np.round(z / 0.5).astype(int)) == {0, 1, 2, 3}
    assert len(layers) <= 8


def test_settings_with_joints_survive_plain_data():
    s = WeatherSettings(material=MaterialSource(joints=(JointSet((0, 1, 0), 0.4, 0.1, 0.05, 2),)), anisotropy=2.0,
                        bedding=(0, 1, 0), runoff=0.3)
    assert settings_from_dict(dataclasses.asdict(s)) == s


def test_the_panels_joint_sets_cross_at_right_angles_and_the_third_follows_the_bedding():
    from core.settings import standard_joints

    assert standard_joints(0) == ()
    sets = standard_joints(3, strike=30.0, spacing=0.4, width=0.05, jitter=0.2, bedding=(0, 0, 2))
    n = np.array([s.normal for s in sets])
    np.testing.assert_allclose(n @ n.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(n[0], (np.cos(np.radians(30)), np.sin(np.radians(30)), 0), atol=1e-12)
    np.testing.assert_allclose(n[2], (0, 0, 1), atol=1e-12)
    assert {s.seed for s in sets} == {1, 2, 3} and all(s.spacing == 0.4 and s.width == 0.05 for s in sets)
    tilted = standard_joints(2, bedding=(1, 0, 1))
    for s in tilted:  # across the bedding
        assert abs(np.dot(s.normal, (1 / np.sqrt(2), 0, 1 / np.sqrt(2)))) < 1e-12
    with pytest.raises(WeatheringError, match="0 to 3"):
        standard_joints(4)
