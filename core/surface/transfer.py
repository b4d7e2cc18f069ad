"""Carrying a source mesh's surface data onto a weathered result: nearest points, weights, UV islands.

The result is a new surface (marching cubes) near the source's, so every value the source holds per vertex
or per corner is read at the nearest point of the source surface and interpolated there barycentrically.

Nearest points come from one structure, :class:`SurfaceIndex`, by one of two exact searches. For a
source of few, wide triangles (a low-poly asset: many result points per triangle) cells of the points'
bounding box, coarse to fine, keep the triangles that can be nearest any point in them, and each point is
projected onto its cell's few. Otherwise a scipy ``cKDTree`` over points sampled on the source triangles
(every point of a triangle lies within ``cover`` of one of its own samples), then an exact point–triangle
projection on the triangles whose samples the tree returns. The sampling makes the search exact, not
approximate: a triangle nearer than the best one found so far has a sample within that distance plus
``cover``, so once the k-th returned sample lies beyond it, no triangle was missed; the few points for
which it does not get their neighbourhood searched again with more samples. Sampling at a common spacing
instead of indexing triangle centres keeps that bound tight when triangle sizes differ by orders of
magnitude (a cube's twelve faces beside a detailed bust).

UV maps need care at seams: a result face whose corners fall on both sides of a seam would, taken corner
by corner, span the texture between two islands. :func:`corner_uvs` takes such a face's corners from the
chart of the face's own nearest source triangle instead (its affine map extended a little past the seam).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import WeatheringError
from ..parallel import THREADS, map_threads

# UVs closer than this are the same UV vertex (Blender's own limit for connecting UVs, STD_UV_CONNECT_LIMIT).
UV_CONNECT_LIMIT = 1e-4
# The exact search by cells (SurfaceIndex._nearest_by_cells) instead of the tree: for at least this many
# points, this many points per source triangle, at most this many (cell, triangle) pairs per point at any
# level, and a bounding grid of at most this many cells.
CELL_MIN_POINTS = 1 << 12
CELL_POINTS_PER_TRIANGLE = 16
# ... and triangles at least this many spacings wide (the mean smallest altitude, by area): a cell beside
# narrow triangles (a many-sided column's slivers) keeps so many that the tree answers sooner.
CELL_MIN_WIDTH = 2.0
# The finest cells are this many spacings across (two: four voxels for an index for_voxels).
CELL_LEAF = 2.0
CELL_PAIR_BUDGET = 4
CELL_MAX_GRID = 1 << 26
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
# Rows SurfaceIndex.project and distance2 take at a time.
_ROWS = 1 << 16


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
        self._setup(vertices, triangles, spacing, snap=False)

    def _setup(self, vertices, triangles, spacing, snap):
        v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        if len(t) == 0:
            raise WeatheringError("the source mesh has no faces to carry its surface data from")
        if t.min() < 0 or t.max() >= len(v):
            raise WeatheringError(f"source triangle indices must lie in 0..{len(v) - 1}")
        self.vertices, self.triangles = v, t
        self.a, self.b, self.c = (_take(v, np.ascontiguousarray(t[:, k])) for k in range(3))
        if not (np.isfinite(self.a).all() and np.isfinite(self.b).all() and np.isfinite(self.c).all()):
            raise WeatheringError("the source mesh has non-finite vertex coordinates; fix them first")
        # Per triangle, column by column (a gather of each is contiguous and fast).
        self._columns = list(np.ascontiguousarray(_plane_data(self.a, self.b, self.c).T))
        self._edge_columns = list(np.ascontiguousarray(_edge_data(self.a, self.b, self.c).T))
        areas = 0.5 * self._columns[16]
        area = areas.sum()
        if spacing is None:
            spacing = float(np.sqrt(max(area, 1e-300) / SAMPLE_BUDGET))
        e = self._edge_columns  # squared lengths of bc, ac, ab: the edges opposite a, b, c
        edges = np.sqrt(np.stack([e[9], e[3], e[1]], axis=1))
        longest = np.maximum(np.maximum(edges[:, 0], edges[:, 1]), edges[:, 2])
        if snap and spacing < float(longest.max()) <= 2.0 * spacing:
            spacing = float(longest.max())
        spacing = max(float(spacing), 1e-9 * float(longest.max()), 1e-300)
        while _sample_count(edges, spacing) > MAX_SAMPLES:
            spacing *= 1.5
        self.spacing = spacing
        self._lengths, self._tree = edges, None
        # How wide the triangles are, by area: the mean of their smallest altitude, in spacings.
        altitude = 2.0 * areas / np.maximum(longest, 1e-300)
        self._width = float((areas * altitude).sum() / max(area, 1e-300)) / spacing

    # The samples and their tree are made when first needed: a query the cells answer needs neither.
    @property
    def samples(self) -> np.ndarray:
        return self._sampled()[0]

    @property
    def sample_triangle(self) -> np.ndarray:
        return self._sampled()[1]

    @property
    def cover(self) -> float:
        return self._sampled()[2]

    @property
    def tree(self):
        return self._sampled()[3]

    def _sampled(self):
        if self._tree is None:
            from scipy.spatial import cKDTree

            samples, owner, cover = self._sample(self._lengths, self.spacing)
            # An unbalanced tree builds in half the time and answers as fast for points on a surface.
            self._tree = samples, owner, cover, cKDTree(samples, balanced_tree=False, compact_nodes=False)
        return self._tree

    @classmethod
    def for_voxels(cls, vertices, triangles, voxel_size: float) -> "SurfaceIndex":
        """The index a result made at `voxel_size` is mapped with: samples two voxels apart, or, when every
        triangle is smaller than four voxels anyway, just far enough apart that each is one sample at its
        centre (fewer samples, a smaller cover)."""
        index = cls.__new__(cls)
        index._setup(vertices, triangles, 2.0 * float(voxel_size), snap=True)
        return index

    def _sample(self, edges, spacing):
        """(sample points, their triangles, cover): every point of a triangle lies within `cover` of one of
        its own samples."""
        small = np.maximum(np.maximum(edges[:, 0], edges[:, 1]), edges[:, 2]) <= spacing
        which = np.flatnonzero(small)
        a, b, c = (_take(x, which) for x in (self.a, self.b, self.c))
        centre = (a + b + c) / 3.0
        cover = 0.0
        if len(which):
            cover = float(np.sqrt(max(np.einsum("ij,ij->i", x - centre, x - centre).max() for x in (a, b, c))))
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

    def nearest(self, points, k: int = 2, exact: bool = False, method: str = "auto") -> Nearest:
        """The nearest point of the surface to each of `points` (n, 3), from the triangles of its k nearest
        samples, projected exactly.

        ``Nearest.certified`` marks the points for which no other triangle can be nearer (the k-th sample
        lies farther than the best distance plus ``cover``). Any other point's distance exceeds the true
        one by at most ``cover``: the triangle of its nearest sample is never farther than that. With
        `exact` those points are searched again, with four times the samples each round, until certified.

        method: ``"auto"`` lets the cells answer instead (see ``_nearest_by_cells``: every point exact and
        certified, whatever `k` and `exact`) for at least ``CELL_POINTS_PER_TRIANGLE`` points per triangle
        of triangles ``CELL_MIN_WIDTH`` spacings wide or more; ``"tree"`` always asks the tree, ``"cells"``
        the cells whenever their budget allows.
        """
        if method not in ("auto", "tree", "cells"):
            raise WeatheringError(f"unknown nearest-point method '{method}': use 'auto', 'tree' or 'cells'")
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        n = len(p)
        if method == "cells" and n or method == "auto" and n >= CELL_MIN_POINTS \
                and len(self.triangles) * CELL_POINTS_PER_TRIANGLE <= n and self._width >= CELL_MIN_WIDTH:
            cells = self._nearest_by_cells(p)
            if cells is not None:
                triangle, point, weights, best = cells
                return Nearest(triangle, weights, point, np.sqrt(best), np.ones(n, dtype=bool))
        k = max(1, min(int(k), len(self.samples)))
        found, index = self.tree.query(p, k=k, workers=-1)
        found, index = found.reshape(n, k), index.reshape(n, k)
        tri = self.sample_triangle[index]
        # The projections in two halves on two threads (numpy releases the GIL on arrays this long).
        parts = np.array_split(np.arange(n), THREADS) if n >= 1 << 15 else [np.arange(n)]
        answers = map_threads(lambda rows: self._project_candidates(_take(p, rows), _take(tri, rows)), parts)
        triangle, point, weights, best = (np.concatenate(x) for x in zip(*answers)) if len(parts) > 1 \
            else answers[0]
        certified = (found[:, -1] >= np.sqrt(best) + self.cover) | (k >= len(self.samples))
        if exact and not certified.all():
            self._search(p, np.flatnonzero(~certified), 4 * k, triangle, best)
            again = np.flatnonzero(~certified)
            point[again], weights[again] = closest_on_triangles(
                p[again], self.a[triangle[again]], self.b[triangle[again]], self.c[triangle[again]])
            certified[:] = True
        return Nearest(triangle, weights, point, np.sqrt(best), certified)

    def _nearest_by_cells(self, p):
        """(triangle, point, weights, squared distance) of each point's nearest triangle, exactly, by cells
        instead of the tree, or None when the cells would hold too many candidates (a dense source).

        The points' bounding box is cut into cells ``CELL_LEAF`` spacings across, and those holding points
        into coarser ones by halving, up to where every cell can try every triangle. Going down, a cell
        keeps the triangles its parent kept that lie within d + 2r of its centre (d the nearest of them, r
        the cell's half-diagonal): a point of the cell is within d + r of that nearest one, so no other
        triangle can be nearer it. Each point then tries its cell's triangles, skipping those farther from
        the centre than its best distance plus its own distance from the centre.
        """
        n, m = len(p), len(self.triangles)
        budget = CELL_PAIR_BUDGET * n + (1 << 16)
        lo, hi = _column_min(p), _column_max(p)
        corners = (self.a, self.b, self.c)
        low = np.minimum.reduce([_column_min(x) for x in corners])
        high = np.maximum.reduce([_column_max(x) for x in corners])
        extent = max(float((hi - lo).max()), float((high - low).max()))
        # distance2's rounding, far over: 1e-7 of the extent of the points and the source.
        slack = 1e-7 * (extent + float(np.abs(lo).max()) + 1e-300)
        leaf = CELL_LEAF * float(self.spacing)
        q = np.floor((p - lo) / leaf).astype(np.int64)
        dims = _column_max(q) + 1
        if float(np.prod(dims.astype(np.float64))) > CELL_MAX_GRID:
            return None
        key = np.ravel_multi_index(q.T, dims)
        cells, point_cell = _occupied(key, int(np.prod(dims)))
        # Bottom up: each level's occupied cells (coordinates) and the parent of each.
        levels = [np.stack(np.unravel_index(cells, dims), axis=1)]
        parents = []
        # Up to where trying every triangle costs little beside the points' own projections.
        while len(levels[-1]) * m > n // 8 and dims.max() > 1:
            dims = (dims + 1) // 2
            coarse, parent = _occupied(np.ravel_multi_index((levels[-1] // 2).T, dims), int(np.prod(dims)))
            levels.append(np.stack(np.unravel_index(coarse, dims), axis=1))
            parents.append(parent)
        if len(levels[-1]) * m > budget:
            return None
        # Top down: every triangle for each top cell, then what each child keeps.
        cell = np.repeat(np.arange(len(levels[-1])), m)
        tri = np.tile(np.arange(m), len(levels[-1]))
        for level in range(len(levels) - 1, -1, -1):
            size = leaf * 2.0 ** level
            centres = lo + (levels[level] + 0.5) * size
            d = np.sqrt(self._distance2_threads(_take(centres, cell), tri))
            count = np.bincount(cell, minlength=len(centres))
            start = np.cumsum(count) - count
            nearest = np.minimum.reduceat(d, start)
            # Rounding of the distances: a relative margin far above float64's.
            reach = nearest + size * np.sqrt(3.0) * (1 + 1e-9) + slack  # 2r, r the half-diagonal
            keep = d <= reach[cell]
            cell, tri, d = cell[keep], tri[keep], d[keep]
            if level == 0:
                break
            count = np.bincount(cell, minlength=len(centres))
            start = np.cumsum(count) - count
            parent = parents[level - 1]
            each = count[parent]
            if int(each.sum()) > budget:
                return None
            offsets = np.arange(int(each.sum())) - np.repeat(np.cumsum(each) - each, each)
            pick = np.repeat(start[parent], each) + offsets
            cell, tri = np.repeat(np.arange(len(parent)), each), tri[pick]
        count = np.bincount(cell, minlength=len(centres))
        start = np.cumsum(count) - count
        # Each cell's candidates nearest its centre first: the first usually wins, and once one lies too far
        # from the centre for a point, so do all after it.
        # (One key: cell · span + d, whose rounding, under 1e-9 of the extent for a million cells, is far
        # below the slack the points' pruning allows.)
        span = 2.0 * float(d.max()) + 1e-6 * extent + 1e-300
        order = np.argsort(cell * span + d, kind="stable")
        tri, d = tri[order], d[order]

        def solve(rows):
            at, own = _take(p, rows), point_cell[rows]
            offset = at - _take(centres, own)
            from_centre = np.sqrt(np.einsum("ij,ij->i", offset, offset)) + slack
            begin, many = start[own], count[own]
            triangle = tri[begin]
            point, weights, best, left = self.project(at, triangle, defer=True)
            reach = np.sqrt(best) + from_centre  # a candidate farther than this from the centre cannot win
            # Candidate j of every point still in the running, in turn; the nearest so far projected at the end.
            todo = np.flatnonzero(many > 1)
            found, won = best.copy(), triangle.copy()
            for j in range(1, int(many.max(initial=1))):
                pair = begin[todo] + j
                alive = d[pair] < reach[todo]
                todo, pair = todo[alive], pair[alive]
                if not len(todo):
                    break
                t = tri[pair]
                # The candidate's plane, a lower bound of its distance, rules out most (a tie too).
                q = _take(at, todo)
                near = np.flatnonzero(self.plane_distance2(q, t) < found[todo])
                rows, t = todo[near], t[near]
                d2 = self.distance2(_take(q, near), t)
                better = d2 < found[rows]
                r = rows[better]
                found[r], won[r] = d2[better], t[better]
                reach[r] = np.sqrt(d2[better]) + from_centre[r]
                todo = todo[many[todo] > j + 1]
            # Where another candidate may beat the first (distance2's rounding aside), or the first was
            # left (its foot outside): the winner projected exactly.
            r = np.flatnonzero((won != triangle) | left)
            q, w, e2 = self.project(_take(at, r), won[r])
            take = (won[r] == triangle[r]) | (e2 < best[r])
            rt = r[take]
            triangle[rt], point[rt], weights[rt], best[rt] = won[rt], q[take], w[take], e2[take]
            r = r[~take & left[r]]  # the first was nearer after all
            point[r], weights[r], best[r] = self.project(_take(at, r), triangle[r])
            return triangle, point, weights, best

        parts = np.array_split(np.arange(n), THREADS) if n >= 1 << 15 else [np.arange(n)]
        answers = map_threads(solve, parts)
        return tuple(np.concatenate(x) for x in zip(*answers)) if len(parts) > 1 else answers[0]

    def _distance2_threads(self, p, t):
        if len(p) < 1 << 15 or THREADS == 1:
            return self.distance2(p, t)
        parts = np.array_split(np.arange(len(p)), THREADS)
        return np.concatenate(map_threads(lambda rows: self.distance2(_take(p, rows), t[rows]), parts))

    def distance2(self, points, triangles):
        """Squared distance of points[i] to triangle triangles[i], without the closest point: the plane's
        distance where its foot falls inside, else the nearest of the three edges (clamped). Rounding can
        move it by about 1e-16 of the squared distance to the triangle's first corner."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        t = np.asarray(triangles, dtype=np.int64).ravel()
        if len(p) > _ROWS:
            out = np.empty(len(p))
            for begin in range(0, len(p), _ROWS):
                part = slice(begin, begin + _ROWS)
                out[part] = self.distance2(p[part], t[part])
            return out
        x, y, z, d1, d2, s, tt, h, inside, _ = self._foot(p, t)
        e = [column.take(t) for column in self._edge_columns]
        ap2 = x * x + y * y + z * z
        u = np.clip(d1 * e[0], 0.0, 1.0)
        best = ap2 - u * (2.0 * d1 - u * e[1])  # edge ab
        u = np.clip(d2 * e[2], 0.0, 1.0)
        np.minimum(best, ap2 - u * (2.0 * d2 - u * e[3]), out=best)  # edge ac
        d3 = x * e[4] + y * e[5] + z * e[6] - e[7]  # (p - b)·(c - b)
        bp2 = ap2 - 2.0 * d1 + e[1]
        u = np.clip(d3 * e[8], 0.0, 1.0)
        np.minimum(best, bp2 - u * (2.0 * d3 - u * e[9]), out=best)  # edge bc
        return np.maximum(np.where(inside, h * h, best), 0.0)

    def plane_distance2(self, points, triangles):
        """Squared distance of points[i] to the plane of triangle triangles[i] (0 for a degenerate one): a
        lower bound of ``distance2``."""
        c, t = self._columns, np.asarray(triangles, dtype=np.int64).ravel()
        h = (points[:, 0] - c[0].take(t)) * c[11].take(t) + (points[:, 1] - c[1].take(t)) * c[12].take(t) \
            + (points[:, 2] - c[2].take(t)) * c[13].take(t)
        return h * h

    def _foot(self, p, t):
        """(p - a by coordinate, its dot products with ab and ac, the foot's (s, t) on ab, ac, the signed
        distance to the plane, whether the foot lies inside, the unit normal by coordinate) for points p on
        triangles t."""
        g = [column.take(t) for column in self._columns]
        x, y, z = p[:, 0] - g[0], p[:, 1] - g[1], p[:, 2] - g[2]
        d1 = x * g[3] + y * g[4] + z * g[5]
        d2 = x * g[6] + y * g[7] + z * g[8]
        # (s, t) = G⁻¹ (d1, d2): G⁻¹ = [[g9, g10], [g10, g14]], zero for a degenerate triangle.
        s = g[9] * d1 + g[10] * d2
        tt = g[10] * d1 + g[14] * d2
        inside = (s >= 0) & (tt >= 0) & (s + tt <= 1) & (g[15] > 0)
        h = x * g[11] + y * g[12] + z * g[13]
        return x, y, z, d1, d2, s, tt, h, inside, (g[11], g[12], g[13])

    def project(self, points, triangles, defer: bool = False):
        """(closest point (n, 3), weights (n, 3), squared distance (n,)) of points[i] on triangle
        triangles[i]: the plane's foot where it falls inside the triangle, Ericson's region tests for
        the rest (and for degenerate triangles).

        defer: leave the rest to the caller, returning a fourth array, True where it is left (its squared
        distance from ``distance2``, its point and weights not set): a point whose foot misses its first
        triangle is mostly nearer another."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        t = np.asarray(triangles, dtype=np.int64).ravel()
        if len(p) > _ROWS:
            # In pieces that stay in the cache.
            closest, weights, d2 = np.empty_like(p), np.empty_like(p), np.empty(len(p))
            left = np.zeros(len(p), dtype=bool)
            for begin in range(0, len(p), _ROWS):
                part = slice(begin, begin + _ROWS)
                answer = self.project(p[part], t[part], defer)
                closest[part], weights[part], d2[part] = answer[:3]
                if defer:
                    left[part] = answer[3]
            return (closest, weights, d2, left) if defer else (closest, weights, d2)
        _, _, _, _, _, s, tt, h, inside, (nx, ny, nz) = self._foot(p, t)
        closest = np.stack([p[:, 0] - h * nx, p[:, 1] - h * ny, p[:, 2] - h * nz], axis=1)
        weights = np.stack([1.0 - s - tt, s, tt], axis=1)
        d2 = h * h
        out = np.flatnonzero(~inside)
        if defer:
            d2[out] = self.distance2(_take(p, out), t[out])
            return closest, weights, d2, ~inside
        if len(out):
            at, tri = _take(p, out), t[out]
            q, w = closest_on_triangles(at, _take(self.a, tri), _take(self.b, tri), _take(self.c, tri))
            closest[out], weights[out] = q, w
            e = q - at
            d2[out] = np.einsum("ij,ij->i", e, e)
        return closest, weights, d2

    def _project_candidates(self, p, tri):
        """(triangle, point, weights, squared distance) of each point's nearest among its candidate
        triangles tri (n, k), the first column first."""
        triangle = tri[:, 0].copy()
        point, weights, best = self.project(p, triangle)
        for j in range(1, tri.shape[1]):
            # Neighbouring samples mostly lie on the same triangle: project only onto new ones, and only
            # where the new triangle's plane is nearer than the best so far (a lower bound of its distance).
            fresh = tri[:, j] != tri[:, 0]
            for i in range(1, j):
                fresh &= tri[:, j] != tri[:, i]
            rows = np.flatnonzero(fresh)
            t = tri[rows, j]
            at = _take(p, rows)
            near = self.plane_distance2(at, t) < best[rows]
            rows, t = rows[near], t[near]
            q, w, d2 = self.project(at[near], t)
            better = d2 < best[rows]
            rows, t = rows[better], t[better]
            triangle[rows], point[rows], weights[rows], best[rows] = t, q[better], w[better], d2[better]
        return triangle, point, weights, best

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


def _edge_data(a, b, c):
    """Per triangle, what ``SurfaceIndex.distance2`` needs beside ``_plane_data``: 1/|ab|², |ab|², 1/|ac|²,
    |ac|², bc (4–6), ab·bc, 1/|bc|², |bc|² (an inverse is 0 for an edge of no length)."""
    ab, ac, bc = b - a, c - a, c - b

    def inverse(x):
        return np.where(x > 0, 1.0 / np.where(x > 0, x, 1.0), 0.0)

    ab2, ac2, bc2 = (np.einsum("ij,ij->i", e, e) for e in (ab, ac, bc))
    return np.concatenate([inverse(ab2)[:, None], ab2[:, None], inverse(ac2)[:, None], ac2[:, None], bc,
                           np.einsum("ij,ij->i", ab, bc)[:, None], inverse(bc2)[:, None], bc2[:, None]], axis=1)


def _column_min(a):
    """a.min(axis=0) of an (n, 3) array, column by column: many times faster than the reduction."""
    return np.array([a[:, k].min() for k in range(a.shape[1])])


def _column_max(a):
    """a.max(axis=0), column by column (see _column_min)."""
    return np.array([a[:, k].max() for k in range(a.shape[1])])


def _take(a, index):
    """a[index] along the first axis: np.take, several times faster than indexing for rows."""
    return a.take(index, axis=0)


def _occupied(key, size):
    """(the distinct keys in order, each key's position among them) for keys in 0..size-1, by marking."""
    mark = np.zeros(size, dtype=bool)
    mark[key] = True
    cells = np.flatnonzero(mark)
    lookup = np.empty(size, dtype=np.int64)
    lookup[cells] = np.arange(len(cells))
    return cells, lookup[key]


def _gram(e1, e2):
    """(g11, g12, g22, 1/det, ok) of each triangle's edge Gram matrix; ok false (and 1/det 0) where the
    edges are parallel within rounding: a segment or a point, which has no plane chart."""
    g11 = np.einsum("ij,ij->i", e1, e1)
    g12 = np.einsum("ij,ij->i", e1, e2)
    g22 = np.einsum("ij,ij->i", e2, e2)
    det = g11 * g22 - g12 * g12
    ok = det > 1e-12 * np.maximum(g11 * g22, 1e-300)
    return g11, g12, g22, np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0), ok


def _plane_data(a, b, c):
    """Per triangle, what ``SurfaceIndex.project`` needs in one row: a, ab, ac (0–8), the inverse Gram
    matrix of ab, ac (9, 10, 14: entries 00, 01, 11), the unit normal (11–13) and 1 for a triangle with an
    interior (15; 0 for a segment or a point, whose inverse and normal are zero) and |ab × ac| (16)."""
    ab, ac = b - a, c - a
    g11, g12, g22, inv, ok = _gram(ab, ac)
    normal = np.cross(ab, ac)
    length = np.sqrt(np.einsum("ij,ij->i", normal, normal))
    normal = np.where(ok[:, None], normal / np.where(ok, length, 1.0)[:, None], 0.0)
    return np.concatenate([a, ab, ac, (g22 * inv)[:, None], (-g12 * inv)[:, None], normal,
                           (g11 * inv)[:, None], ok[:, None].astype(np.float64), length[:, None]], axis=1)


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
        first, second = _take(u0, e), _take(u1, e)
        return np.where(flip, second, first), np.where(flip, first, second)

    (lo_i, hi_i), (lo_j, hi_j) = ends(i), ends(j)
    match = (_apart(lo_i, lo_j) <= limit) & (_apart(hi_i, hi_j) <= limit)
    i, j = i[match] // 3, j[match] // 3
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    graph = coo_matrix((np.ones(len(i)), (i, j)), shape=(count, count))
    return connected_components(graph, directed=False)[1].astype(np.int64)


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
        centres = np.add.reduceat(_take(self.positions, self.corner_vertices[corners]), starts, axis=0) / count[:, None]
        # Each triangle once per run of corners (a face's corners mostly come in runs on one triangle).
        keep = np.ones(len(t), dtype=bool)
        keep[1:] = (which[1:] != which[:-1]) | (t[1:] != t[:-1])
        which, t = which[keep], t[keep]
        d2 = self.source.distance2(_take(centres, which), t)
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
        centres = sum(_take(self.positions, np.take(self.corner_vertices, 3 * faces + i)) for i in range(3)) / 3.0
        out = t[0].copy()
        best = self.source.distance2(centres, out)
        for j, fresh in ((1, t[1] != t[0]), (2, (t[2] != t[0]) & (t[2] != t[1]))):
            rows = np.flatnonzero(fresh)
            # The triangle's plane first: no nearer than it (a tie keeps the first).
            rows = rows[self.source.plane_distance2(_take(centres, rows), t[j][rows]) < best[rows]]
            d2 = self.source.distance2(_take(centres, rows), t[j][rows])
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
            term = w[:, k].reshape(shape) * _take(values, _take(corner, self.vertex.triangle))
            out = term if out is None else out + term
        return out

    def face_values(self, values) -> np.ndarray:
        """Per-triangle source values, taken by each result face from its nearest source triangle
        (``values[face_triangle]``; decided only for the faces whose corners' triangles hold different values)."""
        values = np.asarray(values)
        if self._face_triangle is not None or self.face_count == 0:
            return values[self.face_triangle]
        if self._triangles is not None:
            at = [_take(values, self._triangles[:, i]) for i in range(3)]
            out = at[0].copy()

            def differ(x, y):
                return (x != y).reshape(len(x), -1).any(axis=1) if values.ndim > 1 else x != y

            faces = np.flatnonzero(differ(at[0], at[1]) | differ(at[1], at[2]))
            out[faces] = _take(values, self._face_triangles_of(faces))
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
        own = _take(w[:, 0:1] * _take(corner[0], vt) + w[:, 1:2] * _take(corner[1], vt)
                    + w[:, 2:3] * _take(corner[2], vt), cv)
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
                    agree &= ~on | (_apart(uv[c, i], uv[f, j]) <= UV_CONNECT_LIMIT)
            stays[check] = shared & agree
            apart = check[~shared & (islands[c] == islands[f])]
            if len(apart):
                # Triangles apart from each other: the face's triangle's chart, extended to the corner's
                # point, differs from the corner's own UV by at most the change in slope times the way from
                # that triangle to the point, unless a seam lies between.
                at = self.vertex.point[cv[corners[apart]]]
                f, c = ft[apart], ct[apart]
                chart, slope = _chart(src, uv, f, at)
                _, own_slope = _chart(src, uv, c, at)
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
        own[at], _ = _chart(src, uv, ft[whole], self.positions[cv[at]])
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
        clean = _clean_triangles(triangles, uv, islands, len(self.source.vertices))
        label = np.where(clean, islands, -1 - np.arange(len(triangles)))
        first = label.take(t[0])
        plain = touch & (first == label.take(t[1])) & (first == label.take(t[2])) & (first >= 0)
        rest = np.flatnonzero(touch & ~plain)
        rest = rest[(islands.take(t[0][rest]) == islands.take(t[1][rest]))
                    & (islands.take(t[1][rest]) == islands.take(t[2][rest]))]
        if len(rest):
            # Elsewhere compare the UVs at the vertices each pair shares.
            where = [[at[i][a][rest] for a in range(3)] for i in range(3)]
            corner = [[_take(uv[:, a], t[i][rest]) for a in range(3)] for i in range(3)]  # (R, 2) each
            agree = np.ones(len(rest), dtype=bool)
            for i, j in _PAIRS:
                for a in range(3):
                    for b in range(3):
                        on = where[i][a] == where[j][b]
                        agree &= ~on | (_apart(corner[i][a], corner[j][b]) <= UV_CONNECT_LIMIT)
            plain[rest] = agree
        return mixed[~plain]


_PAIRS = ((0, 1), (1, 2), (2, 0))


def _clean_triangles(triangles, uv, islands, vertex_count):
    """Per triangle: every vertex of it has one UV in the triangle's island (each corner there within half
    the connect limit of one of them), so any two triangles of that island agree wherever they meet."""
    tv = triangles.ravel()
    flat = uv.reshape(-1, 2)
    reference = np.zeros((vertex_count, 2))
    reference[tv] = flat
    dirty = _apart(flat, _take(reference, tv)) > 0.5 * UV_CONNECT_LIMIT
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
        off = _apart(_take(flat, at), _take(flat, at[group])) > 0.5 * UV_CONNECT_LIMIT
        bad = np.zeros(len(start), dtype=bool)
        bad[np.searchsorted(start, group[off])] = True
        dirty = np.zeros(len(tv), dtype=bool)
        dirty[at] = np.repeat(bad, np.diff(np.append(start, len(at))))
    dirty = dirty.reshape(-1, 3)
    return ~(dirty[:, 0] | dirty[:, 1] | dirty[:, 2])


def _apart(x, y):
    """Largest coordinate difference of UV pairs (n, 2), by column: a reduction along a short axis is slow."""
    return np.maximum(np.abs(x[:, 0] - y[:, 0]), np.abs(x[:, 1] - y[:, 1]))


def _chart(src: SurfaceIndex, uv, triangles, points):
    """(UV of each point in the affine chart of its triangle, projected onto the triangle's plane; the
    chart's slope, the Frobenius norm of d(uv)/d(position))."""
    a, b, c = src.a[triangles], src.b[triangles], src.c[triangles]
    ua, ub, uc = uv[triangles, 0], uv[triangles, 1], uv[triangles, 2]
    e1, e2 = b - a, c - a
    g11, g12, g22, inv, ok = _gram(e1, e2)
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
