"""core.memory's budget and where it comes from, and the plan a budget picks (issue 19, item 13)."""
import numpy as np
import pytest
import trimesh

import core
from core.job import memory
from core.job.costs import FIXED_BYTES
from core.job.plan import estimate_tiled
from core.volume.voxelise import grid_for

MIB = memory.MIB


@pytest.fixture(autouse=True)
def no_variable(monkeypatch):
    monkeypatch.delenv(memory.LIMIT_ENV, raising=False)


@pytest.mark.parametrize("variable, preference, available, budget, source", [
    (None, 0, 100 * MIB, 100 * MIB, memory.FROM_AVAILABLE),
    (None, 50, 100 * MIB, 50 * MIB, memory.FROM_PREFERENCE),
    (None, 500, 100 * MIB, 100 * MIB, memory.FROM_AVAILABLE),  # the preference never promises more
    (None, 50, None, 50 * MIB, memory.FROM_PREFERENCE),  # the platform cannot say: trust the preference
    (None, 0, None, None, None),
    (str(300 * MIB), 50, 100 * MIB, 300 * MIB, memory.FROM_VARIABLE),  # it wins outright
    ("inf", 50, 100 * MIB, None, None),
    ("lots", 50, 100 * MIB, 50 * MIB, memory.FROM_PREFERENCE),  # not a number: ignored
])
def test_the_budget_says_what_set_it(monkeypatch, variable, preference, available, budget, source):
    if variable is not None:
        monkeypatch.setenv(memory.LIMIT_ENV, variable)
    assert memory.memory_limit(preference, available) == budget
    assert memory.limit_source(preference, available) == source


@pytest.mark.parametrize("source, words", [
    (memory.FROM_VARIABLE, "but the STONE_WEATHERING_MEMORY_LIMIT variable allows only 63.9 MiB; lower the "
                           "resolution, or raise STONE_WEATHERING_MEMORY_LIMIT"),
    (memory.FROM_PREFERENCE, "but the add-on's Memory Limit preference allows only 63.9 MiB; lower the resolution, "
                             "or raise Memory Limit (Preferences ▸ Add-ons ▸ Stone Weathering)"),
    (memory.FROM_AVAILABLE, "but only 63.9 MiB is available now; lower the resolution, or close other programs"),
])
def test_a_refusal_names_the_source_of_the_budget(source, words):
    limit = int(63.9 * MIB)
    text = memory.over_budget(int(84.6 * MIB), limit, source, " (grid 26×26×26)")
    assert text == "would need about 84.6 MiB (grid 26×26×26) " + words


def test_a_budget_neither_plan_fits_quotes_and_runs_the_smaller():
    """Under a budget below the fixed part a small job fits neither dense nor in tiles, whose halos and
    machinery need more: the estimate (what the refusal and the panel quote) is the dense one, and the
    job, run anyway (a caller that does not check), runs dense too, not in tiles."""
    box = trimesh.creation.box((2.0, 2.0, 2.0))
    settings = core.WeatherSettings(resolution=24, radius=1.5)
    lower, upper = core.face_bounds(box.vertices, box.faces)
    budget = FIXED_BYTES - 4 * MIB
    dense = core.estimate(lower, upper, settings, budget=2**40)
    tiled = estimate_tiled(grid_for(lower, upper, dense.voxel_size, 0), settings, budget=budget)
    assert budget < dense.peak_bytes < tiled.peak_bytes
    assert core.estimate(lower, upper, settings, budget=budget) == dense
    out = core.weather_mesh(box.vertices, box.faces, settings, memory_budget=budget)
    assert "tiles" not in out.stats and len(out.faces) > 0
    # An explicit tile size is what the caller asked for: tiles, and their figures.
    sized = core.WeatherSettings(resolution=24, radius=1.5, tile_size=16)
    assert core.estimate(lower, upper, sized, budget=budget).peak_bytes > dense.peak_bytes


def test_a_masked_job_is_estimated_dense_as_it_runs():
    box = trimesh.creation.box((2.0, 2.0, 2.0))
    settings = core.WeatherSettings(resolution=128, radius=1.5)
    lower, upper = core.face_bounds(box.vertices, box.faces)
    dense = core.estimate(lower, upper, settings, budget=2**40)
    budget = dense.peak_bytes - 1
    assert core.estimate(lower, upper, settings, budget=budget).peak_bytes <= budget  # tiles, unmasked
    assert core.estimate(lower, upper, settings, budget=budget, directed=True) == dense
    assert np.prod(dense.grid_shape) > 128 ** 3


def test_a_band_job_is_estimated_on_the_band_and_kept_whole_where_it_fits():
    """A grid the band engine weathers (BAND_FROM voxels and more) is estimated at the band's bytes per voxel,
    so a budget between the band's figure and the dense engine's keeps it whole (it ran in tiles before);
    what the band cannot weather alone (a mask) or what adds whole-grid arrays (accessibility) keeps the
    dense figure. Run under such a budget, the job runs whole on the band engine."""
    from core.job.costs import BAND_BYTES_PER_VOXEL, BYTES_PER_VOXEL
    from core.job.plan import BAND_FROM, weathering_engine

    sphere = trimesh.creation.icosphere(4, 1.0)
    settings = core.WeatherSettings(resolution=176, radius=3)
    lower, upper = core.face_bounds(sphere.vertices, sphere.faces)
    whole = core.estimate(lower, upper, settings, budget=2**40)
    voxels = int(np.prod(whole.grid_shape))
    assert voxels >= BAND_FROM and weathering_engine(whole.grid_shape, settings) == "band"
    assert BAND_BYTES_PER_VOXEL * voxels < whole.peak_bytes < BYTES_PER_VOXEL * voxels
    masked = core.estimate(lower, upper, settings, budget=2**40, directed=True)
    assert masked.peak_bytes > BYTES_PER_VOXEL * voxels
    reach = core.WeatherSettings(resolution=176, radius=3, accessibility=True)
    assert core.estimate(lower, upper, reach, budget=2**40).peak_bytes == masked.peak_bytes
    budget = whole.peak_bytes + MIB  # below the dense engine's figure
    assert core.estimate(lower, upper, settings, budget=budget) == whole
    assert core.estimate(lower, upper, settings, budget=whole.peak_bytes - MIB).peak_bytes < whole.peak_bytes
    out = core.weather_mesh(sphere.vertices, sphere.faces, settings, memory_budget=budget)
    assert "tiles" not in out.stats and out.stats["engine"] == "band"
