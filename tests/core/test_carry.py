"""core.surface.carry: a source's surface data mapped onto a weathered result where the result's arrays are
(a live preview's child process), in the order its written mesh holds them, the same as mapping the mesh read back."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from core.job.process import WeatherJob, python_executable
from core.job.run import weather_mesh
from core.settings import WeatherSettings
from core.surface.carry import CarryRequest, carry, carry_result, local_mesh
from core.surface.nearest import SurfaceIndex
from tests.core.test_jobs import box_mesh

SMALL = WeatherSettings(resolution=20, radius=1.5, iterations=1, smoothing=0.5)
MIRROR = np.diag([-1.0, 1.0, 1.0, 1.0]) @ np.array([[1, 0, 0, 0.3], [0, 1, 0, -0.2], [0, 0, 2, 0.1], [0, 0, 0, 1.0]])


def box_request(matrix, voxel_size=2.0 / 20):
    """A box whose UV map is (x, y) at every corner and whose one attribute is the position itself: both
    linear, so their value at a point of the surface is that point's own coordinates, whichever triangle
    it lies on (an independent reference for every corner and vertex)."""
    vertices, triangles = box_mesh((-1, -1, -1), (1, 1, 1))
    uvs = vertices[triangles][:, :, :2]
    materials = np.arange(len(triangles)) % 2
    return CarryRequest(vertices, triangles, np.asarray(matrix, np.float64), voxel_size,
                        triangle_materials=materials, uv_maps={"UVMap": uvs}, attributes={"rest": vertices})


@pytest.mark.parametrize("matrix", [np.eye(4), MIRROR], ids=["identity", "mirrored"])
def test_a_results_corners_get_the_uvs_at_their_own_vertex_in_the_written_order(matrix):
    request = box_request(matrix)
    result = weather_mesh(request.vertices, request.triangles, SMALL)
    carried = carry_result(request, result.vertices, result.faces)
    local, faces = local_mesh(result.vertices, result.faces, np.linalg.inv(matrix))
    assert faces.shape == result.faces.shape
    if np.linalg.det(matrix[:3, :3]) < 0:
        np.testing.assert_array_equal(faces, result.faces[:, ::-1])  # the written mesh's winding
    world = local @ matrix[:3, :3].T + matrix[:3, 3]
    # Every corner's UV is its own vertex's (x, y), up to how far that vertex lies off the box (a voxel at
    # an edge); in the wrong corner order (the faces not wound as the mirrored mesh holds them) the median
    # corner is a voxel off.
    error = np.abs(carried.corner_uvs["UVMap"] - world[faces.ravel()][:, :2]).max(axis=1)
    assert carried.corner_uvs["UVMap"].shape == (faces.size, 2)
    assert np.percentile(error, 90) < 1e-3 and error.max() < 1.5 * request.voxel_size
    # The attribute "rest" is the nearest point of the box: every vertex's within a voxel and a half.
    rest = carried.point_values["rest"]
    assert rest.shape == (len(local), 3) and rest.dtype == np.float32
    assert np.abs(rest - world).max() < 1.5 * request.voxel_size
    assert carried.face_materials.shape == (len(faces),) and set(np.unique(carried.face_materials)) == {0, 1}


@pytest.mark.parametrize("matrix", [np.eye(4), MIRROR], ids=["identity", "mirrored"])
def test_mapping_the_arrays_is_mapping_the_mesh_read_back(matrix):
    # What operators.transfer.carry_over does with the written mesh: float32 local positions back into world
    # space, the corners as the mesh holds them. The result's arrays must give exactly the same mapping.
    request = box_request(matrix)
    result = weather_mesh(request.vertices, request.triangles, SMALL)
    local, faces = local_mesh(result.vertices, result.faces, np.linalg.inv(matrix))
    read_back = local.astype(np.float32).astype(np.float64) @ matrix[:3, :3].T + matrix[:3, 3]
    corner_vertices = faces.astype(np.int32).ravel()
    want, _ = carry(request, read_back, corner_vertices, np.repeat(np.arange(len(faces)), 3), len(faces),
                    SurfaceIndex.for_voxels(request.vertices, request.triangles, request.voxel_size))
    got = carry_result(request, result.vertices, result.faces)
    np.testing.assert_array_equal(got.corner_uvs["UVMap"], want.corner_uvs["UVMap"])
    np.testing.assert_array_equal(got.point_values["rest"], want.point_values["rest"])
    np.testing.assert_array_equal(got.face_materials, want.face_materials)
    assert got.seam_faces == want.seam_faces


@pytest.mark.parametrize("where", ["child", "here"])
def test_a_job_maps_an_inputs_surface_where_it_weathers(where):
    request = box_request(np.eye(4))
    plain = SimpleNamespace(name="plain", vertices=request.vertices, triangles=request.triangles)
    carried = SimpleNamespace(name="carried", vertices=request.vertices, triangles=request.triangles, carry=request)
    job = WeatherJob([plain, carried], SMALL)
    if where == "child":
        assert python_executable() is not None
        job.start()
        assert job.wait(timeout=120)
    else:
        job.run()
    assert job.error is None and not job.cancelled
    assert job.carried[0] is None  # nothing asked
    want = carry_result(request, job.results[1].vertices, job.results[1].faces)
    got = job.carried[1]
    np.testing.assert_array_equal(got.corner_uvs["UVMap"], want.corner_uvs["UVMap"])
    np.testing.assert_array_equal(got.point_values["rest"], want.point_values["rest"])
    np.testing.assert_array_equal(got.face_materials, want.face_materials)
    assert got.seam_faces == want.seam_faces


def test_a_request_with_nothing_to_carry_is_not_wanted():
    vertices, triangles = box_mesh((-1, -1, -1), (1, 1, 1))
    assert not CarryRequest(vertices, triangles, np.eye(4), 0.1).wanted
    assert CarryRequest(vertices, triangles, np.eye(4), 0.1, triangle_materials=np.zeros(len(triangles))).wanted
