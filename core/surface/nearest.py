"""Nearest points on a triangle mesh (:class:`SurfaceIndex`), exact, for many query points at once.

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
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import WeatheringError
from ..parallel import THREADS, map_threads
from .triangles import closest_on_triangles, gram, take_rows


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
# Rows SurfaceIndex.project and distance2 take at a time.
_ROWS = 1 << 16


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
        self.a, self.b, self.c = (take_rows(v, np.ascontiguousarray(t[:, k])) for k in range(3))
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
        a, b, c = (take_rows(x, which) for x in (self.a, self.b, self.c))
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
        answers = map_threads(lambda rows: self._project_candidates(take_rows(p, rows), take_rows(tri, rows)), parts)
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
            d = np.sqrt(self._distance2_threads(take_rows(centres, cell), tri))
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
            at, own = take_rows(p, rows), point_cell[rows]
            offset = at - take_rows(centres, own)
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
                q = take_rows(at, todo)
                near = np.flatnonzero(self.plane_distance2(q, t) < found[todo])
                rows, t = todo[near], t[near]
                d2 = self.distance2(take_rows(q, near), t)
                better = d2 < found[rows]
                r = rows[better]
                found[r], won[r] = d2[better], t[better]
                reach[r] = np.sqrt(d2[better]) + from_centre[r]
                todo = todo[many[todo] > j + 1]
            # Where another candidate may beat the first (distance2's rounding aside), or the first was
            # left (its foot outside): the winner projected exactly.
            r = np.flatnonzero((won != triangle) | left)
            q, w, e2 = self.project(take_rows(at, r), won[r])
            take = (won[r] == triangle[r]) | (e2 < best[r])
            rt = r[take]
            triangle[rt], point[rt], weights[rt], best[rt] = won[rt], q[take], w[take], e2[take]
            r = r[~take & left[r]]  # the first was nearer after all
            point[r], weights[r], best[r] = self.project(take_rows(at, r), triangle[r])
            return triangle, point, weights, best

        parts = np.array_split(np.arange(n), THREADS) if n >= 1 << 15 else [np.arange(n)]
        answers = map_threads(solve, parts)
        return tuple(np.concatenate(x) for x in zip(*answers)) if len(parts) > 1 else answers[0]

    def _distance2_threads(self, p, t):
        if len(p) < 1 << 15 or THREADS == 1:
            return self.distance2(p, t)
        parts = np.array_split(np.arange(len(p)), THREADS)
        return np.concatenate(map_threads(lambda rows: self.distance2(take_rows(p, rows), t[rows]), parts))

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
            d2[out] = self.distance2(take_rows(p, out), t[out])
            return closest, weights, d2, ~inside
        if len(out):
            at, tri = take_rows(p, out), t[out]
            q, w = closest_on_triangles(at, take_rows(self.a, tri), take_rows(self.b, tri), take_rows(self.c, tri))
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
            at = take_rows(p, rows)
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


def _occupied(key, size):
    """(the distinct keys in order, each key's position among them) for keys in 0..size-1, by marking."""
    mark = np.zeros(size, dtype=bool)
    mark[key] = True
    cells = np.flatnonzero(mark)
    lookup = np.empty(size, dtype=np.int64)
    lookup[cells] = np.arange(len(cells))
    return cells, lookup[key]


def _plane_data(a, b, c):
    """Per triangle, what ``SurfaceIndex.project`` needs in one row: a, ab, ac (0–8), the inverse Gram
    matrix of ab, ac (9, 10, 14: entries 00, 01, 11), the unit normal (11–13) and 1 for a triangle with an
    interior (15; 0 for a segment or a point, whose inverse and normal are zero) and |ab × ac| (16)."""
    ab, ac = b - a, c - a
    g11, g12, g22, inv, ok = gram(ab, ac)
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
