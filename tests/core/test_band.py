"""The narrow-band engine (issue 21): the dense `weather`'s voxels bit for bit, the paper's set definitions,
and work on the bricks near the air only."""
import numpy as np
import pytest
from scipy import ndimage

from core.errors import WeatheringError
from core.material.field import MaterialField
from core.material.noise import hash_uniform
from core.settings import MaterialSource
from core.volume import morphology as mo
from core.volume.grid import Grid
from core.weathering import band
from core.weathering.band import Bricks, Stack, weather_band
from core.weathering.minerals import Mineral
from core.weathering.opening import weather

THREE = [Mineral("hard", 0.0, 0.4, 3.0, 1.0), Mineral("mid", 0.4, 0.75, 4.0, 1.0), Mineral("soft", 0.75, 1.0, 6.0, 1.5)]


def blob(shape, seed, sigma=3.0, level=0.5):
    rng = np.random.default_rng(seed)
    return ndimage.gaussian_filter(rng.random(shape), sigma) > level


def plates(shape):
    """Thin plates one to three voxels thick, one leaning, and a rod: parts the opening removes or keeps."""
    a = np.zeros(shape, bool)
    a[4:-4, 4:-4, 5:6] = True
    a[4:-4, 10:12, 4:-4] = True
    a[6:-6, 20:23, 6:-6] = True
    i, j, k = np.indices(shape)
    a |= np.abs(i - k - 2) <= 1
    return a


def parts(shape):
    """Several separate parts: a ball, a box touching the grid's border, a pebble."""
    i, j, k = np.indices(shape)
    a = (i - 14) ** 2 + (j - 14) ** 2 + (k - 14) ** 2 <= 100
    a |= (i >= shape[0] - 12) & (j < 20) & (k >= 3)
    a |= (i - 8) ** 2 + (j - shape[1] + 8) ** 2 + (k - 30) ** 2 <= 9
    return a


def grains(shape, grain=4, seed=5):
    i, j, k = np.indices(shape)
    return hash_uniform(i // grain, j // grain, k // grain, seed=seed).astype(np.float32)


SHAPES = {
    "blob": lambda: blob((45, 38, 41), 1),
    "blob touching every face": lambda: blob((30, 33, 27), 2, sigma=2.5, level=0.48),
    "plates": lambda: plates((40, 36, 44)),
    "parts": lambda: parts((42, 40, 39)),
    "pebbles": lambda: pebbles((44, 40, 42), 3),
}


@pytest.mark.parametrize("name", sorted(SHAPES))
@pytest.mark.parametrize("iterations", [1, 2, 3])
def test_band_gives_the_dense_voxels(name, iterations):
    a = SHAPES[name]()
    m = grains(a.shape)
    for radius in (0.0, 1.5, 3.0, 4.2):
        for corr in (0.0, 5.0):
            kw = dict(seed=iterations, iterations=iterations, correlation_length=corr, lattice_origin=(7, -3, 11))
            dense = weather(a, m, THREE, radius, **kw)
            stats = {}
            got = weather_band(a, m, THREE, radius, stats=stats, **kw)
            assert stats["engine"] == "band"
            assert np.array_equal(got, dense), (name, radius, corr, int((got ^ dense).sum()))


@pytest.mark.parametrize("spread", [0.0, 0.5, 2.0, 4.0])
def test_band_gives_the_dense_voxels_for_every_spread(spread):
    a = blob((40, 40, 40), 3)
    m = grains(a.shape, grain=3)
    minerals = [Mineral("a", 0.0, 0.5, 2.5, spread), Mineral("b", 0.5, 1.0, 5.5, spread)]
    for radius in (2.0, 5.0):
        dense = weather(a, m, minerals, radius, seed=4, iterations=2, correlation_length=3.0)
        assert np.array_equal(weather_band(a, m, minerals, radius, seed=4, iterations=2, correlation_length=3.0),
                              dense)


def test_band_with_a_material_field_and_its_callbacks():
    """The job's case: a MaterialField (evaluated point by point in the band), the lattice origin, and the
    per-iteration callbacks seeing what the dense engine's see."""
    a = blob((48, 44, 40), 6)
    grid = Grid((0.3, -0.2, 0.1), 0.05, a.shape)
    field = MaterialField(grid, MaterialSource(kind="grains", scale=0.2), seed=3)
    seen = {"dense": [], "band": []}
    out = {}
    for key, fn in (("dense", weather), ("band", weather_band)):
        out[key] = fn(a, field, THREE, 4.0, seed=2, iterations=3, correlation_length=6.0,
                      lattice_origin=grid.lattice_origin, on_iteration=seen[key].append,
                      each_step=lambda k, stone, key=key: seen[key].append(int(stone.sum())))
    assert np.array_equal(out["band"], out["dense"])
    assert seen["band"] == seen["dense"]


def ball_se(radius):
    """The digital ball as scipy's structure: every offset with |v|² ≤ r²."""
    n = int(radius)
    return np.sum(np.square(np.indices((2 * n + 1,) * 3) - n), axis=0) <= mo.radius_squared(radius)


def test_band_without_spread_is_the_papers_operator_by_scipy():
    """Spread 0: erosion_p is the union over minerals of (mineral k) ∩ erosion(A, ball(W_k)), and the result
    dilation(erosion_p, E) ∩ opening(A, E), each by scipy's binary morphology (outside the array: air)."""
    a = parts((36, 34, 38)) | plates((36, 34, 38))
    m = grains(a.shape, grain=5, seed=9)
    minerals = [Mineral("a", 0.0, 0.5, 2.0, 0.0), Mineral("b", 0.5, 1.0, 3.6, 0.0)]
    radius = 3.0
    eroded_p = np.zeros_like(a)
    for mineral in minerals:
        here = (m >= mineral.lower) & ((m < mineral.upper) | (mineral.upper == 1.0))
        eroded_p |= here & ndimage.binary_erosion(a, ball_se(mineral.radius), border_value=0)
    e = ball_se(radius)
    expected = ndimage.binary_dilation(eroded_p, e) & ndimage.binary_opening(a, e, border_value=0)
    assert np.array_equal(weather_band(a, m, minerals, radius, correlation_length=0.0), expected)


def test_band_with_every_mineral_at_the_radius_is_the_opening_by_the_set_definitions():
    a = blob((30, 28, 26), 8, sigma=2.0)
    m = grains(a.shape)
    minerals = [Mineral("a", 0.0, 0.5, 2.0, 0.0), Mineral("b", 0.5, 1.0, 2.0, 0.0)]
    # radius 2: 33 offsets, above the shift limit; the generic path of the set definitions is forced
    se = mo.ball(2.0)
    opened = np.zeros_like(a)
    eroded = np.ones_like(a)
    for e in se:  # erosion(A, E) = ∩ trans(A; −e), outside the array background
        shifted = np.zeros_like(a)
        dst = tuple(slice(max(0, -d), n - max(0, d)) for d, n in zip(e, a.shape))
        src = tuple(slice(max(0, d), n - max(0, -d)) for d, n in zip(e, a.shape))
        shifted[dst] = a[src]
        eroded &= shifted
    for e in se:  # dilation = ∪ trans(erosion; e)
        dst = tuple(slice(max(0, d), n - max(0, -d)) for d, n in zip(e, a.shape))
        src = tuple(slice(max(0, -d), n - max(0, d)) for d, n in zip(e, a.shape))
        opened[dst] |= eroded[src]
    assert np.array_equal(weather_band(a, m, minerals, 2.0), opened)


def pebbles(shape, seed):
    """Small balls far apart: most bricks hold no stone, so the passes cross air bricks."""
    rng = np.random.default_rng(seed)
    i, j, k = np.indices(shape)
    a = np.zeros(shape, bool)
    for _ in range(6):
        c = rng.uniform(4, np.array(shape) - 4)
        a |= (i - c[0]) ** 2 + (j - c[1]) ** 2 + (k - c[2]) ** 2 <= rng.uniform(2, 6) ** 2
    return a


@pytest.mark.parametrize("limit", [0, 1, 2, 8, 36, 50, 120, 130])
@pytest.mark.parametrize("kind", ["blob", "pebbles"])
def test_stack_distance_is_exact_up_to_its_limit(limit, kind):
    """The separable transform on the bricks a pass works on (``active_bricks``) against scipy's exact one:
    on every stone brick equal wherever the true squared distance is ≤ limit, limit + 1 elsewhere; air bricks
    off the stack hold no target."""
    rng = np.random.default_rng(limit)
    shape = (37, 45, 30)
    stone = ndimage.gaussian_filter(rng.random(shape), 2) > 0.45 if kind == "blob" else pebbles(shape, limit)
    targets = stone & (rng.random(shape) < 0.05)
    bricks = Bricks(stone)
    reach = band.bricks_within(int(np.floor(np.sqrt(limit))))
    coords, with_stone = band.active_bricks(bricks, 10 ** 6, reach)  # every stone brick, the air beside them
    assert with_stone == int(bricks.has_stone.sum())
    stack = Stack(bricks, coords)
    got = stack.distance(stack.gather(targets), limit, air=False, deep=True)[:with_stone]
    truth = ndimage.distance_transform_edt(~targets) ** 2 if targets.any() else np.full(shape, np.inf)
    where = np.nonzero(np.ones(got.shape, bool))
    index = stack.voxel_index(where)
    inside = np.all([i < n for i, n in zip(index, shape)], axis=0)
    values = got[where][inside].astype(np.float64)
    true = np.rint(truth[tuple(i[inside] for i in index)])
    assert np.array_equal(values, np.where(true <= limit, true, limit + 1))


def test_deep_bricks_are_not_worked_on():
    """A big block: the bricks more than the band's reach from the air are kept without work, so the work
    follows the surface; the result is still the dense one."""
    a = np.zeros((96, 96, 96), bool)
    a[2:94, 2:94, 2:94] = True
    m = grains(a.shape)
    stats = {}
    got = weather_band(a, m, THREE, 4.0, stats=stats, correlation_length=0.0)
    assert np.array_equal(got, weather(a, m, THREE, 4.0, correlation_length=0.0))
    # reach: √(7.5²) → 7 voxels and the dilation's 4: three bricks in from the air are active, the 6³ core not
    assert stats["bricks"] == 12 ** 3
    assert stats["active"][0] <= 12 ** 3 - 6 ** 3


def test_fallbacks_give_the_dense_voxels():
    """Anisotropy and an intensity below 1 run the dense engine (said in stats)."""
    a = blob((34, 30, 32), 4)
    m = grains(a.shape)
    stats = {}
    kw = dict(seed=1, anisotropy=2.0, bedding=(0, 0, 1))
    assert np.array_equal(weather_band(a, m, THREE, 3.0, stats=stats, **kw), weather(a, m, THREE, 3.0, **kw))
    assert stats["engine"] == "dense"
    level = np.clip(np.indices(a.shape)[0] / a.shape[0], 0, 1).astype(np.float32)
    assert np.array_equal(weather_band(a, m, THREE, 3.0, intensity=level), weather(a, m, THREE, 3.0, intensity=level))
    full = np.ones(a.shape, np.float32)  # intensity 1 everywhere is the plain operator: stays in the band
    stats = {}
    assert np.array_equal(weather_band(a, m, THREE, 3.0, intensity=full, stats=stats), weather(a, m, THREE, 3.0))
    assert stats["engine"] == "band"


def test_band_refuses_what_the_dense_engine_refuses():
    a = blob((20, 20, 20), 5)
    bad = grains(a.shape) * 2.0  # values up to 2, the table covers [0, 1]
    for fn in (weather, weather_band):
        with pytest.raises(WeatheringError, match="covered by no mineral"):
            fn(a, bad, THREE, 3.0)
        with pytest.raises(WeatheringError, match="iterations"):
            fn(a, grains(a.shape), THREE, 3.0, iterations=-1)


def test_inputs_are_not_modified_and_empty_volumes_work():
    a = blob((24, 26, 22), 7)
    m = grains(a.shape)
    before = a.copy(), m.copy()
    weather_band(a, m, THREE, 3.0, iterations=2)
    assert np.array_equal(a, before[0]) and np.array_equal(m, before[1])
    empty = np.zeros((17, 9, 12), bool)
    assert not weather_band(empty, grains(empty.shape), THREE, 3.0).any()


def lumpy_stone(subdivisions=4):
    """A closed lumpy stone: an icosphere moved along its radius by smooth noise (bench_band's, smaller)."""
    import trimesh

    from core.material.noise import value_noise

    m = trimesh.creation.icosphere(subdivisions, 1.0)
    v = np.asarray(m.vertices, dtype=np.float64)
    bump = 0.06 * value_noise((v + 2.0) * 4.0, 1.0, seed=3) + 0.02 * value_noise((v + 2.0) * 4.0, 0.35, seed=4)
    return v * (1.0 + bump.astype(np.float64))[:, None], np.asarray(m.faces)


JOBS = {
    "defaults at radius 6": dict(resolution=90, radius=6.0),
    "three iterations, the aging sequence": dict(resolution=80, radius=3.0, iterations=3, keep_steps=True),
    "strata, smoothing 2, accessibility": dict(resolution=84, radius=4.0, smoothing=2.0, accessibility=True,
                                              material="strata"),
    "small radius, two iterations, fragments dropped": dict(resolution=100, radius=1.5, iterations=2,
                                                            drop_fragments=0.2),
}


@pytest.mark.parametrize("name", sorted(JOBS))
def test_the_job_on_the_band_engine_gives_the_dense_result(name):
    """The whole job (voxelise, weather, mesh, attributes; each step of an aging sequence) is the same with
    either engine, vertices to the depth attribute, bit for bit."""
    from core.job.run import weather_mesh
    from core.settings import WeatherSettings

    options = dict(JOBS[name])
    kind = options.pop("material", None)
    if kind:
        options["material"] = MaterialSource(kind=kind, scale=0.15)
    v, f = lumpy_stone()
    settings = WeatherSettings(**options)
    dense = weather_mesh(v, f, settings, engine="dense")
    got = weather_mesh(v, f, settings, engine="band")
    assert dense.stats["engine"] == "dense" and got.stats["engine"] == "band"
    assert "band" not in dense.stats and len(got.stats["band"]["active"]) == settings.iterations
    assert 0 < max(got.stats["band"]["active"]) <= got.stats["band"]["bricks"]
    for a, b in zip((dense,) + tuple(dense.steps), (got,) + tuple(got.steps)):
        for field in ("vertices", "faces", "mineral_index", "colours", "depth", "accessibility"):
            x, y = getattr(a, field), getattr(b, field)
            assert (x is None and y is None) or np.array_equal(x, y), field
    assert len(got.steps) == len(dense.steps)
    assert got.stats["voxels_after"] == dense.stats["voxels_after"]


@pytest.mark.parametrize("tiles", [False, True])
def test_the_band_jobs_depths_read_the_wide_distance_where_its_hollows_need_it(monkeypatch, tiles):
    """The band job measures the distance to the air as far as its passes and most hollows read it, and the
    depth attribute's whole reach only when a depth reads past that: then too its depths are the dense job's,
    whole or in tiles on the band engine. (The narrow limit brought down to the passes' own, so these hollows,
    3 voxels deep, read past it.)"""
    import core.job.dense as dense_job
    from core.job.plan import depth_limit
    from core.job.run import weather_mesh
    from core.job.tiled.driver import weather_tiled
    from core.job.units import core_minerals
    from core.settings import WeatherSettings

    monkeypatch.setattr(dense_job, "NARROW_LIMIT", 0)
    limits = []
    measure = band.measure_distance  # band_distance's too
    monkeypatch.setattr(band, "measure_distance", lambda a, limit: limits.append(limit) or measure(a, limit))
    v, f = lumpy_stone()
    settings = WeatherSettings(resolution=80, radius=2.0, iterations=6)
    narrow = band.pass_limit(core_minerals(settings), 2.0)
    dense = weather_mesh(v, f, settings, engine="dense")
    if tiles:
        got = weather_tiled(v, f, settings, tile_size=24, engine="band")
        assert got.stats["tiles"]["band"] == got.stats["tiles"]["processed"] > 1
        assert set(limits) == {narrow, depth_limit(settings)}
        # the welded vertices come in the tiles' order; their depths and counts are the dense job's
        assert got.stats["voxels_after"] == dense.stats["voxels_after"] and len(got.faces) == len(dense.faces)
        np.testing.assert_allclose(np.sort(got.depth), np.sort(dense.depth), rtol=0, atol=1e-6)
        return
    got = weather_mesh(v, f, settings, engine="band")
    assert limits == [narrow, depth_limit(settings)]
    for field in ("vertices", "faces", "mineral_index", "depth"):
        assert np.array_equal(getattr(dense, field), getattr(got, field)), field



@pytest.mark.parametrize("radius", [4.0, 14.0, 25.0])
def test_a_band_jobs_distance_tells_a_worn_away_stone_as_the_whole_transform_does(radius):
    """A stone worn away whole is told from the largest distance to the air of its original. The band job's
    is clipped, so it must reach far enough that a clipped value reads as deep as the radius: the message is
    then the whole transform's, dense or in tiles (each tile reports its box's largest). Minerals that erode
    no farther than the radius (scale 0.8, no spread) give passes that read only r²: the case to cover."""
    from core.job.dense import first_distance
    from core.job.worn_away import worn_away_message
    from core.settings import MineralSpec, WeatherSettings

    minerals = (MineralSpec("soft", 0.0, 0.5, radius_scale=0.8, spread_scale=0.0),
                MineralSpec("hard", 0.5, 1.0, radius_scale=0.6, spread_scale=0.0))
    settings = WeatherSettings(radius=radius, minerals=minerals)
    sdf = np.full((1,), -(3.0 + radius), np.float32)  # deeper than the sub-voxel band: the distance decides
    for depth in (int(radius) - 1, int(radius) + 1, 2 * int(radius) + 6):
        block = np.zeros((2 * depth + 2,) * 3, bool)
        block[1:-1, 1:-1, 1:-1] = True  # its deepest voxel is depth voxels from the air
        _, clipped, _ = first_distance(block, settings, "band")
        exact = mo.squared_distance_to_background(block)
        assert worn_away_message(settings, sdf, clipped) == worn_away_message(settings, sdf, exact), depth

def test_band_distance_is_the_distance_to_the_air_up_to_its_limit():
    from core.weathering.band import band_distance

    a = parts((40, 36, 44)) | blob((40, 36, 44), 11, level=0.55)
    exact = mo.squared_distance_to_background(a)
    for limit in (3, 50, 200, 500):
        got = band_distance(a, limit)
        near = exact <= limit
        assert np.array_equal(got[near], exact[near])
        assert (got[~near] > limit).all()
        # a grid of small integers: a byte a voxel up to 254, two beyond (a float32 grid is 4 GiB at 1024³)
        assert got.dtype == (np.uint8 if limit < 254 else np.uint16)


def test_the_automatic_engine_and_its_refusals():
    """Automatic: the band from BAND_FROM voxels where it weathers alone; dense below it and for what it would
    hand back (a mask, exposure, runoff, an ellipsoid, tafoni, nothing to erode). An unknown engine is refused."""
    from core.job import plan
    from core.settings import WeatherSettings

    big, small = (plan.BAND_FROM, 1, 1), (64, 64, 64)
    plain = WeatherSettings(radius=4.0)
    assert plan.weathering_engine(big, plain) == "band"
    assert plan.weathering_engine(small, plain) == "dense"
    assert plan.weathering_engine(small, plain, engine="band") == "band"
    assert plan.weathering_engine(big, plain, engine="dense") == "dense"
    assert plan.weathering_engine(big, plain, directed=True) == "dense"
    for other in (dict(anisotropy=2.0), dict(exposure_strength=0.5), dict(runoff=0.5), dict(mode="spheroidal"),
                  dict(radius=0.0), dict(iterations=0)):
        assert plan.weathering_engine(big, WeatherSettings(**{"radius": 4.0, **other}), engine="band") == "dense"
    with pytest.raises(WeatheringError, match="engine must be one of"):
        plan.weathering_engine(small, plain, engine="sparse")


def block_with_pits():
    """A block whose core bricks are beyond a band distance's reach (not measured), its faces pitted."""
    a = np.zeros((66, 60, 64), bool)
    a[2:63, 3:58, 2:62] = True
    return a & ~blob(a.shape, 9, sigma=2.0, level=0.56)


@pytest.mark.parametrize("name", ["blob", "blob touching every face", "pebbles", "parts", "block"])
def test_a_measured_band_distance_serves_the_first_pass_as_its_volume_does(name):
    """``measure_distance``'s bricks and stack, read by the first pass instead of classifying the grid again
    and gathering the float32 volume: the pass's clipped distances are the volume's gathered and clipped on
    every brick (measured or not), and the weathering's voxels are the dense engine's, iterations after the
    first measuring their own."""
    a = block_with_pits() if name == "block" else SHAPES[name]()
    m = grains(a.shape)
    limit = band.pass_limit(THREE, 3.0)
    measured = band.measure_distance(a, limit)
    assert np.array_equal(measured.volume, band.band_distance(a, limit))
    coords, with_stone = band.active_bricks(measured.bricks, 10 ** 6, 0)  # every stone brick
    if name == "block":
        assert with_stone > len(measured.coords)  # some were not measured
    for t in (limit, 9, 0):
        dtype = band._distance_dtype(t)
        got = measured.on_bricks(coords[:with_stone], t, dtype)
        gathered = Stack(measured.bricks, coords[:with_stone]).gather(measured.volume)
        assert got.dtype == dtype and np.array_equal(got, np.minimum(gathered, t + 1).astype(dtype))
    with pytest.raises(WeatheringError, match="measured up to"):
        measured.on_bricks(coords[:with_stone], limit + 1, np.uint8)
    for iterations in (1, 2):
        kw = dict(seed=3, iterations=iterations)
        reference = weather(a, m, THREE, 3.0, **kw)
        assert np.array_equal(weather_band(a, m, THREE, 3.0, distance=measured, **kw), reference)
        assert np.array_equal(weather_band(a, m, THREE, 3.0, distance=measured.volume, **kw), reference)


@pytest.mark.parametrize("kind", ["grains", "strata"])
def test_the_material_is_read_only_where_the_mineral_decides(kind):
    """A band voxel whose verdict is the same for every mineral (its ε fixed) is not read from a material
    field in [0, 1] under a table covering it: fewer voxels read, the dense voxels still. Not so where a value
    could be refused (an image stack's NaN, a table with a gap): every band voxel is read, as before."""
    a = blob((44, 40, 42), 12)
    grid = Grid((0.3, -0.2, 0.1), 0.05, a.shape)
    field = MaterialField(grid, MaterialSource(kind=kind, scale=0.2), seed=3)
    assert field.unit_interval
    read = []
    at = field.at
    field.at = lambda index: read.append(len(index)) or at(index)
    kw = dict(seed=2, iterations=2, correlation_length=4.0)
    reference = weather(a, field, THREE, 3.0, **kw)
    read.clear()
    assert np.array_equal(weather_band(a, field, THREE, 3.0, **kw), reference)
    fewer = sum(read)
    read.clear()
    field.unit_interval = False
    assert np.array_equal(weather_band(a, field, THREE, 3.0, **kw), reference)
    every = sum(read)
    assert 0 < fewer < every
    field.unit_interval = True
    gap = [Mineral("hard", 0.0, 0.4, 3.0, 1.0), Mineral("soft", 0.5, 1.0, 5.0, 1.0)]  # [0.4, 0.5) is no mineral's
    refused = []
    for fn in (weather, weather_band):
        try:
            refused.append(np.array_equal(fn(a, field, gap, 3.0, **kw), reference) and False)
        except WeatheringError as error:
            refused.append("covered by no mineral" in str(error))
    assert refused[0] == refused[1] and refused[0] == (kind == "grains")  # these strata miss the gap
