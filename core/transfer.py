"""Carrying a source mesh's surface data onto a weathered result: nearest points, weights, UV islands.

The result is a new surface (marching cubes) near the source's, so every value the source holds per vertex
or per corner is read at the nearest point of the source surface and interpolated there barycentrically.

Nearest points come from one structure, :class:`SurfaceIndex`: a scipy ``cKDTree`` over points sampled on
the source triangles (every point of a triangle lies within ``cover`` of one of its own samples), then an
exact point–triangle projection on the triangles whose samples the tree returns. The sampling makes the
search exact, not approximate: a triangle nearer than the best one found so far has a sample within that
distance plus ``cover``, so once the k-th returned sample lies beyond it, no triangle was missed; the few
points for which it does not get their neighbourhood searched again with more samples. Sampling at a
common spacing instead of indexing triangle centres keeps that bound tight when triangle sizes differ by
orders of magnitude (a cube's twelve faces beside a detailed bust).

UV maps need care at seams: a result face whose corners fall on both sides of a seam would, taken corner
by corner, span the texture between two islands. :func:`corner_uvs` takes such a face's corners from the
chart of the face's own nearest source triangle instead (its affine map extended a little past the seam).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import WeatheringError

# UVs closer than this are the same UV vertex (Blender's own limit for connecting UVs, STD_UV_CONNECT_LIMIT).
UV_CONNECT_LIMIT = 1e-4
# Pieces the default spacing aims at, and the most any spacing may cut a surface into.
SAMPLE_BUDGET = 1 << 14
MAX_SAMPLES = 1 << 22


def closest_on_triangles(points, a, b, c):
    """Closest point of triangle (a[i], b[i], c[i]) to points[i], for each row.

    Returns (closest (n, 3), weights (n, 3)) with closest = w0 a + w1 b + w2 c, weights ≥ 0 summing to 1.
    Ericson's region tests (Real-Time Collision Detection, 5.1.5), with degenerate triangles (segments or
    points) falling back to the nearest of their three edges.
    """
    p = np.asarray(points, dtype=np.float64)
    a, b, c = (np.asarray(x, dtype=np.float64) for x in (a, b, c))
    if len(p) <= _CHUNK:
        return _closest(p, a, b, c)
    # In pieces that stay in the cache: the work is some forty passes over each row.
    closest, weights = np.empty_like(p), np.empty_like(p)
    for start in range(0, len(p), _CHUNK):
        part = slice(start, start + _CHUNK)
        closest[part], weights[part] = _closest(p[part], a[part], b[part], c[part])
    return closest, weights


_CHUNK = 1 << 14


def _closest(p, a, b, c):
    ab, ac = b - a, c - a
    ap = p - a

    def dot(x, y):
        return np.einsum("ij,ij->i", x, y)

    d1, d2 = dot(ab, ap), dot(ac, ap)
    abab, abac, acac = dot(ab, ab), dot(ab, ac), dot(ac, ac)
    # The other four of Ericson's dot products follow from these: bp = ap - ab, cp = ap - ac.
    d3, d4 = d1 - abab, d2 - abac
    d5, d6 = d1 - abac, d2 - acac
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2

    def ratio(num, den):
        ok = den != 0
        return np.clip(np.divide(num, den, out=np.zeros_like(num), where=ok), 0.0, 1.0)

    total = va + vb + vc
    flat = np.abs(total) <= 1e-12 * np.maximum(abab * acac, 1e-300)  # degenerate: no interior
    safe = np.where(flat, 1.0, total)
    s, t = vb / safe, vc / safe  # the interior, then Ericson's regions in reverse order of precedence
    t_bc = ratio(d4 - d3, (d4 - d3) + (d5 - d6))
    for mask, ss, tt in (((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), 1.0 - t_bc, t_bc),
                         ((vb <= 0) & (d2 >= 0) & (d6 <= 0), 0.0, ratio(d2, d2 - d6)),
                         ((d6 >= 0) & (d5 <= d6), 0.0, 1.0),
                         ((vc <= 0) & (d1 >= 0) & (d3 <= 0), ratio(d1, d1 - d3), 0.0),
                         ((d3 >= 0) & (d4 <= d3), 1.0, 0.0),
                         ((d1 <= 0) & (d2 <= 0), 0.0, 0.0)):
        s, t = np.where(mask, ss, s), np.where(mask, tt, t)
    if flat.any():
        # A degenerate triangle's interior test means nothing: take its nearest edge.
        f = np.flatnonzero(flat)
        best = np.full(len(f), np.inf)
        for u, e, su, tu, sv, tv in ((a, ab, 0, 0, 1, 0), (a, ac, 0, 0, 0, 1), (b, c - b, 1, 0, 0, 1)):
            e = e[f]
            x = ratio(dot(p[f] - u[f], e), dot(e, e))
            q = u[f] + x[:, None] * e
            d = dot(p[f] - q, p[f] - q)
            better = d < best
            best = np.where(better, d, best)
            s[f] = np.where(better, su + x * (sv - su), s[f])
            t[f] = np.where(better, tu + x * (tv - tu), t[f])
    closest = a + s[:, None] * ab + t[:, None] * ac
    return closest, np.stack([1.0 - s - t, s, t], axis=1)


@dataclass
class Nearest:
    """Per query point: the nearest source triangle, the barycentric weights of the nearest point on it,
    that point (world) and its distance."""

    triangle: np.ndarray
    weights: np.ndarray
    point: np.ndarray
    distance: np.ndarray
    certified: np.ndarray  # no other triangle can be nearer (see SurfaceIndex.nearest)


class SurfaceIndex:
    """Nearest points on a triangle mesh (world units), exact, for many query points at once.

    spacing: how far apart the samples the tree indexes lie, by default about ``SAMPLE_BUDGET`` of them
    over the surface. A triangle whose edges are all shorter is represented by its centre; a larger one by
    rows of points across it from the vertex opposite its shortest edge, rows and points at most `spacing`
    apart, so a sliver costs samples in proportion to its area and length, not its length squared.
    """

    def __init__(self, vertices, triangles, spacing: float | None = None):
        v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        if len(t) == 0:
            raise WeatheringError("the source mesh has no faces to carry its surface data from")
        if t.min() < 0 or t.max() >= len(v):
            raise WeatheringError(f"source triangle indices must lie in 0..{len(v) - 1}")
        if not np.isfinite(v[t]).all():
            raise WeatheringError("the source mesh has non-finite vertex coordinates; fix them first")
        self.vertices, self.triangles = v, t
        self.a, self.b, self.c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
        area = 0.5 * np.linalg.norm(np.cross(self.b - self.a, self.c - self.a), axis=1).sum()
        if spacing is None:
            spacing = float(np.sqrt(max(area, 1e-300) / SAMPLE_BUDGET))
        edges = np.stack([np.linalg.norm(self.c - self.b, axis=1), np.linalg.norm(self.a - self.c, axis=1),
                          np.linalg.norm(self.b - self.a, axis=1)], axis=1)  # opposite a, b, c
        spacing = max(float(spacing), 1e-9 * float(edges.max()), 1e-300)
        while _sample_count(edges, spacing) > MAX_SAMPLES:
            spacing *= 1.5
        self.spacing = spacing
        self.samples, self.sample_triangle, self.cover = self._sample(edges, spacing)
        from scipy.spatial import cKDTree

        self.tree = cKDTree(self.samples)

    @classmethod
    def for_voxels(cls, vertices, triangles, voxel_size: float) -> "SurfaceIndex":
        """The index a result made at `voxel_size` is mapped with: samples two voxels apart, or, when every
        triangle is smaller than four voxels anyway, just far enough apart that each is one sample at its
        centre (fewer samples, a smaller cover)."""
        v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        spacing = 2.0 * float(voxel_size)
        if len(t) and t.min() >= 0 and t.max() < len(v):
            a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
            longest = np.sqrt(np.maximum.reduce([np.einsum("ij,ij->i", x - y, x - y)
                                                 for x, y in ((a, b), (b, c), (c, a))]))
            largest = float(longest.max())
            if np.isfinite(largest) and spacing < largest <= 2.0 * spacing:
                spacing = largest
        return cls(v, t, spacing=spacing)

    def _sample(self, edges, spacing):
        """(sample points, their triangles, cover): every point of a triangle lies within `cover` of one of
        its own samples."""
        small = edges.max(axis=1) <= spacing
        which = np.flatnonzero(small)
        centre = (self.a[which] + self.b[which] + self.c[which]) / 3.0
        cover = 0.0
        if len(which):
            cover = float(max(np.linalg.norm(x[which] - centre, axis=1).max() for x in (self.a, self.b, self.c)))
        big = np.flatnonzero(~small)
        if not len(big):
            return centre, which, cover
        # Apex: the vertex opposite the shortest edge; rows run across from it to that edge.
        corners = np.stack([self.a[big], self.b[big], self.c[big]], axis=1)
        apex = np.argmin(edges[big], axis=1)
        pick = np.arange(len(big))
        top, left, right = (corners[pick, (apex + k) % 3] for k in range(3))
        rows, across = _rows(edges[big], apex, spacing)
        row_tri = np.repeat(np.arange(len(big)), rows + 1)
        row_i = np.arange(len(row_tri)) - np.repeat(np.cumsum(rows + 1) - (rows + 1), rows + 1)
        fraction = row_i / rows[row_tri]
        width = fraction * edges[big][pick, apex][row_tri]
        points_in_row = np.where(row_i == 0, 0, np.ceil(width / spacing - 1e-9).astype(np.int64))
        points_in_row = np.maximum(points_in_row, (row_i > 0).astype(np.int64))
        sample_row = np.repeat(np.arange(len(row_tri)), points_in_row + 1)
        j = np.arange(len(sample_row)) - np.repeat(np.cumsum(points_in_row + 1) - (points_in_row + 1),
                                                   points_in_row + 1)
        tri = row_tri[sample_row]
        f = fraction[sample_row][:, None]
        along = (j / np.maximum(points_in_row[sample_row], 1))[:, None]
        start = top[tri] + f * (left[tri] - top[tri])
        end = top[tri] + f * (right[tri] - top[tri])
        grid = start + along * (end - start)
        # A point between two rows is within half a row step of the nearer row (the step measured along
        # the longer side), and within half that row's point spacing of one of its points.
        step = across / rows
        gap = np.zeros(len(big))
        np.maximum.at(gap, row_tri, np.where(points_in_row > 0, width / np.maximum(points_in_row, 1), 0.0))
        cover = max(cover, float((0.5 * step + 0.5 * gap).max()))
        return np.concatenate([centre, grid]), np.concatenate([which, big[tri]]), cover

    def nearest(self, points, k: int = 2, exact: bool = False) -> Nearest:
        """The nearest point of the surface to each of `points` (n, 3), from the triangles of its k nearest
        samples, projected exactly.

        ``Nearest.certified`` marks the points for which no other triangle can be nearer (the k-th sample
        lies farther than the best distance plus ``cover``). Any other point's distance exceeds the true
        one by at most ``cover``: the triangle of its nearest sample is never farther than that. With
        `exact` those points are searched again, with four times the samples each round, until certified.
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        n = len(p)
        k = max(1, min(int(k), len(self.samples)))
        found, index = self.tree.query(p, k=k, workers=-1)
        found, index = found.reshape(n, k), index.reshape(n, k)
        tri = self.sample_triangle[index]
        triangle = tri[:, 0].copy()
        point, weights = closest_on_triangles(p, self.a[triangle], self.b[triangle], self.c[triangle])
        best = np.einsum("ij,ij->i", point - p, point - p)
        for j in range(1, k):
            # Neighbouring samples mostly lie on the same triangle: project only onto new ones.
            rows = np.flatnonzero((tri[:, j, None] != tri[:, :j]).all(axis=1))
            t = tri[rows, j]
            q, w = closest_on_triangles(p[rows], self.a[t], self.b[t], self.c[t])
            d2 = np.einsum("ij,ij->i", q - p[rows], q - p[rows])
            better = d2 < best[rows]
            rows, t = rows[better], t[better]
            triangle[rows], point[rows], weights[rows], best[rows] = t, q[better], w[better], d2[better]
        certified = (found[:, -1] >= np.sqrt(best) + self.cover) | (k >= len(self.samples))
        if exact and not certified.all():
            self._search(p, np.flatnonzero(~certified), 4 * k, triangle, best)
            again = np.flatnonzero(~certified)
            point[again], weights[again] = closest_on_triangles(
                p[again], self.a[triangle[again]], self.b[triangle[again]], self.c[triangle[again]])
            certified[:] = True
        return Nearest(triangle, weights, point, np.sqrt(best), certified)

    def _search(self, p, todo, k, triangle, best):
        """Widen the search for the points `todo` until each is certified (see ``nearest``)."""
        while len(todo):
            k = min(k, len(self.samples))
            # Samples beyond the largest bound still needed cannot change any answer: the tree skips them.
            bound = np.nextafter(float(np.sqrt(best[todo]).max()) + self.cover, np.inf)
            found, index = self.tree.query(p[todo], k=k, distance_upper_bound=bound, workers=-1)
            found, index = found.reshape(len(todo), k), index.reshape(len(todo), k)
            self._refine(p, todo, index, triangle, best)
            complete = (found[:, -1] >= np.sqrt(best[todo]) + self.cover) | (k >= len(self.samples))
            todo = todo[~complete]
            k *= 4

    def _refine(self, p, rows, index, triangle, best):
        valid = index < len(self.samples)
        owner = np.where(valid, self.sample_triangle[np.minimum(index, len(self.samples) - 1)], -1)
        owner.sort(axis=1)
        fresh = owner >= 0
        fresh[:, 1:] &= owner[:, 1:] != owner[:, :-1]
        r, col = np.nonzero(fresh)
        tri = owner[r, col]
        q = p[rows[r]]
        closest, _ = closest_on_triangles(q, self.a[tri], self.b[tri], self.c[tri])
        d2 = np.einsum("ij,ij->i", closest - q, closest - q)
        order = np.lexsort((d2, r))
        r, tri, d2 = r[order], tri[order], d2[order]
        first = np.ones(len(r), dtype=bool)
        first[1:] = r[1:] != r[:-1]
        r, tri, d2 = r[first], tri[first], d2[first]
        target = rows[r]
        better = d2 < best[target]
        best[target[better]] = d2[better]
        triangle[target[better]] = tri[better]


def _rows(edges, apex, spacing):
    """(rows, the longer side from the apex) of each triangle's sampling: rows at most `spacing` apart
    along either side from the apex."""
    pick = np.arange(len(edges))
    sides = np.maximum(edges[pick, (apex + 1) % 3], edges[pick, (apex + 2) % 3])
    return np.maximum(np.ceil(sides / spacing - 1e-9).astype(np.int64), 1), sides


def _sample_count(edges, spacing) -> int:
    """How many samples SurfaceIndex takes at this spacing (about: rows times half the points of the
    widest row, plus one per small triangle)."""
    small = edges.max(axis=1) <= spacing
    big = edges[~small]
    if not len(big):
        return int(small.sum())
    apex = np.argmin(big, axis=1)
    rows, _ = _rows(big, apex, spacing)
    widest = np.ceil(big[np.arange(len(big)), apex] / spacing) + 1
    return int(small.sum() + ((rows + 1) * (widest + 2) / 2).sum())


def uv_islands(triangles, corner_uvs, limit: float = UV_CONNECT_LIMIT) -> np.ndarray:
    """Island number of each triangle: triangles sharing an edge whose two ends have the same UVs (within
    `limit`) on both sides are in one island.

    triangles: (T, 3) vertex indices; corner_uvs: (T, 3, 2), the UV at each triangle corner.
    """
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    uv = np.asarray(corner_uvs, dtype=np.float64).reshape(-1, 3, 2)
    count = len(t)
    if count == 0:
        return np.zeros(0, dtype=np.int64)
    ends = np.array([(0, 1), (1, 2), (2, 0)])
    tri = np.repeat(np.arange(count), 3)
    v0, v1 = t[:, ends[:, 0]].ravel(), t[:, ends[:, 1]].ravel()
    u0, u1 = uv[:, ends[:, 0]].reshape(-1, 2), uv[:, ends[:, 1]].reshape(-1, 2)
    # Orient each edge from its lower vertex, so the UVs of its two ends compare end to end.
    swap = v0 > v1
    lo, hi = np.where(swap, v1, v0), np.where(swap, v0, v1)
    ulo, uhi = np.where(swap[:, None], u1, u0), np.where(swap[:, None], u0, u1)
    order = np.lexsort((hi, lo))
    lo, hi, tri, ulo, uhi = lo[order], hi[order], tri[order], ulo[order], uhi[order]
    same = (lo[1:] == lo[:-1]) & (hi[1:] == hi[:-1])
    starts = np.flatnonzero(np.concatenate([[True], ~same]))
    sizes = np.diff(np.append(starts, len(lo)))
    # A manifold edge joins two triangles; an edge with more (non-manifold) compares every pair.
    i, j = starts[sizes == 2], starts[sizes == 2] + 1
    more = [(s + x, s + y) for s, size in zip(starts[sizes > 2], sizes[sizes > 2])
            for x in range(size) for y in range(x + 1, size)]
    if more:
        i = np.concatenate([i, [x for x, _ in more]]).astype(np.int64)
        j = np.concatenate([j, [y for _, y in more]]).astype(np.int64)
    match = (np.abs(ulo[i] - ulo[j]).max(axis=1, initial=0.0) <= limit) & \
        (np.abs(uhi[i] - uhi[j]).max(axis=1, initial=0.0) <= limit)
    i, j = tri[i[match]], tri[j[match]]
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    graph = coo_matrix((np.ones(len(i)), (i, j)), shape=(count, count))
    return connected_components(graph, directed=False)[1].astype(np.int64)


@dataclass
class SurfaceMap:
    """Where a result mesh lies on a source surface: each result vertex at its nearest source point, and
    each result face on its nearest source triangle. Built by :func:`map_surface`."""

    vertex: Nearest
    face_triangle: np.ndarray  # (F,) the source triangle nearest each face's centre
    positions: np.ndarray  # the result's vertices (world)
    corner_vertices: np.ndarray
    corner_faces: np.ndarray
    source: SurfaceIndex

    def point_values(self, values) -> np.ndarray:
        """Per-vertex source values (V_source, ...) interpolated at each result vertex."""
        values = np.asarray(values)
        at = values[self.source.triangles[self.vertex.triangle]]  # (V, 3, ...)
        if values.ndim == 1:
            return np.einsum("vk,vk->v", self.vertex.weights, at)
        return np.einsum("vk,vk...->v...", self.vertex.weights, at)

    def face_values(self, values) -> np.ndarray:
        """Per-triangle source values, taken by each result face from its nearest source triangle."""
        return np.asarray(values)[self.face_triangle]

    def corner_uvs(self, corner_uvs, islands=None) -> tuple[np.ndarray, int]:
        """UVs of the result's corners from the source's per-triangle-corner UVs (T, 3, 2); returns (uvs (L, 2),
        how many faces straddled a seam and took every corner from their own triangle's island).

        A corner keeps the UV at its vertex's nearest source point when that point lies on the island of
        the face's own nearest triangle and its UV continues that triangle's chart. Otherwise the face
        straddles a seam (between islands, or where one island wraps round and meets itself, as on a
        cylinder or the default cube), and every corner of it takes the UV the chart of the face's own
        nearest triangle gives at the corner: the face keeps its shape in one island.
        """
        uv = np.asarray(corner_uvs, dtype=np.float64).reshape(-1, 3, 2)
        if islands is None:
            islands = uv_islands(self.source.triangles, uv)
        islands = np.asarray(islands)
        src, cv, cf = self.source, self.corner_vertices, self.corner_faces
        own = np.einsum("vk,vkd->vd", self.vertex.weights, uv[self.vertex.triangle])[cv]
        ft = self.face_triangle[cf]  # the face's own triangle, at each of its corners
        ct = self.vertex.triangle[cv]
        check = np.flatnonzero(ct != ft)  # a corner on the face's own triangle is in its chart
        stays = np.ones(len(cv), dtype=bool)
        if len(check):
            c, f = ct[check], ft[check]
            # Neighbouring triangles continue one chart when every vertex they share has one UV in both.
            shared = np.zeros(len(check), dtype=bool)
            agree = islands[c] == islands[f]
            for i in range(3):
                for j in range(3):
                    on = src.triangles[c, i] == src.triangles[f, j]
                    shared |= on
                    agree &= ~on | (_apart(uv[c, i], uv[f, j]) <= UV_CONNECT_LIMIT)
            stays[check] = shared & agree
            apart = check[~shared & (islands[c] == islands[f])]
            if len(apart):
                # Triangles apart from each other: the face's triangle's chart, extended to the corner's
                # point, differs from the corner's own UV by at most the change in slope times the way from
                # that triangle to the point, unless a seam lies between.
                at = self.vertex.point[cv[apart]]
                f, c = ft[apart], ct[apart]
                chart, slope = _chart(src, uv, f, at)
                _, own_slope = _chart(src, uv, c, at)
                nearest, _ = closest_on_triangles(at, src.a[f], src.b[f], src.c[f])
                gap = np.linalg.norm(at - nearest, axis=1)
                stays[apart] = np.linalg.norm(own[apart] - chart, axis=1) <= 2.0 * gap * (slope + own_slope) \
                    + UV_CONNECT_LIMIT
        if stays.all():
            return own, 0
        faces = np.unique(cf[~stays])
        whole = np.isin(cf, faces)
        own[whole], _ = _chart(src, uv, ft[whole], self.positions[cv[whole]])
        return own, int(len(faces))


def _apart(x, y):
    """Largest coordinate difference of UV pairs (n, 2), by column: a reduction along a short axis is slow."""
    return np.maximum(np.abs(x[:, 0] - y[:, 0]), np.abs(x[:, 1] - y[:, 1]))


def _chart(src: SurfaceIndex, uv, triangles, points):
    """(UV of each point in the affine chart of its triangle, projected onto the triangle's plane; the
    chart's slope, the Frobenius norm of d(uv)/d(position))."""
    a, b, c = src.a[triangles], src.b[triangles], src.c[triangles]
    ua, ub, uc = uv[triangles, 0], uv[triangles, 1], uv[triangles, 2]
    e1, e2 = b - a, c - a
    g11 = np.einsum("ij,ij->i", e1, e1)
    g12 = np.einsum("ij,ij->i", e1, e2)
    g22 = np.einsum("ij,ij->i", e2, e2)
    det = g11 * g22 - g12 * g12
    ok = det > 1e-12 * np.maximum(g11 * g22, 1e-300)
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    points = np.asarray(points, dtype=np.float64)
    x = points - a
    r1, r2 = np.einsum("ij,ij->i", e1, x), np.einsum("ij,ij->i", e2, x)
    s = (g22 * r1 - g12 * r2) * inv
    t = (g11 * r2 - g12 * r1) * inv
    du, dv = ub - ua, uc - ua
    chart = ua + s[:, None] * du + t[:, None] * dv
    if not ok.all():
        # A degenerate triangle has no chart: the UV at the nearest point on it.
        bad = ~ok
        _, w = closest_on_triangles(points[bad], a[bad], b[bad], c[bad])
        chart[bad] = w[:, :1] * ua[bad] + w[:, 1:2] * ub[bad] + w[:, 2:] * uc[bad]
    # |J|_F² = trace(D G⁻¹ Dᵀ), D = [du dv], G the Gram matrix of the edges (EᵀE).
    trace = (g22 * np.einsum("ij,ij->i", du, du) - 2 * g12 * np.einsum("ij,ij->i", du, dv)
             + g11 * np.einsum("ij,ij->i", dv, dv)) * inv
    return chart, np.sqrt(np.maximum(trace, 0.0))


def map_surface(source: SurfaceIndex, vertices, corner_vertices, corner_faces, face_count: int,
                k: int = 2, exact: bool = False) -> SurfaceMap:
    """Map a result mesh (world vertices (V, 3); its corners as vertex and face indices (L,), each face's
    corners next to each other) onto `source`.

    One nearest-point query, for the vertices. A face of the result is small beside the source's
    triangles (a voxel or so across), so its centre's nearest triangle is found among those its corners
    found: the one nearest the centre, projected exactly (the only one when they agree).
    """
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    cv = np.asarray(corner_vertices, dtype=np.int64).ravel()
    cf = np.asarray(corner_faces, dtype=np.int64).ravel()
    if len(cv) != len(cf):
        raise WeatheringError("corner vertex and face indices differ in length")
    if len(cf) and (np.any(np.diff(cf) < 0) or cf.max() >= face_count):
        raise WeatheringError("corners must be grouped by face, in face order")
    near = source.nearest(v, k=k, exact=exact)
    candidate = near.triangle[cv]
    face_triangle = np.full(face_count, -1, dtype=np.int64)
    face_triangle[cf] = candidate  # any corner's, kept where they all agree
    # A corner whose triangle differs from the one before it in the same face marks a face to decide.
    same_face = np.zeros(len(cf), dtype=bool)
    same_face[1:] = cf[1:] == cf[:-1]
    changes = same_face & np.concatenate([[False], candidate[1:] != candidate[:-1]])
    differ = np.zeros(face_count, dtype=bool)
    differ[cf[changes]] = True
    pick = np.flatnonzero(differ[cf])
    if len(pick):
        f, t = cf[pick], candidate[pick]
        starts = np.flatnonzero(np.concatenate([[True], f[1:] != f[:-1]]))
        count = np.diff(np.append(starts, len(f)))
        centres = np.add.reduceat(v[cv[pick]], starts, axis=0) / count[:, None]
        which = np.repeat(np.arange(len(starts)), count)
        # Each triangle once per run of corners (a face's corners mostly come in runs on one triangle).
        keep = ~same_face[pick] | changes[pick]
        f, t, centre = f[keep], t[keep], centres[which[keep]]
        closest, _ = closest_on_triangles(centre, source.a[t], source.b[t], source.c[t])
        d2 = np.einsum("ij,ij->i", closest - centre, closest - centre)
        starts = np.flatnonzero(np.concatenate([[True], f[1:] != f[:-1]]))
        lowest = np.repeat(np.minimum.reduceat(d2, starts), np.diff(np.append(starts, len(f))))
        win = np.flatnonzero(d2 == lowest)[::-1]  # the first of ties wins: assigned last
        face_triangle[f[win]] = t[win]
    return SurfaceMap(near, face_triangle, v, cv, cf, source)
