"""The image-stack material read through Blender: slices oriented and ordered as the files say."""
from __future__ import annotations

import os

import bpy
import numpy as np
import pytest
from PIL import Image


def write_png(path, pixels: np.ndarray) -> None:
    Image.fromarray(pixels).save(path)


def pillow_pixels(path) -> np.ndarray:
    """The file as pillow reads it (row 0 at the top of the picture), RGB in [0, 1]."""
    with Image.open(path) as image:
        return np.asarray(image.convert("RGB"), dtype=np.float32) / 255.0


def quadrants(height=8, width=8) -> np.ndarray:
    """Top left white, top right grey, bottom half black: tells rows from columns and up from down."""
    g = np.zeros((height, width), np.uint8)
    g[: height // 2, : width // 2] = 255
    g[: height // 2, width // 2:] = 150
    return np.repeat(g[:, :, None], 3, axis=2)


def test_loaded_slices_read_as_pillow_reads_the_files(ext, tmp_path):
    rng = np.random.default_rng(3)
    for k in range(2):
        write_png(tmp_path / f"slice{k}.png", rng.integers(0, 256, size=(5, 7, 3), dtype=np.uint8))
    images = ext.operators.image_stack.load_images(str(tmp_path))
    for k, image in enumerate(images):
        assert image.shape == (5, 7, 4)
        np.testing.assert_allclose(image[..., :3], pillow_pixels(tmp_path / f"slice{k}.png"), atol=0.5 / 255)


def test_the_top_of_the_pictures_lands_at_plus_y(ext, settings, tmp_path):
    # Through the operator: a top-white stack must colour the +y side of the result with the white mineral.
    for k in range(3):
        write_png(tmp_path / f"s{k}.png", quadrants())
    settings.material_source = 'IMAGE_STACK'
    settings.image_folder = str(tmp_path)
    settings.radius = 0.0  # voxelise and remesh only: every vertex shows the material it sits on
    settings.minerals.clear()
    for name, lower, upper in (("black", 0.0, 0.3), ("grey", 0.3, 0.8), ("white", 0.8, 1.0)):
        item = settings.minerals.add()
        item.name, item.lower, item.upper = name, lower, upper
    assert bpy.ops.object.weather_stone() == {'FINISHED'}
    result = bpy.data.objects["Cube_weathered"]
    io = ext.operators.mesh_io
    index = io.read_attribute(result.data, "mineral_index")
    co = np.empty(len(result.data.vertices) * 3, dtype=np.float64)
    result.data.vertices.foreach_get("co", co)
    m = np.array([tuple(r) for r in result.matrix_world])
    world = co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
    x, y = world[:, 0], world[:, 1]
    # The cube spans [-1, 1]: the picture's top half is y > 0, its left half x < 0 (a margin of a few voxels
    # for the smoothed edges).
    top_left, top_right, bottom = (y > 0.2) & (x < -0.2), (y > 0.2) & (x > 0.2), y < -0.2
    assert top_left.sum() > 50 and top_right.sum() > 50 and bottom.sum() > 50
    assert np.all(index[top_left] == 2)
    assert np.all(index[top_right] == 1)
    assert np.all(index[bottom] == 0)


def test_slices_stack_in_natural_order(ext, tmp_path):
    # s1, s2, s10: not the lexicographic s1, s10, s2.
    for k, value in ((1, 40), (2, 120), (10, 220)):
        write_png(tmp_path / f"s{k}.png", np.full((3, 4, 3), value, np.uint8))
    names = [os.path.basename(p) for p in ext.operators.image_stack.image_files(str(tmp_path))]
    assert names == ["s1.png", "s2.png", "s10.png"]
    images = ext.operators.image_stack.load_images(str(tmp_path))
    assert [round(float(im[..., 0].mean()) * 255) for im in images] == [40, 120, 220]


@pytest.mark.parametrize("names, expected", [
    (["slice_10.png", "slice_9.png", "slice_100.png", "slice_1.png"],
     ["slice_1.png", "slice_9.png", "slice_10.png", "slice_100.png"]),
    (["b2.png", "a10.png", "a2.png", "B1.png"], ["a2.png", "a10.png", "B1.png", "b2.png"]),
    (["img007.png", "img10.png", "img8.png"], ["img007.png", "img8.png", "img10.png"]),
])
def test_natural_order_compares_numbers_as_numbers(ext, tmp_path, names, expected):
    for name in names:
        write_png(tmp_path / name, np.zeros((2, 2, 3), np.uint8))
    got = [os.path.basename(p) for p in ext.operators.image_stack.image_files(str(tmp_path))]
    assert got == expected


def test_interpolate_slices_reaches_the_material_and_the_panel(ext, settings, tmp_path):
    ops = ext.operators
    assert ops.properties.weather_settings(settings).material.interpolate is False
    settings.interpolate = True
    assert ops.properties.weather_settings(settings).material.interpolate is True
    assert "interpolate" in ext.ui.settings.MATERIAL_FIELDS['IMAGE_STACK']
    # Two slices over the cube, one black, one white: interpolated, the middle height reads grey.
    write_png(tmp_path / "s1.png", np.zeros((4, 4, 3), np.uint8))
    write_png(tmp_path / "s2.png", np.full((4, 4, 3), 255, np.uint8))
    settings.material_source = 'IMAGE_STACK'
    settings.image_folder = str(tmp_path)
    settings.radius = 0.0
    settings.minerals.clear()
    for name, lower, upper in (("black", 0.0, 0.1), ("grey", 0.1, 0.9), ("white", 0.9, 1.0)):
        item = settings.minerals.add()
        item.name, item.lower, item.upper = name, lower, upper
    assert bpy.ops.object.weather_stone() == {'FINISHED'}
    mesh = bpy.data.objects["Cube_weathered"].data
    index = ops.mesh_io.read_attribute(mesh, "mineral_index")
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float64)
    mesh.vertices.foreach_get("co", co)
    z = co.reshape(-1, 3)[:, 2] + bpy.data.objects["Cube_weathered"].matrix_world.translation.z
    middle = np.abs(z) < 0.3
    assert middle.sum() > 50 and np.all(index[middle] == 1)
