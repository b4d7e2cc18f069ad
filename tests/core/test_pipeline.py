"""weather_mesh and estimate: what the operator and the file command rely on."""
import dataclasses
import re

import numpy as np
import pytest
import trimesh

from core.errors import Cancelled, WeatheringError
from core.settings import MaterialSource, MineralSpec, WeatherSettings
from core.job.run import estimate, weather_mesh


@pytest.fixture(scope="module")
def box():
    m = trimesh.creation.box(extents=(2.0, 1.5, 1.0))
    m.apply_translation((3.0, -1.0, 0.5))
    return np.asarray(m.vertices), np.asarray(m.faces)


def mesh_of(result):
    return trimesh.Trimesh(result.vertices, result.faces, process=False)


def test_radius_zero_gives_the_remeshed_original(box):
    v, f = box
    out = weather_mesh(v, f, WeatherSettings(resolution=48, radius=0))
    m = mesh_of(out)
    assert m.is_watertight and m.volume > 0
    assert m.volume == pytest.approx(3.0, rel=0.03)
    assert np.allclose(m.bounds, [v.min(0), v.max(0)], atol=0.06)
    assert np.allclose(out.depth, 0, atol=0.5 * out.stats["voxel_size"])


def test_weathering_stays_inside_rounds_and_colours(box):
    v, f = box
    s = WeatherSettings(resolution=64, radius=4, seed=3, material=MaterialSource("grains", scale=0.2))
    out = weather_mesh(v, f, s)
    m = mesh_of(out)
    h = out.stats["voxel_size"]
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    assert m.volume < 3.0  # it lost stone
    assert np.all(out.vertices >= v.min(0) - 0.5 * h) and np.all(out.vertices <= v.max(0) + 0.5 * h)
    corner = v.max(0)
    assert np.min(np.linalg.norm(out.vertices - corner, axis=1)) > 2 * h  # corners rounded
    assert set(np.unique(out.mineral_index)) <= {0, 1, 2}
    assert len(np.unique(out.mineral_index)) >= 2
    expected = np.array([m.colour for m in s.minerals])[out.mineral_index]
    assert np.allclose(out.colours[:, :3], expected, atol=1e-6) and np.allclose(out.colours[:, 3], 1)
    assert out.depth.min() >= -h and out.depth.max() > h  # hollows receded by more than a voxel
    assert out.mineral_names == ("hard", "medium", "fragile")
    assert out.stats["voxels_after"] < out.stats["voxels_before"]


def test_same_settings_same_result_other_seed_other_result(box):
    v, f = box
    s = WeatherSettings(resolution=40, radius=3, seed=1)
    a, b = weather_mesh(v, f, s), weather_mesh(v, f, s)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    c = weather_mesh(v, f, WeatherSettings(resolution=40, radius=3, seed=2))
    assert a.vertices.shape != c.vertices.shape or not np.allclose(a.vertices, c.vertices)


def test_estimate_predicts_the_grid_before_allocating(box):
    v, f = box
    s = WeatherSettings(resolution=40, radius=3)
    e = estimate(v.min(0), v.max(0), s)
    out = weather_mesh(v, f, s)
    assert tuple(e.grid_shape) == tuple(out.stats["grid_shape"])
    assert e.voxel_size == pytest.approx(out.stats["voxel_size"])
    big = estimate(v.min(0), v.max(0), WeatherSettings(resolution=400, radius=3))
    voxels = lambda est: np.prod(est.grid_shape)
    assert voxels(big) > 200 * voxels(e)
    # the band engine's figure follows the surface more than the grid (core.job.costs): beyond the fixed
    # part it grows at least as the box's area does
    from core.job.costs import FIXED_BYTES, box_area

    grown = box_area(big.grid_shape) / box_area(e.grid_shape)
    assert big.peak_bytes - FIXED_BYTES > grown * (e.peak_bytes - FIXED_BYTES) and big.seconds > 100 * e.seconds


def test_progress_is_reported_and_cancel_stops(box):
    v, f = box
    seen = []
    weather_mesh(v, f, WeatherSettings(resolution=32, radius=2, iterations=2), progress=lambda x, msg: seen.append(x))
    assert seen[0] == 0.0 and seen[-1] == 1.0 and seen == sorted(seen)

    def cancel(fraction, message):
        if "weathering" in message:
            raise Cancelled()

    with pytest.raises(Cancelled):
        weather_mesh(v, f, WeatherSettings(resolution=32, radius=2), progress=cancel)


@pytest.mark.parametrize("settings, message", [
    (WeatherSettings(resolution=2), "resolution"),
    (WeatherSettings(radius=-1), "radius"),
    (WeatherSettings(iterations=-1), "iterations"),
    (WeatherSettings(smoothing=-1), "smoothing"),
    (WeatherSettings(minerals=()), "empty"),
    (WeatherSettings(minerals=(MineralSpec("a", 0, 0.6), MineralSpec("b", 0.5, 1))), "overlap"),
    (WeatherSettings(minerals=(MineralSpec("a", 0, 0.4), MineralSpec("b", 0.5, 1))), "gap between"),
    (WeatherSettings(material=MaterialSource("lava")), "lava"),
])
def test_bad_settings_are_refused_with_a_message(box, settings, message):
    v, f = box
    with pytest.raises(WeatheringError, match=message):
        weather_mesh(v, f, settings)


def test_whole_object_eroded_away_is_refused(box):
    v, f = box
    with pytest.raises(WeatheringError, match="removed the whole object"):
        weather_mesh(v, f, WeatherSettings(resolution=24, radius=9))


# Issue 19, item 10: the spheroidal and cavernous modes have steps, a bubble radius and durability, not an
# erosion radius and iterations; a stone they wear away is told what to change in those terms.

def plate(thickness):
    m = trimesh.creation.box(extents=(1.0, 1.0, thickness))
    return np.asarray(m.vertices), np.asarray(m.faces)


def worn_away(v, f, settings):
    with pytest.raises(WeatheringError, match="weathering removed the whole object") as caught:
        weather_mesh(v, f, settings)
    message = str(caught.value)
    assert "iterations" not in message and "erosion radius" not in message and "lower the radius" not in message
    return message


def test_a_plate_spheroidal_steps_wear_away_is_told_its_steps_and_bubble_radius():
    v, f = plate(0.2)  # 8 voxels at resolution 32
    settings = WeatherSettings(resolution=32, mode="spheroidal", steps=60, bubble_radius=4)
    message = worn_away(v, f, settings)
    assert "60 spheroidal steps wear up to 60 voxel layers from every side" in message
    assert "make its minerals more durable (a lower radius ×)" in message
    assert "lower the bubble radius (4 voxels" in message  # the ball is as wide as the plate is thick
    factor, below = (int(x) for x in re.search(r"at least (\d+)×, lower the steps below (\d+),", message).groups())
    assert factor * 4 > 60  # a lower bound: the plate is at most 8 voxels thick, 4 a side
    # the advice holds: that many steps fewer leave a stone (each wears at most a layer)
    out = weather_mesh(v, f, dataclasses.replace(settings, steps=below - 1))
    assert len(out.faces) > 0 and out.stats["voxels_after"] > 0


def test_a_thick_stone_worn_away_by_its_steps_is_told_to_lower_them():
    # The morphological message's "thick enough" branch said "lower the radius or the iterations" here.
    v, f = plate(1.0)
    message = worn_away(v, f, WeatherSettings(resolution=24, mode="spheroidal", steps=200, bubble_radius=4))
    assert "200 spheroidal steps wear up to 200 voxel layers" in message
    assert "lower the steps below 12," in message  # the cube's centre is 12 voxels from its faces
    assert "bubble radius" not in message  # the ball is smaller than the stone: it is not what wears it all


def test_pieces_dropped_after_the_steps_are_told_as_drop_fragments():
    parts = [trimesh.creation.box((0.3, 0.3, 0.3)), trimesh.creation.box((0.3, 0.3, 0.3)),
             trimesh.creation.box((0.6, 0.05, 0.05))]  # a dumbbell: the bar wears through first
    parts[0].apply_translation((-0.35, 0, 0))
    parts[1].apply_translation((0.35, 0, 0))
    m = trimesh.util.concatenate(parts)
    # (no smoothing, so the mesh's pieces are the voxels' pieces: a blur may bridge a one-voxel gap)
    settings = WeatherSettings(resolution=40, mode="spheroidal", steps=2, bubble_radius=3, drop_fragments=0.6,
                               smoothing=0.0)
    message = worn_away(m.vertices, m.faces, settings)
    assert message.endswith("its 2 spheroidal steps left only pieces smaller than Drop Fragments (0.6 of the stone), "
                            "which were dropped; lower the steps or Drop Fragments, or make its minerals more durable "
                            "(a lower radius ×)")
    kept = weather_mesh(m.vertices, m.faces, dataclasses.replace(settings, drop_fragments=0.0))
    pieces = trimesh.Trimesh(kept.vertices, kept.faces).split(only_watertight=False)
    assert len(pieces) == 2  # what the message says: the steps left the two ends, each under 0.6 of it
    stone = 2 * 0.3 ** 3 + 0.4 * 0.05 ** 2  # the two ends and the bar between them
    assert all(0 < p.volume < 0.6 * stone for p in pieces)


def test_empty_mesh_is_refused():
    with pytest.raises(WeatheringError):
        weather_mesh(np.zeros((0, 3)), np.zeros((0, 3), int), WeatherSettings())


def test_an_image_stack_is_prepared_once_per_job(box, monkeypatch):
    """The weathering asks for the material once per iteration and the attributes once more; an image
    stack must be loaded (converted to grey and checked) once for all of them."""
    from core.material import field

    calls = []
    real = field.prepare_stack
    monkeypatch.setattr(field, "prepare_stack", lambda *a: calls.append(1) or real(*a))
    images = list(np.random.default_rng(2).random((5, 12, 16)).astype(np.float32))
    s = WeatherSettings(resolution=40, radius=3, iterations=3, seed=1,
                        material=MaterialSource("image_stack", images=images, permute=True))
    v, f = box
    out = weather_mesh(v, f, s)
    assert len(calls) == 1
    assert out.stats["voxels_after"] < out.stats["voxels_before"]
    assert set(np.unique(out.mineral_index)) <= {0, 1, 2}
