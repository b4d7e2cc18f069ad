"""The aging sequence's core: one weathering pass hands back every step, each what that many iterations give."""
from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from core.job.process import WeatherJob
from core.job.run import estimate, weather_mesh
from core.job.units import face_bounds
from core.settings import MaterialSource, WeatherSettings
from core.weathering.minerals import Mineral
from core.weathering.opening import weather

SETTINGS = WeatherSettings(resolution=36, radius=2.5, iterations=3, seed=4, smoothing=0.7,
                                    material=MaterialSource("grains", scale=0.25))


@pytest.fixture(scope="module")
def box():
    m = trimesh.creation.box(extents=(2.0, 1.5, 1.0))
    return np.asarray(m.vertices), np.asarray(m.faces)


def same(a, b):
    for name in ("vertices", "faces", "mineral_index", "colours", "depth"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_each_step_equals_a_run_with_that_many_iterations(box):
    v, f = box
    seen = []
    out = weather_mesh(v, f, dataclasses.replace(SETTINGS, keep_steps=True),
                                progress=lambda fraction, message: seen.append(fraction))
    assert len(out.steps) == 2 and all(s.steps == () for s in out.steps)
    for k, step in enumerate((*out.steps, out), start=1):
        same(step, weather_mesh(v, f, dataclasses.replace(SETTINGS, iterations=k)))
    # The stone only loses voxels from step to step, and the steps differ.
    after = [s.stats["voxels_after"] for s in (*out.steps, out)]
    assert after[0] > after[1] > after[2]
    assert seen == sorted(seen) and seen[-1] == 1.0


def test_no_steps_unless_asked_and_none_for_one_iteration(box):
    v, f = box
    assert weather_mesh(v, f, SETTINGS).steps == ()
    assert weather_mesh(v, f, dataclasses.replace(SETTINGS, iterations=1, keep_steps=True)).steps == ()


def test_without_erosion_every_step_is_the_remeshed_original(box):
    v, f = box
    out = weather_mesh(v, f, dataclasses.replace(SETTINGS, radius=0, keep_steps=True))
    assert len(out.steps) == 2
    for step in out.steps:
        same(step, out)


def test_steps_come_back_from_a_child_process(box):
    v, f = box
    settings = dataclasses.replace(SETTINGS, iterations=2, keep_steps=True)
    job = WeatherJob([SimpleNamespace(name="box", vertices=v, triangles=f)], settings)
    job.start()
    assert job.wait(timeout=120) and job.error is None
    (result,) = job.results
    want = weather_mesh(v, f, settings)
    same(result, want)
    same(result.steps[0], want.steps[0])


def test_the_estimate_counts_the_kept_steps(box):
    """Each step the job hands back is kept as its stone's bits (np.packbits) until it is meshed: the
    estimate grows by that much for the steps the job really returns, on the job's real grid (within a
    byte per step: the estimate rounds the bits down once, packbits each step up). The peak memory of a job that keeps steps is measured against its
    estimate in test_memory_estimate.py."""
    v, f = box
    settings = dataclasses.replace(SETTINGS, keep_steps=True)
    out = weather_mesh(v, f, settings)
    lower, upper = face_bounds(v, f)
    plain, kept = estimate(lower, upper, SETTINGS), estimate(lower, upper, settings)
    assert kept.grid_shape == plain.grid_shape == out.stats["grid_shape"]
    bits = sum(np.packbits(np.zeros(s.stats["grid_shape"], bool)).nbytes for s in out.steps)
    assert len(out.steps) == SETTINGS.iterations - 1 and bits > 0
    assert 0 <= bits - (kept.peak_bytes - plain.peak_bytes) <= len(out.steps)


def block_and_minerals(seed):
    """A block in a 30³ volume, a random material for it and two minerals."""
    shape = np.zeros((30, 30, 30), dtype=bool)
    shape[4:26, 4:26, 4:26] = True
    material = np.random.default_rng(seed).random(shape.shape).astype(np.float32)
    return shape, material, [Mineral("a", 0.0, 0.5, 2.0, 0.8), Mineral("b", 0.5, 1.0, 3.0, 0.8)]


def test_every_step_of_weather_is_what_fewer_iterations_give():
    shape, material, minerals = block_and_minerals(0)
    steps = {}
    weather(shape, material, minerals, 2.5, seed=1, iterations=3, each_step=lambda k, s: steps.__setitem__(k, s.copy()))
    for k in (1, 2, 3):
        np.testing.assert_array_equal(steps[k], weather(shape, material, minerals, 2.5, seed=1, iterations=k))


def test_every_step_of_a_directed_weather_is_what_fewer_iterations_give():
    shape, material, minerals = block_and_minerals(1)
    # a ramp along x: none, part and full weathering on one stone
    intensity = np.broadcast_to(np.clip(np.linspace(-0.3, 1.3, 30), 0, 1)[:, None, None], shape.shape)
    steps = {}
    weather(shape, material, minerals, 2.5, seed=2, iterations=3, intensity=intensity,
            each_step=lambda k, s: steps.__setitem__(k, s.copy()))
    assert sorted(steps) == [1, 2, 3]
    for k in (1, 2, 3):
        np.testing.assert_array_equal(steps[k], weather(shape, material, minerals, 2.5, seed=2, iterations=k,
                                                        intensity=intensity))
    assert steps[1].sum() > steps[2].sum() > steps[3].sum()
