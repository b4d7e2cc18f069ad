"""Rain that runs (issue 24): flow accumulation on the surface voxels against conservation, symmetry and the
drip line, and the runoff's place in the weathering intensity."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from core.errors import WeatheringError
from core.job.run import weather_mesh
from core.settings import MaterialSource, MineralSpec, WeatherSettings, check_settings
from core.volume.grid import Grid
from core.volume.morphology import squared_distance_to_background
from core.weathering.directing import directing_intensity
from core.weathering.exposure import directional_exposure
from core.weathering.runoff import RILL_SPREAD, runoff_wetness, surface_flow


def top_voxels(a):
    """Stone voxels with air straight above: where rain from above lands."""
    above = np.zeros_like(a)
    above[:, :, :-1] = a[:, :, 1:]
    return a & ~above


def test_flow_on_an_inclined_plane_grows_linearly_with_the_rain_upstream():
    x, y, z = np.indices((64, 20, 48))
    a = (x >= 4) & (x < 60) & (y >= 2) & (y < 18) & (z >= 2) & (z <= 40 - 0.5 * (x - 4))
    flow = surface_flow(a)  # rain from above, from the exposure
    rain = np.where(top_voxels(a), directional_exposure(a, (0, 0, 1)), 0)  # what lands on the plane
    ym = 10
    cols = range(10, 54)  # away from the crest and the foot
    tops = [np.flatnonzero(a[i, ym]).max() for i in range(4, 60)]
    carried = np.array([flow[i, ym, tops[i - 4]] for i in cols])
    # conservation along the fall line: from one voxel to the next downhill the water grows by the rain
    # that fell between them (the crest, where the water parts, is left out)
    gained = np.cumsum([rain[i, ym].sum() for i in cols])
    np.testing.assert_allclose(carried - carried[0], gained - gained[0], rtol=0.02, atol=0.01)
    # and that is linear in the distance downhill
    fit = np.polyfit(list(cols), carried, 1)
    assert fit[0] > 0.5
    np.testing.assert_allclose(carried, np.polyval(fit, list(cols)), rtol=0.10)


def test_water_running_into_a_hollow_fills_it_and_runs_on_below():
    x, y, z = np.indices((64, 20, 48))
    plane = (x >= 4) & (x < 60) & (y >= 2) & (y < 18) & (z >= 2) & (z <= 40 - 0.5 * (x - 4))
    hollow = plane & ~((x >= 28) & (x < 34) & (y >= 6) & (y < 14) & (z > 37 - 0.5 * (x - 4)))  # 3 voxels deep
    # what reaches the foot of the plane (its lowest row, where the water drips off), per column across it
    foot = [surface_flow(a)[59, 2:18, 2] for a in (plane, hollow)]
    # the hollow keeps none of it (measured without filling: 223 of 486 reach the foot, the columns below
    # the hollow less than half of theirs); its walls add surface voxels, and their rain, so a little more
    assert foot[1].sum() >= 0.98 * foot[0].sum()
    np.testing.assert_array_less(0.9 * foot[0][4:12], foot[1][4:12])


def cone():
    n, c = 49, 24
    x, y, z = np.indices((n, n, 40))
    return (z >= 2) & (z <= 36 - 1.2 * np.hypot(x - c, y - c))


def test_flow_on_a_cone_is_symmetric_about_its_axis():
    a = cone()
    rain = top_voxels(a).astype(np.float32)
    flow = surface_flow(a, rain=rain)
    assert flow.max() > 10 * rain.max()  # the water gathers
    # ties split equally: the grid's eight symmetries about the axis hold exactly (up to rounding)
    for image in (np.rot90(flow, 1, (0, 1)), flow[::-1], flow[:, ::-1], flow.transpose(1, 0, 2)):
        np.testing.assert_allclose(image, flow, rtol=1e-5, atol=1e-5)
    # with the exposure's rain too, each quadrant carries the same water
    flow = surface_flow(a)
    quadrants = [flow[:24, :24].sum(), flow[25:, :24].sum(), flow[:24, 25:].sum(), flow[25:, 25:].sum()]
    np.testing.assert_allclose(quadrants, np.mean(quadrants), rtol=0.02)
    # and the water gathers downhill: through a ring at radius r passes the rain inside it (∝ r²) over
    # voxels ∝ r, so a voxel's flow grows about as r
    x, y, _ = np.indices(a.shape)
    r = np.hypot(x - 24, y - 24)
    top = top_voxels(a) & (np.indices(a.shape)[2] > 2)
    inner, outer = flow[top & (r >= 5) & (r < 8)].mean(), flow[top & (r >= 20) & (r < 24)].mean()
    assert 2.0 < outer / inner < 5.0, (inner, outer)


def overhang():
    a = np.zeros((48, 16, 48), bool)
    a[4:20, 2:14, 2:44] = True  # a wall
    a[20:36, 2:14, 34:40] = True  # a slab sticking out of it
    a[4:44, 2:14, 2:6] = True  # the ground
    return a


def test_under_an_overhang_the_underside_beyond_the_drip_line_stays_dry():
    a = overhang()
    flow = surface_flow(a)
    underside = flow[20:35, 3:13, 34]
    assert np.all(underside == 0)
    lip = flow[35, 3:13, 34]
    assert np.all(lip > 1)  # the water of the slab's top leaves here
    # it falls onto the ground straight below the lip: a drip line, wetter than the ground either side
    ground = flow[:, 8, 5]
    assert ground[35] > 3 * max(ground[30], ground[40])


def test_runoff_zero_is_the_intensity_without_it():
    a = cone()
    d2 = squared_distance_to_background(a)
    grid = Grid((0.0, 0.0, 0.0), 0.1, a.shape)
    s = WeatherSettings(exposure_strength=0.6)
    got = directing_intensity(a, d2, grid, None, None, None, dataclasses.replace(s, runoff=0.0))
    exposure = directional_exposure(a, (0, 0, 1))
    surface = a & (d2 <= 4)
    expected = np.where(surface, np.clip(0.4 + 0.6 * exposure, 0, 1), 0).astype(np.float32)
    np.testing.assert_array_equal(got, expected)
    assert directing_intensity(a, d2, grid, None, None, None, WeatherSettings(runoff=0.0)) is None
    # with runoff the wet voxels keep their level and the dry ones lose the runoff's share (of the wetness
    # the weathering reads: the flow spread over a rill's width)
    wet = directing_intensity(a, d2, grid, None, None, None, WeatherSettings(runoff=0.8))
    w = runoff_wetness(surface_flow(a, rain=exposure, spread=RILL_SPREAD))
    np.testing.assert_allclose(wet[surface], (0.2 + 0.8 * w)[surface], rtol=1e-6)


def test_runoff_is_checked():
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(WeatheringError, match="runoff"):
            check_settings(WeatherSettings(runoff=bad))
    with pytest.raises(WeatheringError, match="tiles"):
        weather_mesh(*box(), WeatherSettings(resolution=32, runoff=0.5, tile_size=16))


def box():
    m = trimesh.creation.box(extents=(1.0, 1.0, 2.0))
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces)


def test_a_stone_under_runoff_weathers_where_the_water_runs_and_reports_its_wetness():
    m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    v, f = np.asarray(m.vertices, np.float64), np.asarray(m.faces)
    base = WeatherSettings(resolution=40, radius=3.0, seed=1, smoothing=0.5, material=MaterialSource("grains", 0.15))
    runs = weather_mesh(v, f, dataclasses.replace(base, runoff=1.0, wetness=True))
    plain = weather_mesh(v, f, base)
    untouched = weather_mesh(v, f, dataclasses.replace(base, radius=0.0))  # the remeshed original
    assert plain.wetness is None
    wet = runs.wetness
    assert wet.shape == (len(runs.vertices),) and wet.min() >= 0 and wet.max() <= 1

    def depth(r, lo, hi):
        z = r.vertices[:, 2]
        return r.depth[(z > lo) & (z < hi)].mean()

    # below the widest circle the water drips off: runoff 1 leaves the underside as it was, and dry
    assert depth(runs, -2, -0.5) == pytest.approx(depth(untouched, -2, -0.5), abs=1e-6)
    assert depth(plain, -2, -0.5) > 0.002
    z = runs.vertices[:, 2]
    assert np.all(wet[z < -0.5] == 0)
    # above it the water gathers on its way down: wetter, and more weathered, low than at the crest
    assert wet[(z > 0) & (z < 0.5)].mean() > 2 * wet[z > 0.9].mean()
    assert depth(runs, 0, 0.5) > 2 * depth(runs, 0.9, 2)


def test_a_vertex_between_a_wet_and_a_dry_voxel_reads_half_wet():
    from core.weathering.exposure import values_at

    grid = Grid((0.0, 0.0, 0.0), 0.5, (4, 4, 4))
    wet = np.zeros((4, 4, 4), np.float32)
    wet[1, 1, 1] = 1.0
    defined = np.zeros((4, 4, 4), bool)
    defined[1:3, 1, 1] = True  # a wet and a dry surface voxel side by side
    vertex = np.array([[0.75, 0.5, 0.5]])  # halfway between their centres
    assert values_at(vertex, wet, grid, defined=defined)[0] == pytest.approx(0.5)
    assert values_at(vertex, wet, grid)[0] == pytest.approx(1.0)  # without: the dry voxel carries nothing


def test_rain_running_down_a_steep_face_cuts_rills_along_the_fall_line():
    # A slab whose top face leans 65° from the horizontal, under rain from above, one mineral that recedes
    # wherever the water wears it, eight iterations. On a plane the water runs in parallel columns, alike
    # across the face; only where each pass's water follows the surface the last one left (the hollows
    # gather it and deepen) do grooves form that run downhill.
    angle = np.radians(65.0)
    length, width, thick = 1.6, 1.2, 0.6
    n = np.array([np.sin(angle), 0.0, np.cos(angle)])  # the face's normal
    down = np.array([np.cos(angle), 0.0, -np.sin(angle)])  # its fall line
    across = np.array([0.0, 1.0, 0.0])
    slab = trimesh.creation.box(extents=(length, width, thick))
    slab.apply_transform(trimesh.transformations.rotation_matrix(angle, (0, 1, 0)))
    settings = WeatherSettings(resolution=64, radius=3.0, iterations=8, seed=1, smoothing=0.5, runoff=1.0,
                               exposure_direction=(0.0, 0.0, 1.0), material=MaterialSource("noise", scale=0.1),
                               minerals=(MineralSpec("limestone", 0.0, 1.0, 5 / 3, 0.5),))
    r = weather_mesh(np.asarray(slab.vertices), np.asarray(slab.faces), settings)
    h = r.stats["voxel_size"]
    # the face's depth map, a voxel a cell: how far its outermost vertex lies below the face, away from the
    # slab's edges (six voxels)
    p = r.vertices
    nu, ny = int(length / h), int(width / h)
    cu = np.floor((p @ down + length / 2) / h).astype(int)
    cy = np.floor((p @ across + width / 2) / h).astype(int)
    on = (cu >= 6) & (cu < nu - 6) & (cy >= 6) & (cy < ny - 6) & (p @ n > thick / 2 - 30 * h)
    top = np.full((nu, ny), -np.inf)
    np.maximum.at(top, (cu[on], cy[on]), (p @ n)[on])
    depth = (thick / 2 - top[6:nu - 6, 6:ny - 6]) / h
    assert np.isfinite(depth).all()
    lower = depth[depth.shape[0] // 3:]  # the lower two thirds, where the water has gathered
    # grooves run downhill: the depth changes far more from one cell to the next across the fall line than
    # along it (measured 0.96 against 0.49 voxels, 1.97×; 0.61× when every pass reads the first pass's water)
    step_across = np.abs(np.diff(lower, axis=1)).mean()
    step_along = np.abs(np.diff(lower, axis=0)).mean()
    assert step_across > 1.5 * step_along, (step_across, step_along)
    # the rills (the deepest quarter of the positions across the face, their depth averaged down it) are
    # much deeper than the faces between them (the shallowest quarter): measured 5.94 against 2.83 voxels
    # (12.27 against 10.59 without the feedback, where the whole face sinks alike)
    profile = np.sort(lower.mean(axis=0))
    quarter = len(profile) // 4
    rills, between = profile[-quarter:].mean(), profile[:quarter].mean()
    assert rills > 1.6 * between and rills - between > 2.0, (rills, between)


def test_runoff_that_wears_the_stone_away_is_refused_as_worn_away():
    # Each pass reads the water on the surface the last one left; once a pass leaves no stone there is no
    # surface for the water, and the job must say the stone is gone (a WeatheringError the operator reports),
    # not fail inside the flow.
    cube = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    soluble = (MineralSpec("micrite", 0.0, 0.5, 1.6, 0.5), MineralSpec("shelly bed", 0.5, 0.85, 1.7, 0.5),
               MineralSpec("marl parting", 0.85, 1.0, 2.0, 0.5))
    settings = WeatherSettings(resolution=16, radius=3.0, iterations=8, runoff=1.0, minerals=soluble,
                               exposure_direction=(0.0, 0.0, 1.0), material=MaterialSource("noise", scale=0.15))
    with pytest.raises(WeatheringError, match="removed the whole object"):
        weather_mesh(np.asarray(cube.vertices), np.asarray(cube.faces), settings)
