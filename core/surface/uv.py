"""UV maps on a source mesh: its islands, and the affine chart of a triangle that carries a UV past a seam.

UV maps need care at seams: a result face whose corners fall on both sides of a seam would, taken corner
by corner, span the texture between two islands. ``SurfaceMap.corner_uvs`` (:mod:`core.surface.surface_map`)
takes such a face's corners from the chart of the face's own nearest source triangle instead
(:func:`uv_chart`: its affine map extended a little past the seam).
"""
from __future__ import annotations

import numpy as np

from .nearest import SurfaceIndex
from .triangles import closest_on_triangles, gram, take_rows


# UVs closer than this are the same UV vertex (Blender's own limit for connecting UVs, STD_UV_CONNECT_LIMIT).
UV_CONNECT_LIMIT = 1e-4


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
    v0, v1 = t.ravel(), t[:, [1, 2, 0]].ravel()  # edges 01, 12, 20 of each triangle
    # Orient each edge from its lower vertex, so the UVs of its two ends compare end to end; sort by one key.
    swap = v0 > v1
    key = np.where(swap, v1, v0) * (int(t.max()) + 1) + np.where(swap, v0, v1)
    order = np.argsort(key, kind="stable")
    key = key[order]
    same = key[1:] == key[:-1]
    starts = np.flatnonzero(np.concatenate([[True], ~same]))
    sizes = np.diff(np.append(starts, len(key)))
    # A manifold edge joins two triangles; an edge with more (non-manifold) compares every pair.
    i, j = starts[sizes == 2], starts[sizes == 2] + 1
    more = [(s + x, s + y) for s, size in zip(starts[sizes > 2], sizes[sizes > 2])
            for x in range(size) for y in range(x + 1, size)]
    if more:
        i = np.concatenate([i, [x for x, _ in more]]).astype(np.int64)
        j = np.concatenate([j, [y for _, y in more]]).astype(np.int64)
    i, j = order[i], order[j]  # the edges (3 · triangle + side) of each pair
    u0, u1 = uv.reshape(-1, 2), uv[:, [1, 2, 0]].reshape(-1, 2)

    def ends(e):
        flip = swap[e][:, None]
        first, second = take_rows(u0, e), take_rows(u1, e)
        return np.where(flip, second, first), np.where(flip, first, second)

    (lo_i, hi_i), (lo_j, hi_j) = ends(i), ends(j)
    match = (uv_apart(lo_i, lo_j) <= limit) & (uv_apart(hi_i, hi_j) <= limit)
    i, j = i[match] // 3, j[match] // 3
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    graph = coo_matrix((np.ones(len(i)), (i, j)), shape=(count, count))
    return connected_components(graph, directed=False)[1].astype(np.int64)


def clean_triangles(triangles, uv, islands, vertex_count):
    """Per triangle: every vertex of it has one UV in the triangle's island (each corner there within half
    the connect limit of one of them), so any two triangles of that island agree wherever they meet."""
    tv = triangles.ravel()
    flat = uv.reshape(-1, 2)
    reference = np.zeros((vertex_count, 2))
    reference[tv] = flat
    dirty = uv_apart(flat, take_rows(reference, tv)) > 0.5 * UV_CONNECT_LIMIT
    if dirty.any():
        # A vertex on a seam: look again island by island (a cylinder's rim vertex has one UV on the
        # side and another on the cap).
        seam = np.zeros(vertex_count, dtype=bool)
        seam[tv[dirty]] = True
        at = np.flatnonzero(seam[tv])  # the corners at seam vertices
        key = islands[at // 3] * vertex_count + tv[at]
        order = np.argsort(key, kind="stable")
        at, key = at[order], key[order]
        start = np.flatnonzero(np.concatenate([[True], key[1:] != key[:-1]]))
        group = np.repeat(start, np.diff(np.append(start, len(at))))
        off = uv_apart(take_rows(flat, at), take_rows(flat, at[group])) > 0.5 * UV_CONNECT_LIMIT
        bad = np.zeros(len(start), dtype=bool)
        bad[np.searchsorted(start, group[off])] = True
        dirty = np.zeros(len(tv), dtype=bool)
        dirty[at] = np.repeat(bad, np.diff(np.append(start, len(at))))
    dirty = dirty.reshape(-1, 3)
    return ~(dirty[:, 0] | dirty[:, 1] | dirty[:, 2])


def uv_apart(x, y):
    """Largest coordinate difference of UV pairs (n, 2), by column: a reduction along a short axis is slow."""
    return np.maximum(np.abs(x[:, 0] - y[:, 0]), np.abs(x[:, 1] - y[:, 1]))


def uv_chart(src: SurfaceIndex, uv, triangles, points):
    """(UV of each point in the affine chart of its triangle, projected onto the triangle's plane; the
    chart's slope, the Frobenius norm of d(uv)/d(position))."""
    a, b, c = src.a[triangles], src.b[triangles], src.c[triangles]
    ua, ub, uc = uv[triangles, 0], uv[triangles, 1], uv[triangles, 2]
    e1, e2 = b - a, c - a
    g11, g12, g22, inv, ok = gram(e1, e2)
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
