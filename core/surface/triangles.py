"""Triangle geometry on arrays of triangles: the closest point of each triangle to a point (and its
barycentric weights), the edges' Gram matrix, and the row gather the surface modules share."""
from __future__ import annotations

import numpy as np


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


def gram(e1, e2):
    """(g11, g12, g22, 1/det, ok) of each triangle's edge Gram matrix; ok false (and 1/det 0) where the
    edges are parallel within rounding: a segment or a point, which has no plane chart."""
    g11 = np.einsum("ij,ij->i", e1, e1)
    g12 = np.einsum("ij,ij->i", e1, e2)
    g22 = np.einsum("ij,ij->i", e2, e2)
    det = g11 * g22 - g12 * g12
    ok = det > 1e-12 * np.maximum(g11 * g22, 1e-300)
    return g11, g12, g22, np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0), ok


def take_rows(a, index):
    """a[index] along the first axis: np.take, several times faster than indexing for rows."""
    return a.take(index, axis=0)
