"""A source's surface data on a weathered result: every result vertex at its nearest source point and every
face on its nearest source triangle (:class:`SurfaceMap`), and the values, triangle values and UVs read
through it.

The result is a new surface (marching cubes) near the source's, so every value the source holds per
vertex or per corner is read at the nearest point of the source surface and interpolated there barycentrically.
"""
from __future__ import annotations

import numpy as np

from ..errors import WeatheringError
from ..parallel import THREADS, map_threads
from .nearest import Nearest, SurfaceIndex
from .triangles import take_rows
from .uv import UV_CONNECT_LIMIT, clean_triangles, uv_apart, uv_chart, uv_islands


class SurfaceMap:
    """Where a result mesh lies on a source surface: each result vertex at its nearest source point, and
    each result face on its nearest source triangle. Built by :func:`map_surface`.

    A face's own triangle (``face_triangle``) is decided only where it matters: where its corners' nearest
    triangles differ, and, for ``face_values`` and ``corner_uvs``, only for the faces whose corners' values
    or charts disagree (every other face takes the same answer from any of its corners).
    """

    def __init__(self, vertex: Nearest, positions, corner_vertices, corner_faces, face_count: int,
                 source: SurfaceIndex):
        self.vertex = vertex
        self.positions = positions  # the result's vertices (world)
        self.corner_vertices = corner_vertices
        self.corner_faces = corner_faces
        self.face_count = int(face_count)
        self.source = source
        self.corner_triangle = np.take(vertex.triangle, corner_vertices)  # each corner's vertex's nearest triangle
        n = len(corner_faces)
        # Every face a triangle (marching cubes' and Blender's results): corner 3f + i of face f.
        self._triangles = None
        if n == 3 * self.face_count and (n == 0 or (np.array_equal(corner_faces[0::3], np.arange(face_count))
                                                     and np.array_equal(corner_faces[2::3], np.arange(face_count)))):
            self._triangles = self.corner_triangle.reshape(-1, 3)
            t = self._triangles
            self._mixed = (t[:, 0] != t[:, 1]) | (t[:, 1] != t[:, 2])
        else:
            same_face = np.zeros(n, dtype=bool)
            same_face[1:] = corner_faces[1:] == corner_faces[:-1]
            changes = same_face & np.concatenate([[False], self.corner_triangle[1:] != self.corner_triangle[:-1]])
            self._mixed = np.zeros(self.face_count, dtype=bool)
            self._mixed[corner_faces[changes]] = True
        self._face_triangle = None
        self._shared = None  # for corner_uvs: the mixed faces, and whether their triangles touch pairwise

    @property
    def face_triangle(self) -> np.ndarray:
        """(F,) the source triangle nearest each face's centre, among its corners' triangles (-1 for a face
        without corners)."""
        if self._face_triangle is None:
            face_triangle = np.full(self.face_count, -1, dtype=np.int64)
            face_triangle[self.corner_faces] = self.corner_triangle  # any corner's, kept where they all agree
            mixed = np.flatnonzero(self._mixed)
            face_triangle[mixed] = self._decide(mixed)
            self._face_triangle = face_triangle
        return self._face_triangle

    def _corners(self, faces):
        """(the corner indices of `faces` (sorted face ids), face by face; how many each has)."""
        if self._triangles is not None:
            return (3 * faces[:, None] + np.arange(3)).ravel(), np.full(len(faces), 3, dtype=np.int64)
        starts = np.searchsorted(self.corner_faces, faces)
        count = np.searchsorted(self.corner_faces, faces, side="right") - starts
        offsets = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
        return np.repeat(starts, count) + offsets, count

    def _face_triangles_of(self, faces) -> np.ndarray:
        """face_triangle[faces] (sorted face ids, each with corners), deciding only these faces."""
        if self._face_triangle is not None:
            return self._face_triangle[faces]
        if self._triangles is not None:
            out = np.take(self.corner_triangle, 3 * faces)
        else:
            corners, count = self._corners(faces)
            out = self.corner_triangle[corners[np.cumsum(count) - count]]
        mixed = np.flatnonzero(self._mixed[faces])
        out[mixed] = self._decide(faces[mixed])
        return out

    def _decide(self, faces) -> np.ndarray:
        """The triangle nearest each face's centre among its corners' triangles, for `faces` (sorted ids).

        A face of the result is small beside the source's triangles (a voxel or so across), so its centre's
        nearest triangle is found among those its corners found: the one nearest the centre, projected
        exactly; the first of ties wins."""
        if not len(faces):
            return np.zeros(0, dtype=np.int64)
        if self._triangles is not None:
            return self._decide_triangles(faces)
        corners, count = self._corners(faces)
        t = self.corner_triangle[corners]
        which = np.repeat(np.arange(len(faces)), count)
        starts = np.cumsum(count) - count
        centres = np.add.reduceat(take_rows(self.positions, self.corner_vertices[corners]), starts, axis=0) / count[:, None]
        # Each triangle once per run of corners (a face's corners mostly come in runs on one triangle).
        keep = np.ones(len(t), dtype=bool)
        keep[1:] = (which[1:] != which[:-1]) | (t[1:] != t[:-1])
        which, t = which[keep], t[keep]
        d2 = self.source.distance2(take_rows(centres, which), t)
        starts = np.flatnonzero(np.concatenate([[True], which[1:] != which[:-1]]))
        lowest = np.repeat(np.minimum.reduceat(d2, starts), np.diff(np.append(starts, len(which))))
        win = np.flatnonzero(d2 == lowest)[::-1]  # the first of ties wins: assigned last
        out = np.empty(len(faces), dtype=np.int64)
        out[which[win]] = t[win]
        return out

    def _decide_triangles(self, faces) -> np.ndarray:
        """_decide for triangle faces: each corner's triangle in turn, where it differs from those before."""
        if len(faces) >= 1 << 15 and THREADS > 1:
            return np.concatenate(map_threads(self._decide_part, np.array_split(faces, THREADS)))
        return self._decide_part(faces)

    def _decide_part(self, faces) -> np.ndarray:
        t = [np.take(self.corner_triangle, 3 * faces + i) for i in range(3)]
        centres = sum(take_rows(self.positions, np.take(self.corner_vertices, 3 * faces + i)) for i in range(3)) / 3.0
        out = t[0].copy()
        best = self.source.distance2(centres, out)
        for j, fresh in ((1, t[1] != t[0]), (2, (t[2] != t[0]) & (t[2] != t[1]))):
            rows = np.flatnonzero(fresh)
            # The triangle's plane first: no nearer than it (a tie keeps the first).
            rows = rows[self.source.plane_distance2(take_rows(centres, rows), t[j][rows]) < best[rows]]
            d2 = self.source.distance2(take_rows(centres, rows), t[j][rows])
            better = d2 < best[rows]
            rows = rows[better]
            out[rows], best[rows] = t[j][rows], d2[better]
        return out

    def point_values(self, values) -> np.ndarray:
        """Per-vertex source values (V_source, ...) interpolated at each result vertex."""
        values = np.asarray(values)
        w = self.vertex.weights
        shape = (-1,) + (1,) * (values.ndim - 1)
        out = None
        for k in range(3):
            corner = np.ascontiguousarray(self.source.triangles[:, k])
            term = w[:, k].reshape(shape) * take_rows(values, take_rows(corner, self.vertex.triangle))
            out = term if out is None else out + term
        return out

    def face_values(self, values) -> np.ndarray:
        """Per-triangle source values, taken by each result face from its nearest source triangle
        (``values[face_triangle]``; decided only for the faces whose corners' triangles hold different values)."""
        values = np.asarray(values)
        if self._face_triangle is not None or self.face_count == 0:
            return values[self.face_triangle]
        if self._triangles is not None:
            at = [take_rows(values, self._triangles[:, i]) for i in range(3)]
            out = at[0].copy()

            def differ(x, y):
                return (x != y).reshape(len(x), -1).any(axis=1) if values.ndim > 1 else x != y

            faces = np.flatnonzero(differ(at[0], at[1]) | differ(at[1], at[2]))
            out[faces] = take_rows(values, self._face_triangles_of(faces))
            return out
        at = values[self.corner_triangle]
        out = np.empty((self.face_count,) + values.shape[1:], dtype=values.dtype)
        out[...] = values[-1]  # a face without corners: face_triangle -1
        out[self.corner_faces] = at
        if len(at) > 1:
            differs = (at[1:] != at[:-1]).reshape(len(at) - 1, -1).any(axis=1)
            cf = self.corner_faces
            faces = np.unique(cf[1:][differs & (cf[1:] == cf[:-1])])
            out[faces] = values[self._face_triangles_of(faces)]
        return out

    def corner_uvs(self, corner_uvs, islands=None) -> tuple[np.ndarray, int]:
        """UVs of the result's corners from the source's per-triangle-corner UVs (T, 3, 2); returns (uvs (L, 2),
        how many faces straddled a seam and took every corner from their own triangle's island).

        A corner keeps the UV at its vertex's nearest source point when that point lies on the island of
        the face's own nearest triangle and its UV continues that triangle's chart. Otherwise the face
        straddles a seam (between islands, or where one island wraps round and meets itself, as on a
        cylinder or the default cube), and every corner of it takes the UV the chart of the face's own
        nearest triangle gives at the corner: the face keeps its shape in one island.

        Only faces whose corners lie on different triangles are checked, and of those only the ones whose
        triangles do not plainly continue one chart (each pair sharing a vertex, all in one island, every
        vertex of them with one UV): for the others any choice of the face's own triangle keeps every corner.
        """
        uv = np.asarray(corner_uvs, dtype=np.float64).reshape(-1, 3, 2)
        if islands is None:
            islands = uv_islands(self.source.triangles, uv)
        islands = np.asarray(islands)
        src, cv = self.source, self.corner_vertices
        vt = self.vertex.triangle
        w = self.vertex.weights
        corner = [np.ascontiguousarray(uv[:, k]) for k in range(3)]
        own = take_rows(w[:, 0:1] * take_rows(corner[0], vt) + w[:, 1:2] * take_rows(corner[1], vt)
                    + w[:, 2:3] * take_rows(corner[2], vt), cv)
        hard = self._hard_faces(uv, islands)
        if not len(hard):
            return own, 0
        corners, count = self._corners(hard)
        ft = np.repeat(self._face_triangles_of(hard), count)  # the face's own triangle, at each of its corners
        ct = self.corner_triangle[corners]
        check = np.flatnonzero(ct != ft)  # a corner on the face's own triangle is in its chart
        stays = np.ones(len(corners), dtype=bool)
        if len(check):
            c, f = ct[check], ft[check]
            # Neighbouring triangles continue one chart when every vertex they share has one UV in both.
            shared = np.zeros(len(check), dtype=bool)
            agree = islands[c] == islands[f]
            for i in range(3):
                for j in range(3):
                    on = src.triangles[c, i] == src.triangles[f, j]
                    shared |= on
                    agree &= ~on | (uv_apart(uv[c, i], uv[f, j]) <= UV_CONNECT_LIMIT)
            stays[check] = shared & agree
            apart = check[~shared & (islands[c] == islands[f])]
            if len(apart):
                # Triangles apart from each other: the face's triangle's chart, extended to the corner's
                # point, differs from the corner's own UV by at most the change in slope times the way from
                # that triangle to the point, unless a seam lies between.
                at = self.vertex.point[cv[corners[apart]]]
                f, c = ft[apart], ct[apart]
                chart, slope = uv_chart(src, uv, f, at)
                _, own_slope = uv_chart(src, uv, c, at)
                nearest, _, _ = src.project(at, f)
                gap = np.linalg.norm(at - nearest, axis=1)
                stays[apart] = np.linalg.norm(own[corners[apart]] - chart, axis=1) \
                    <= 2.0 * gap * (slope + own_slope) + UV_CONNECT_LIMIT
        if stays.all():
            return own, 0
        bad = np.zeros(len(hard), dtype=bool)
        bad[np.repeat(np.arange(len(hard)), count)[~stays]] = True
        whole = np.repeat(bad, count)
        at = corners[whole]
        own[at], _ = uv_chart(src, uv, ft[whole], self.positions[cv[at]])
        return own, int(bad.sum())

    def _hard_faces(self, uv, islands) -> np.ndarray:
        """The faces corner_uvs checks corner by corner (sorted ids): those on more than one triangle, less
        the triangles whose corners' triangles plainly continue one chart: they touch pairwise, lie in one
        island and have the same UVs (within the connect limit) at every vertex they share."""
        mixed = np.flatnonzero(self._mixed)
        if self._triangles is None or not len(mixed):
            return mixed
        triangles = self.source.triangles
        t = [np.take(self.corner_triangle, 3 * mixed + i) for i in range(3)]
        if self._shared is None:
            # Depends on the geometry alone: computed once for every UV map. Column by column (contiguous
            # int32): at[i][a] is vertex a of corner i's triangle.
            columns = [np.ascontiguousarray(triangles[:, a], dtype=np.int32) for a in range(3)]
            at = [[columns[a][t[i]] for a in range(3)] for i in range(3)]
            touch = np.ones(len(mixed), dtype=bool)
            for i, j in _PAIRS:
                on = np.zeros(len(mixed), dtype=bool)
                for a in range(3):
                    for b in range(3):
                        on |= at[i][a] == at[j][b]
                touch &= on
            self._shared = at, touch
        at, touch = self._shared
        # Where every vertex of the three triangles has one UV in their island, they agree wherever they meet:
        # one label per triangle, its island where it is clean, its own (negative) where not.
        clean = clean_triangles(triangles, uv, islands, len(self.source.vertices))
        label = np.where(clean, islands, -1 - np.arange(len(triangles)))
        first = label.take(t[0])
        plain = touch & (first == label.take(t[1])) & (first == label.take(t[2])) & (first >= 0)
        rest = np.flatnonzero(touch & ~plain)
        rest = rest[(islands.take(t[0][rest]) == islands.take(t[1][rest]))
                    & (islands.take(t[1][rest]) == islands.take(t[2][rest]))]
        if len(rest):
            # Elsewhere compare the UVs at the vertices each pair shares.
            where = [[at[i][a][rest] for a in range(3)] for i in range(3)]
            corner = [[take_rows(uv[:, a], t[i][rest]) for a in range(3)] for i in range(3)]  # (R, 2) each
            agree = np.ones(len(rest), dtype=bool)
            for i, j in _PAIRS:
                for a in range(3):
                    for b in range(3):
                        on = where[i][a] == where[j][b]
                        agree &= ~on | (uv_apart(corner[i][a], corner[j][b]) <= UV_CONNECT_LIMIT)
            plain[rest] = agree
        return mixed[~plain]


_PAIRS = ((0, 1), (1, 2), (2, 0))


def map_surface(source: SurfaceIndex, vertices, corner_vertices, corner_faces, face_count: int,
                k: int = 2, exact: bool = False) -> SurfaceMap:
    """Map a result mesh (world vertices (V, 3); its corners as vertex and face indices (L,), each face's
    corners next to each other) onto `source`.

    One nearest-point query, for the vertices. A face of the result is small beside the source's
    triangles (a voxel or so across), so its centre's nearest triangle is found among those its corners
    found: the one nearest the centre, projected exactly (the only one when they agree), when it is asked for.
    """
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    cv = np.asarray(corner_vertices, dtype=np.int64).ravel()
    cf = np.asarray(corner_faces, dtype=np.int64).ravel()
    if len(cv) != len(cf):
        raise WeatheringError("corner vertex and face indices differ in length")
    if len(cf) and (np.any(cf[1:] < cf[:-1]) or cf.max() >= face_count):
        raise WeatheringError("corners must be grouped by face, in face order")
    near = source.nearest(v, k=k, exact=exact)
    return SurfaceMap(near, v, cv, cf, face_count, source)
