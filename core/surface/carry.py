"""A source's surface data on a weathered result, as arrays: the mapping half of carrying UV maps, point
attributes and material indices over (``operators.transfer`` reads the source and writes the mapped arrays).

It needs no Blender, so it runs where the result's arrays are: a live preview's child process maps them
right after weathering (``core.job.process.WeatherJob`` with an input's ``carry``), and Blender's main
thread only writes the arrays it gets back. The one-shot operator maps a result it read back from its mesh
(after a decimation, say) with :func:`carry`.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .nearest import SurfaceIndex
from .surface_map import map_surface
from .uv import uv_islands


@dataclass
class CarryRequest:
    """What a result is to take from its source, in world space, and the space the result is written in."""

    vertices: np.ndarray  # (V, 3) the source's
    triangles: np.ndarray  # (T, 3)
    matrix: np.ndarray  # (4, 4) the world matrix of the result mesh's space
    voxel_size: float  # the job's: the surface index's spacing
    triangle_materials: Optional[np.ndarray] = None  # (T,) slot index per source triangle; None: not carried
    uv_maps: dict = field(default_factory=dict)  # name -> (T, 3, 2) UVs at the triangle corners
    attributes: dict = field(default_factory=dict)  # name -> (V, width) point values

    @property
    def wanted(self) -> bool:
        return bool(self.uv_maps or self.attributes or self.triangle_materials is not None)

    def to_dict(self) -> dict:
        """Plain data for the child's pipe (no deep copy of the arrays, unlike dataclasses.asdict)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


@dataclass
class Carried:
    """The mapped arrays, in the order the result mesh holds its corners, vertices and faces."""

    corner_uvs: dict = field(default_factory=dict)  # name -> (L, 2) float32
    seam_faces: dict = field(default_factory=dict)  # name -> faces that straddled a seam
    point_values: dict = field(default_factory=dict)  # name -> (V, width) float32
    face_materials: Optional[np.ndarray] = None  # (F,) int32, unclipped

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


def local_mesh(vertices, faces, inverse_matrix=None) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, faces (F, k) int64) as a mesh in the space `inverse_matrix` takes world
    space to holds them: a mirroring space gets its faces wound the other way, since its transform turns
    the winding over again on display and export."""
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(faces, dtype=np.int64)
    if faces.size == 0:
        faces = faces.reshape(0, 3)
    if inverse_matrix is not None:
        inverse_matrix = np.asarray(inverse_matrix, dtype=np.float64)
        vertices = vertices @ inverse_matrix[:3, :3].T + inverse_matrix[:3, 3]
        if np.linalg.det(inverse_matrix[:3, :3]) < 0:
            faces = faces[:, ::-1]
    return vertices, faces


def carry(request: CarryRequest, positions, corner_vertices, corner_faces, face_count: int,
          index: Optional[SurfaceIndex] = None) -> tuple[Carried, SurfaceIndex]:
    """Map the source's data onto a result mesh given by its world `positions` (V, 3), its corners' vertices
    and faces (L,) and its face count; returns the arrays and the source's index (for reuse: an aging
    sequence's steps share one)."""
    if index is None:
        index = SurfaceIndex.for_voxels(request.vertices, request.triangles, request.voxel_size)
    surface_map = map_surface(index, positions, corner_vertices, corner_faces, face_count)
    out = Carried()
    for name, uvs in request.uv_maps.items():
        islands = uv_islands(request.triangles, uvs)
        corner_uvs, straddling = surface_map.corner_uvs(uvs, islands)
        out.corner_uvs[name] = corner_uvs.astype(np.float32)
        out.seam_faces[name] = straddling
    for name, values in request.attributes.items():
        out.point_values[name] = surface_map.point_values(values).astype(np.float32)
    if request.triangle_materials is not None:
        out.face_materials = surface_map.face_values(request.triangle_materials).astype(np.int32)
    return out, index


def carry_result(request: CarryRequest, vertices, faces) -> Carried:
    """:func:`carry` for a weathered result's own arrays (world `vertices`, triangle `faces`), as its mesh
    will hold them once written into `request.matrix`'s space: the same float32 positions and corner order
    that reading the written mesh back would give, so the answer is the one-shot operator's."""
    matrix = np.asarray(request.matrix, dtype=np.float64)
    local, local_faces = local_mesh(vertices, faces, np.linalg.inv(matrix))
    world = local.astype(np.float32).astype(np.float64) @ matrix[:3, :3].T + matrix[:3, 3]
    count, corners = local_faces.shape
    corner_faces = np.repeat(np.arange(count), corners)
    return carry(request, world, local_faces.ravel(), corner_faces, count)[0]
