"""Directable weathering through the pipeline (issue 13): a per-vertex mask, exposure to rain and wind, the
spheroidal and cavernous modes and the accessibility attribute, as the operator and the file command get them."""
from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from core.job.process import WeatherJob
from core.job.run import weather_mesh
from core.settings import ACCESSIBILITY_VOXELS, MaterialSource, WeatherSettings, check_settings, settings_from_dict
from core.errors import WeatheringError

SETTINGS = WeatherSettings(resolution=48, radius=3.0, seed=2, smoothing=0.7,
                                    material=MaterialSource("grains", scale=0.15))


@pytest.fixture(scope="module")
def sphere():
    m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    return np.asarray(m.vertices), np.asarray(m.faces)


@pytest.fixture(scope="module")
def block():
    m = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    m = m.subdivide().subdivide()  # vertices to paint on
    return np.asarray(m.vertices), np.asarray(m.faces)


def same(a, b):
    for name in ("vertices", "faces", "mineral_index", "depth"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def eaten(result, where):
    """Mean weathering depth of the result's vertices where `where(vertices)` holds."""
    pick = where(result.vertices)
    assert pick.sum() > 50
    return float(result.depth[pick].mean())


def test_a_full_mask_changes_nothing_and_one_that_spares_everything_is_refused(sphere):
    v, f = sphere
    plain = weather_mesh(v, f, SETTINGS)
    assert plain.stats["voxels_after"] < plain.stats["voxels_before"]
    same(weather_mesh(v, f, SETTINGS, point_mask=np.ones(len(v))), plain)
    same(weather_mesh(v, f, dataclasses.replace(SETTINGS, invert_mask=True), point_mask=np.zeros(len(v))), plain)
    # A mask that would weather nothing is a group made and never painted: refused, not run to give the
    # stone back unchanged. One vertex painted a little is a request.
    with pytest.raises(WeatheringError, match="the mask is 0 on every vertex, so nothing would weather"):
        weather_mesh(v, f, SETTINGS, point_mask=np.zeros(len(v)))
    with pytest.raises(WeatheringError, match="the mask is 1 on every vertex and Invert Mask is on"):
        weather_mesh(v, f, dataclasses.replace(SETTINGS, invert_mask=True), point_mask=np.ones(len(v)))
    speck = np.zeros(len(v), np.float32)
    speck[0] = 0.01
    assert weather_mesh(v, f, SETTINGS, point_mask=speck).stats["voxels_after"] > 0


@pytest.mark.parametrize("invert", [False, True])
def test_only_the_painted_half_weathers(sphere, invert):
    v, f = sphere
    mask = (v[:, 2] > 0).astype(np.float32)  # the top half painted
    out = weather_mesh(v, f, dataclasses.replace(SETTINGS, invert_mask=invert), point_mask=mask)
    plain = weather_mesh(v, f, SETTINGS)
    painted, spared = (lambda p: p[:, 2] > 0.3), (lambda p: p[:, 2] < -0.3)
    if invert:
        painted, spared = spared, painted
    # the spared half keeps its surface (a voxel's reach of the mask's edge aside); the painted half is
    # eaten as deep as without a mask
    assert eaten(out, spared) < 0.05 * eaten(plain, spared)
    assert eaten(out, painted) == pytest.approx(eaten(plain, painted), rel=0.15)


def test_rain_from_above_eats_the_top_and_wind_from_below_the_bottom(block):
    v, f = block
    top, bottom = (lambda p: p[:, 2] > 0.5), (lambda p: p[:, 2] < -0.5)
    rain = weather_mesh(v, f, dataclasses.replace(SETTINGS, exposure_strength=1.0))
    assert eaten(rain, top) >= 2 * eaten(rain, bottom)
    up = weather_mesh(v, f, dataclasses.replace(SETTINGS, exposure_strength=1.0,
                                                         exposure_direction=(0.0, 0.0, -2.0)))
    assert eaten(up, bottom) >= 2 * eaten(up, top)
    # half strength lies between none and full
    half = weather_mesh(v, f, dataclasses.replace(SETTINGS, exposure_strength=0.5))
    plain = weather_mesh(v, f, SETTINGS)
    assert eaten(rain, bottom) < eaten(half, bottom) < eaten(plain, bottom)


@pytest.mark.parametrize("mode", ["spheroidal", "cavernous"])
def test_the_tafoni_modes_take_the_mask_too(block, mode):
    v, f = block
    settings = dataclasses.replace(SETTINGS, mode=mode, steps=30, bubble_radius=3.0)
    out = weather_mesh(v, f, settings)
    assert out.stats["voxels_after"] < out.stats["voxels_before"]
    half = weather_mesh(v, f, settings, point_mask=(v[:, 0] > 0).astype(np.float32))
    assert eaten(half, lambda p: p[:, 0] < -0.5) < 0.05 * eaten(out, lambda p: p[:, 0] < -0.5)
    assert eaten(half, lambda p: p[:, 0] > 0.5) == pytest.approx(eaten(out, lambda p: p[:, 0] > 0.5), rel=0.15)


def test_accessibility_is_in_world_units_and_only_when_asked(block):
    v, f = block
    assert weather_mesh(v, f, dataclasses.replace(SETTINGS, radius=0)).accessibility is None
    out = weather_mesh(v, f, dataclasses.replace(SETTINGS, radius=0, accessibility=True))
    h = out.stats["voxel_size"]
    assert out.accessibility.shape == (len(out.vertices),)
    # the middle of an open face is as open as the probe goes
    face_middle = (np.abs(out.vertices[:, 2]) > 0.95) & (np.abs(out.vertices[:, :2]) < 0.5).all(axis=1)
    np.testing.assert_allclose(out.accessibility[face_middle], ACCESSIBILITY_VOXELS * h, rtol=0.05)


def test_a_mask_reaches_a_job_in_a_child_process(sphere):
    v, f = sphere
    mask = (v[:, 0] > 0).astype(np.float32)
    job = WeatherJob([SimpleNamespace(name="ball", vertices=v, triangles=f, point_mask=mask)], SETTINGS)
    job.start()
    assert job.wait(timeout=120) and job.error is None
    same(job.results[0], weather_mesh(v, f, SETTINGS, point_mask=mask))


@pytest.mark.parametrize("change, message", [
    ({"exposure_strength": 1.5}, "exposure strength must be a number from 0 to 1"),
    ({"exposure_strength": 1.0, "exposure_direction": (0.0, 0.0, 0.0)}, r"direction is \(0, 0, 0\)"),
    ({"mode": "sandblast"}, "mode must be one of"),
    ({"mode": "cavernous", "bubble_radius": 0.5}, "bubble radius"),
    ({"mode": "spheroidal", "iterations": 3, "keep_steps": True}, "aging sequence follows iterations"),
])
def test_settings_that_cannot_work_are_refused_before_any_voxel(change, message):
    with pytest.raises(WeatheringError, match=message):
        check_settings(dataclasses.replace(SETTINGS, **change))


@pytest.mark.parametrize("mask, message", [
    (np.zeros(5), "one number per vertex"),
    ("grey", "one number per vertex"),
    (np.full(642, np.nan), "NaN"),
])
def test_a_mask_that_does_not_fit_is_refused(sphere, mask, message):
    v, f = sphere
    with pytest.raises(WeatheringError, match=message):
        weather_mesh(v, f, SETTINGS, point_mask=mask)


def test_the_settings_survive_the_trip_to_a_child_process():
    settings = dataclasses.replace(SETTINGS, mode="cavernous", exposure_direction=(1.0, 0.0, 0.5),
                                   exposure_strength=0.4, invert_mask=True, accessibility=True)
    assert settings_from_dict(dataclasses.asdict(settings)) == settings
