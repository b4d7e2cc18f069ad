"""Ellipsoidal structuring elements (issue 24) against the paper's set definitions with explicit offsets."""
import numpy as np
import pytest
from scipy import ndimage

from core.errors import WeatheringError
from core.volume import morphology as mo
from core.weathering.minerals import Mineral
from core.weathering.opening import erosion_p, weather


def blob(n=32, seed=1, level=0.5):
    """A lumpy stone with pits and ledges, made here from smoothed noise."""
    rng = np.random.default_rng(seed)
    f = ndimage.gaussian_filter(rng.random((n, n, n)), 2.5)
    f = (f - f.min()) / (f.max() - f.min())
    i = np.indices((n, n, n)) - (n - 1) / 2
    ball = np.sqrt((i * i).sum(0)) < 0.4 * n
    return ball & (f < 0.5 + 0.5 * (level - 0.5) + 0.15) | (np.sqrt((i * i).sum(0)) < 0.25 * n)


def reference_offsets(radius, anisotropy, normal):
    """{v : |v_along|² + a²|v_across|² ≤ R²} written out from the definition (a ≥ 1: along the bedding R)."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    r = int(np.ceil(radius)) + 1
    v = np.stack(np.meshgrid(*[np.arange(-r, r + 1)] * 3, indexing="ij"), -1).reshape(-1, 3)
    across = v @ n
    along2 = (v * v).sum(1) - across ** 2
    keep = along2 + (anisotropy * across) ** 2 <= radius ** 2 * (1 + 1e-5)
    return v[keep]


def same_set(a, b):
    return {tuple(x) for x in np.asarray(a)} == {tuple(x) for x in np.asarray(b)}


@pytest.mark.parametrize("normal", [(0, 0, 1), (1, 0, 0), (0, 1, 1), (1, 2, 2)])
def test_the_ellipsoid_is_its_definition(normal):
    for radius, a in ((3, 3), (4.5, 2), (3, 1.5)):
        assert same_set(mo.ellipsoid(radius, a, normal), reference_offsets(radius, a, normal))
    # longer along the bedding than across it, by the anisotropy
    se = mo.ellipsoid(6, 3, (0, 0, 1))
    assert np.abs(se[:, 0]).max() == 6 and np.abs(se[:, 2]).max() == 2


@pytest.mark.parametrize("normal", [(0, 0, 1), (0, 1, 0), (1, 1, 0), (2, 1, 2)])
def test_erosion_dilation_opening_equal_the_set_definitions(normal):
    a = blob(28)
    metric = mo.Ellipsoid(3.0, normal)
    for radius in (2.0, 3.5):
        se = reference_offsets(radius, 3.0, normal)
        t = metric.threshold(radius)
        eroded = mo.metric_distance_to_background(a, metric, t) > t
        assert np.array_equal(eroded, mo.erosion(a, se))
        assert np.array_equal(mo.dilate_ellipsoid(eroded, t, metric), mo.dilation(eroded, se))
        assert np.array_equal(mo.dilate_ellipsoid(eroded, t, metric), mo.opening(a, se))


@pytest.mark.parametrize("normal", [(0, 0, 1), (1, 1, 1)])
def test_weather_without_spread_is_the_paper_operator_with_ellipsoids(normal):
    """weather = dilation(erosion_p, E) ∩ opening(A, E), erosion_p per mineral by its own ellipsoid."""
    a = blob(28, seed=3)
    rng = np.random.default_rng(0)
    m = ndimage.zoom(rng.random((4, 4, 4)), 7, order=0)
    minerals = [Mineral("hard", 0.0, 0.5, 2.0, 0.0), Mineral("soft", 0.5, 1.0001, 4.0, 0.0)]
    radius = 3.0
    e = reference_offsets(radius, 2.5, normal)
    ep = (mo.erosion(a, reference_offsets(2.0, 2.5, normal)) & (m < 0.5)) | \
         (mo.erosion(a, reference_offsets(4.0, 2.5, normal)) & (m >= 0.5))
    assert np.array_equal(erosion_p(a, m, minerals, anisotropy=2.5, bedding=normal), ep)
    expected = mo.dilation(ep, e) & mo.opening(a, e)
    got = weather(a, m, minerals, radius, anisotropy=2.5, bedding=normal)
    assert np.array_equal(got, expected)
    assert got.sum() < a.sum()


def test_anisotropy_one_is_the_ball_bit_for_bit():
    a = blob(32, seed=5)
    m = ndimage.zoom(np.random.default_rng(2).random((4, 4, 4)), 8, order=1)
    minerals = [Mineral("hard", 0.0, 0.5, 2.5, 0.8), Mineral("soft", 0.5, 1.0001, 4.0, 1.2)]
    plain = weather(a, m, minerals, 3.0, seed=4, iterations=2)
    assert np.array_equal(weather(a, m, minerals, 3.0, seed=4, iterations=2, anisotropy=1.0, bedding=(1, 2, 3)),
                          plain)
    # and the ellipsoid does change it
    assert not np.array_equal(weather(a, m, minerals, 3.0, seed=4, iterations=2, anisotropy=2.0), plain)


def test_masked_ellipsoid_stays_between_w_and_a():
    a = blob(28, seed=7)
    m = np.full(a.shape, 0.7)
    minerals = [Mineral("soft", 0.0, 1.0001, 3.5, 0.5)]
    w = weather(a, m, minerals, 3.0, anisotropy=3.0)
    assert np.array_equal(weather(a, m, minerals, 3.0, anisotropy=3.0, intensity=np.zeros(a.shape)), a)
    half = weather(a, m, minerals, 3.0, anisotropy=3.0, intensity=np.full(a.shape, 0.5, np.float32))
    assert not (w & ~half).any() and not (half & ~a).any()
    assert w.sum() < half.sum() < a.sum()


def test_anisotropy_out_of_range_is_refused():
    with pytest.raises(WeatheringError, match="anisotropy"):
        mo.Ellipsoid(20)
    with pytest.raises(WeatheringError, match="bedding"):
        mo.Ellipsoid(2, (0, 0, 0))


def groove_depths(anisotropy):
    """A 48³ cube of horizontal strata (4 voxels weak, 4 strong, the top layer weak): how far the weak
    layers receded into the side faces (along the bedding) and the top face sank (across it), at mid-face."""
    n, pad = 48, 4
    a = np.zeros((n + 2 * pad,) * 3, bool)
    a[pad:-pad, pad:-pad, pad:-pad] = True
    z = np.arange(a.shape[2])
    top = pad + n - 1
    weak = ((top - z) // 4) % 2 == 0
    m = np.broadcast_to(np.where(weak, 0.9, 0.1), a.shape).copy()
    minerals = [Mineral("strong", 0.0, 0.5, 2.0, 0.0), Mineral("weak", 0.5, 1.0001, 7.0, 0.0)]
    w = weather(a, m, minerals, 3.0, anisotropy=anisotropy, bedding=(0, 0, 1))
    mid = a.shape[1] // 2
    # along: into the face x = pad, on the mid line y = mid, for each weak row well below the top
    rows = [k for k in range(pad + 8, top - 8) if weak[k]]
    along = np.mean([np.argmax(w[:, mid, k]) - pad for k in rows])
    # across: down into the top face at its centre
    across = top - np.flatnonzero(w[mid, mid, :]).max()
    return along, across


def test_strata_groove_deeper_along_the_bedding_with_anisotropy_3():
    along, across = groove_depths(3.0)
    assert along >= 2 * max(across, 0.5), (along, across)
    assert along >= 2
    # with the ball the two are alike: it is the ellipsoid that makes the difference
    along1, across1 = groove_depths(1.0)
    assert along1 < 2 * across1, (along1, across1)


@pytest.mark.parametrize("anisotropy, bedding", [(3.0, (0, 0, 1)), (0.5, (1, 0, 0)), (2.0, (1, 1, 2))])
def test_tiles_give_the_dense_result_with_an_ellipsoid(anisotropy, bedding):
    """The halo is sized by the radius, the ellipsoid's longer semi-axis: tiles are exact with it."""
    import trimesh
    from dataclasses import replace

    from core.settings import MaterialSource, WeatherSettings
    from tests.core.test_tiles import compare

    settings = WeatherSettings(resolution=40, radius=3.0, iterations=2, seed=3, anisotropy=anisotropy, bedding=bedding,
                               material=MaterialSource("strata", scale=0.2, normal=bedding))
    from core.job.run import weather_mesh

    mesh = trimesh.creation.icosphere(3, 1.0)
    dense, _ = compare(mesh, settings, 16)
    ball = weather_mesh(mesh.vertices, mesh.faces, replace(settings, anisotropy=1.0))
    assert len(ball.vertices) != len(dense.vertices) or not np.allclose(ball.vertices, dense.vertices)


def test_the_bedding_can_follow_the_strata():
    from core.settings import MaterialSource, WeatherSettings, bedding_normal, check_settings

    s = WeatherSettings(anisotropy=2.0, bedding_source="strata", material=MaterialSource("strata", normal=(1, 0, 0)))
    assert bedding_normal(s) == (1.0, 0.0, 0.0)
    check_settings(s)
    with pytest.raises(WeatheringError, match="bedding source"):
        check_settings(WeatherSettings(bedding_source="north"))
    with pytest.raises(WeatheringError, match="anisotropy"):
        check_settings(WeatherSettings(anisotropy=0.0))


def test_without_edt_scipy_gives_the_same_ellipsoid(monkeypatch):
    """The extension runs without the edt wheel too: scipy's transform with per-axis sampling."""
    a = blob(24, seed=9)
    metric = mo.Ellipsoid(2.5, (0, 1, 0))
    t = metric.threshold(3.0)
    with_edt = mo.metric_distance_to_background(a, metric, t)
    monkeypatch.setattr(mo, "_edt", None)
    np.testing.assert_allclose(mo.metric_distance_to_background(a, metric, t), with_edt, rtol=1e-5)
    assert np.array_equal(mo.metric_distance_to_background(a, metric, t) > t,
                          mo.erosion(a, reference_offsets(3.0, 2.5, (0, 1, 0))))


def test_anisotropy_is_refused_in_the_tafoni_modes_and_runs_with_every_material():
    import trimesh

    from core.job.run import weather_mesh
    from core.settings import JointSet, MaterialSource, WeatherSettings, check_settings

    with pytest.raises(WeatheringError, match="anisotropy"):
        check_settings(WeatherSettings(mode="cavernous", anisotropy=2.0))
    mesh = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    v, f = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces)
    for material in (MaterialSource("grains", 0.1), MaterialSource("bricks"), MaterialSource("noise", 0.2),
                     MaterialSource("strata", 0.1, joints=(JointSet((1, 0, 0), 0.3, 0.2, 0.05),))):
        for steps in (False, True):
            r = weather_mesh(v, f, WeatherSettings(resolution=24, radius=2.0, iterations=2, anisotropy=2.0,
                                                   material=material, keep_steps=steps, exposure_strength=0.5))
            assert r.stats["voxels_after"] < r.stats["voxels_before"]
            assert len(r.steps) == (1 if steps else 0)
