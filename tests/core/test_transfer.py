"""core.surface: nearest points, interpolation and UV islands, each against a brute-force reference."""
import numpy as np
import pytest
import trimesh

from core.errors import WeatheringError
from core.surface.nearest import SurfaceIndex
from core.surface.surface_map import map_surface
from core.surface.triangles import closest_on_triangles
from core.surface.uv import uv_islands


def reference_closest(p, a, b, c):
    """Closest points of point p to each triangle (a[i], b[i], c[i]) the slow way: the plane's foot if it
    lies inside, else the nearest of the three clamped edge projections."""
    p = np.broadcast_to(p, a.shape)
    n = np.cross(b - a, c - a)
    nn = np.einsum("ij,ij->i", n, n)
    candidates = []
    foot = p - (np.einsum("ij,ij->i", p - a, n) / np.where(nn > 1e-20, nn, 1.0))[:, None] * n
    inside = nn > 1e-20
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= np.einsum("ij,ij->i", np.cross(v - u, foot - u), n) >= 0
    candidates.append(np.where(inside[:, None], foot, np.inf))
    for u, v in ((a, b), (b, c), (c, a)):
        e = v - u
        ee = np.einsum("ij,ij->i", e, e)
        t = np.clip(np.einsum("ij,ij->i", p - u, e) / np.where(ee > 0, ee, 1.0), 0, 1)
        candidates.append(u + t[:, None] * e)
    stack = np.stack(candidates)  # (4, n, 3)
    d = np.linalg.norm(stack - p, axis=2)
    return stack[np.argmin(d, axis=0), np.arange(len(a))]


def brute_nearest(points, vertices, triangles):
    """Distance from each point to the mesh: the minimum over every triangle."""
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    return np.array([np.linalg.norm(reference_closest(p, a, b, c) - p, axis=1).min() for p in points])


def test_closest_point_on_triangles_matches_the_slow_way():
    rng = np.random.default_rng(0)
    n = 3000
    a, b, c = (rng.normal(size=(n, 3)) for _ in range(3))
    # Degenerate ones too: a segment, a point, a sliver.
    b[:100] = a[:100] + 0.5 * (c[:100] - a[:100])
    b[100:150] = c[100:150] = a[100:150]
    c[150:200] = a[150:200] + (b[150:200] - a[150:200]) * 2 + 1e-9
    p = rng.normal(size=(n, 3)) * 2
    got, w = closest_on_triangles(p, a, b, c)
    assert np.all(w >= -1e-12) and np.allclose(w.sum(axis=1), 1)
    np.testing.assert_allclose(w[:, :1] * a + w[:, 1:2] * b + w[:, 2:] * c, got, atol=1e-12)
    want = np.array([reference_closest(q, x[None], y[None], z[None])[0] for q, x, y, z in zip(p, a, b, c)])
    np.testing.assert_allclose(np.linalg.norm(p - got, axis=1), np.linalg.norm(p - want, axis=1), atol=1e-9)


def mixed_mesh():
    """Triangles of very different sizes: a detailed sphere, a cube's big faces and a few slivers."""
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    box = trimesh.creation.box(extents=(4.0, 3.0, 2.0))
    box.apply_translation((3.0, 0.0, 0.0))
    v = np.concatenate([sphere.vertices, box.vertices, [[0, 2, 0], [3, 2.01, 0], [0, 2, 0.001]]])
    f = np.concatenate([sphere.faces, box.faces + len(sphere.vertices),
                        [[len(v) - 3, len(v) - 2, len(v) - 1]]])
    return v, f


@pytest.mark.parametrize("method", ["auto", "cells"])
@pytest.mark.parametrize("spacing", [None, 0.05, 3.0])
def test_nearest_point_is_the_brute_force_nearest(spacing, method):
    v, f = mixed_mesh()
    rng = np.random.default_rng(1)
    points = np.concatenate([rng.uniform((-1, -2, -2), (6, 3, 2), size=(300, 3)),
                             v[f[rng.integers(0, len(f), 200)]].mean(axis=1) + rng.normal(scale=0.05, size=(200, 3))])
    index = SurfaceIndex(v, f, spacing=spacing)
    want = brute_nearest(points, v, f)
    for exact in (True, False):
        found = index.nearest(points, exact=exact, method=method)
        # The reported triangle and weights give the point, at the reported distance.
        tri = f[found.triangle]
        np.testing.assert_allclose(np.einsum("nk,nkd->nd", found.weights, v[tri]), found.point, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(found.point - points, axis=1), found.distance, atol=1e-12)
        sure = found.certified
        np.testing.assert_allclose(found.distance[sure], want[sure], atol=1e-9)
        # Where the first samples do not prove it, the answer is still within the samples' cover.
        assert np.all(found.distance >= want - 1e-9) and np.all(found.distance <= want + index.cover + 1e-9)
        assert sure.all() or not exact


def few_large_triangles():
    """A box's twelve faces, a sliver, a degenerate triangle (a segment) and a coarse sphere: few triangles
    of very different sizes, as a low-poly source has."""
    sphere = trimesh.creation.icosphere(subdivisions=1, radius=0.3)
    sphere.apply_translation((0.0, 0.0, 1.5))
    box = trimesh.creation.box(extents=(4.0, 3.0, 2.0))
    v = np.concatenate([sphere.vertices, box.vertices, [[-2, 2, 0], [2, 2.01, 0], [-2, 2, 0.002], [0, -3, 0]]])
    n = len(v)
    f = np.concatenate([sphere.faces, box.faces + len(sphere.vertices), [[n - 4, n - 3, n - 2], [n - 4, n - 1, n - 4]]])
    return v, f


@pytest.mark.parametrize("scale, shift", [(1.0, 0.0), (1e-3, 0.0), (1.0, 1000.0)])
def test_the_search_by_cells_is_the_brute_force_nearest(scale, shift):
    # Enough points per triangle that nearest() searches by cells: points near the surface (as a result's
    # vertices lie), on it, at its corners, and far from it; in millimetres and far from the origin too.
    v, f = few_large_triangles()
    rng = np.random.default_rng(4)
    on = rng.integers(0, len(f), 3600)
    w = rng.dirichlet((1, 1, 1), size=len(on))
    surface = np.einsum("nk,nkd->nd", w, v[f[on]])
    points = np.concatenate([surface + rng.normal(scale=0.02, size=surface.shape), surface[:300], v,
                             rng.uniform((-4, -4, -3), (4, 4, 3), size=(300, 3))])
    v, points = v * scale + shift, points * scale + shift
    index = SurfaceIndex(v, f, spacing=0.05 * scale)
    assert len(points) >= max(16 * len(f), 4096)
    found = index.nearest(points)
    assert found.certified.all() and index._tree is None  # the cells proved every answer, without the tree
    tol = 1e-12 * (1.0 + shift)
    np.testing.assert_allclose(np.einsum("nk,nkd->nd", found.weights, v[f[found.triangle]]), found.point, atol=tol)
    assert np.all(found.weights >= -1e-12)
    np.testing.assert_allclose(np.linalg.norm(found.point - points, axis=1), found.distance, atol=tol)
    np.testing.assert_allclose(found.distance, brute_nearest(points, v, f), atol=1e-9 * scale + 1e-11 * shift)


def test_interpolation_reproduces_linear_values_exactly():
    # A linear function of position, given at the source's vertices, is exact at any point of a triangle.
    v, f = mixed_mesh()
    rng = np.random.default_rng(2)
    coefficients = rng.normal(size=(3, 2))
    values = v @ coefficients
    result = trimesh.creation.icosphere(subdivisions=5, radius=0.48)
    faces = np.asarray(result.faces)
    m = map_surface(SurfaceIndex(v, f), result.vertices, faces.ravel(), np.repeat(np.arange(len(faces)), 3),
                    len(faces))
    np.testing.assert_allclose(m.point_values(values), m.vertex.point @ coefficients, atol=1e-12)
    # Each face takes the triangle nearest its centre among its corners' (faces are small beside the source's
    # triangles): against brute force over every triangle, mostly the same, otherwise one nearly as near
    # (a centre beside a source vertex whose fan of triangles its corners did not all reach).
    some = rng.choice(len(faces), 2000, replace=False)
    centres = result.vertices[faces[some]].mean(axis=1)
    a, b, c = (v[f[m.face_triangle[some], k]] for k in range(3))
    chosen = np.linalg.norm(closest_on_triangles(centres, a, b, c)[0] - centres, axis=1)
    want = brute_nearest(centres, v, f)
    size = np.linalg.norm(result.vertices[faces[some]] - centres[:, None], axis=2).max(axis=1)
    assert np.mean(chosen <= want + 1e-9) > 0.9 and np.all(chosen <= want + 0.25 * size)
    assert np.array_equal(m.face_values(np.arange(len(f))), m.face_triangle)


def reference_islands(triangles, uvs, limit=1e-4):
    """Breadth-first search joining triangles that share both ends of an edge with the same UVs."""
    count = len(triangles)
    label = [-1] * count
    current = 0
    for start in range(count):
        if label[start] >= 0:
            continue
        label[start] = current
        queue = [start]
        while queue:
            t = queue.pop()
            for u in range(count):
                if label[u] >= 0:
                    continue
                shared = [(i, j) for i in range(3) for j in range(3) if triangles[t][i] == triangles[u][j]]
                if len(shared) >= 2 and all(np.abs(uvs[t][i] - uvs[u][j]).max() <= limit for i, j in shared):
                    label[u] = current
                    queue.append(u)
        current += 1
    return np.array(label)


def same_partition(a, b):
    pairs = set(zip(a.tolist(), b.tolist()))
    return len(pairs) == len(set(a.tolist())) == len(set(b.tolist()))


def test_uv_islands_match_a_breadth_first_search():
    rng = np.random.default_rng(3)
    sphere = trimesh.creation.icosphere(subdivisions=1)
    t = np.asarray(sphere.faces)
    # Per-vertex UVs, then cut seams: some triangles get their own offset copy of the UVs.
    per_vertex = rng.random((len(sphere.vertices), 2))
    uvs = per_vertex[t].copy()
    cut = rng.random(len(t)) < 0.3
    uvs[cut] += rng.integers(1, 4, size=(cut.sum(), 1, 1))
    uvs[5, 0] += 1e-5  # below the connect limit: still joined
    np.testing.assert_equal(same_partition(uv_islands(t, uvs), reference_islands(t, uvs)), True)
    # A non-manifold edge (three triangles on one edge) joins those that agree.
    t3 = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    uv3 = np.array([[[0, 0], [1, 0], [0, 1]], [[1, 0], [0, 0], [1, -1]], [[5, 5], [6, 5], [5, 6]]], float)
    np.testing.assert_equal(same_partition(uv_islands(t3, uv3), reference_islands(t3, uv3)), True)
    assert len(set(uv_islands(t3, uv3).tolist())) == 2


def cube_with_cross_uvs():
    """A 2-unit cube of 12 triangles with Blender's default cube UV layout idea: six squares of a quarter
    across laid out in a cross, one island, so some cube edges are seams and some are not."""
    box = trimesh.creation.box(extents=(2, 2, 2))
    v, t = np.asarray(box.vertices), np.asarray(box.faces)
    normals = np.asarray(box.face_normals)
    # Square origin in UV per face normal; inside a square, u/v follow two world axes.
    layout = {(0, 0, 1): ((0.375, 0.5), 0, 1), (0, 0, -1): ((0.375, 0.0), 0, 1), (0, -1, 0): ((0.375, 0.25), 0, 2),
              (0, 1, 0): ((0.375, 0.75), 0, 2), (1, 0, 0): ((0.625, 0.5), 1, 2), (-1, 0, 0): ((0.125, 0.5), 1, 2)}
    uvs = np.empty((len(t), 3, 2))
    for i, (tri, n) in enumerate(zip(t, normals)):
        origin, ax_u, ax_v = layout[tuple(np.round(n).astype(int))]
        p = v[tri]
        uvs[i, :, 0] = origin[0] + (p[:, ax_u] + 1) / 8
        uvs[i, :, 1] = origin[1] + (p[:, ax_v] + 1) / 8
    return v, t, uvs, normals, layout


def test_faces_across_seams_stay_in_one_island():
    v, t, uvs, normals, layout = cube_with_cross_uvs()
    # The result: a finely remeshed cube a little inside the source (as a weathered surface lies).
    result = trimesh.creation.box(extents=(1.96, 1.96, 1.96))
    for _ in range(4):
        result = result.subdivide()
    faces = np.asarray(result.faces)
    m = map_surface(SurfaceIndex(v, t), result.vertices, faces.ravel(), np.repeat(np.arange(len(faces)), 3),
                    len(faces))
    got, straddling = m.corner_uvs(uvs)
    corner_uv = got.reshape(-1, 3, 2)
    # Faces that straddle touch a cube edge (some of the cube's edges are seams).
    p = result.vertices[faces]
    at_edge = (np.sort(np.abs(p), axis=2)[:, :, 1] > 0.98 - 1e-9).any(axis=1)
    assert 0 < straddling <= at_edge.sum()
    # No face is stretched across islands (a seam's jump is a quarter of the texture, over ten faces): its
    # UV edges are at most twice its 3D edges times the charts' 1/8 scale (a face at a cube corner, where
    # three source faces are equally near, may be charted by a neighbour of its own source face).
    uv_len = np.linalg.norm(np.roll(corner_uv, 1, axis=1) - corner_uv, axis=2).max(axis=1)
    xyz_len = np.linalg.norm(np.roll(p, 1, axis=1) - p, axis=2).max(axis=1)
    assert np.all(uv_len <= xyz_len / 8 * 2.0 + 1e-9)
    # Away from the edges the UV is the analytic one of the face the corner lies on.
    pts = p.reshape(-1, 3)
    away = np.sort(np.abs(pts), axis=1)[:, 1] < 0.9
    side = np.argmax(np.abs(pts), axis=1)
    for n, (origin, ax_u, ax_v) in layout.items():
        axis = int(np.flatnonzero(n)[0])
        on = away & (side == axis) & (np.sign(pts[:, axis]) == sum(n))
        want = np.stack([origin[0] + (np.clip(pts[on, ax_u], -1, 1) + 1) / 8,
                         origin[1] + (np.clip(pts[on, ax_v], -1, 1) + 1) / 8], axis=1)
        np.testing.assert_allclose(got[on], want, atol=1e-9)


def test_a_source_without_faces_is_refused():
    with pytest.raises(WeatheringError, match="no faces"):
        SurfaceIndex(np.zeros((3, 3)), np.zeros((0, 3), dtype=int))


def column_with_uvs(sections=16):
    """A cylinder 2 tall, radius 0.4, UV-mapped round the side (one seam, where u wraps) and a planar island
    per cap: its rim vertices have one UV on the side and another on each cap."""
    m = trimesh.creation.cylinder(radius=0.4, height=2.0, sections=sections)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    p, normal = v[f], np.asarray(m.face_normals)
    side = np.abs(normal[:, 2]) < 0.5
    u = (np.arctan2(p[..., 1], p[..., 0]) / (2 * np.pi)) % 1.0
    wrap = side[:, None] & (u < 0.25) & (u.max(axis=1, keepdims=True) > 0.75)
    uv = np.stack([np.where(wrap, u + 1.0, u) * 0.75, (p[..., 2] + 1.0) / 2.0], axis=-1)
    top = ~side & (normal[:, 2] > 0)
    uv[~side, :, 0] = 0.875 + p[~side, :, 0] / 0.4 * 0.1
    uv[~side, :, 1] = np.where(top[~side, None], 0.75, 0.25) + p[~side, :, 1] / 0.4 * 0.1
    return v, f, uv


def test_corner_uvs_on_a_column_follow_the_nearest_point_and_stay_in_one_island():
    v, f, uv = column_with_uvs()
    result = trimesh.creation.cylinder(radius=0.385, height=1.97, sections=96).subdivide().subdivide()
    rv, faces = np.asarray(result.vertices), np.asarray(result.faces)
    m = map_surface(SurfaceIndex(v, f), rv, faces.ravel(), np.repeat(np.arange(len(faces)), 3), len(faces))
    got, straddling = m.corner_uvs(uv)
    assert straddling > 0
    # Reference: every triangle tried for each result vertex; where one triangle is nearest by a margin,
    # the UV at that point (barycentric by least squares).
    a, b, c = (v[f[:, k]] for k in range(3))
    want = np.empty((len(rv), 2))
    unique = np.zeros(len(rv), dtype=bool)
    for i, q in enumerate(rv):
        closest = reference_closest(q, a, b, c)
        d = np.linalg.norm(closest - q, axis=1)
        order = np.argsort(d)
        t = order[0]
        unique[i] = d[order[1]] - d[t] > 1e-4
        edges = np.stack([a[t] - c[t], b[t] - c[t]], axis=1)  # (3, 2)
        w = np.linalg.solve(edges.T @ edges, edges.T @ (closest[t] - c[t]))
        want[i] = w[0] * uv[t, 0] + w[1] * uv[t, 1] + (1 - w[0] - w[1]) * uv[t, 2]
    corner_uv = got.reshape(-1, 3, 2)
    span = np.linalg.norm(np.roll(corner_uv, 1, axis=1) - corner_uv, axis=2).max(axis=1)
    p = rv[faces]
    xyz = np.linalg.norm(np.roll(p, 1, axis=1) - p, axis=2).max(axis=1)
    # The charts stretch by at most 0.5 (along the side; round it 0.75 / (2π · 0.4 · cos(π/16)) ≈ 0.30,
    # the caps 0.25): no face spans more than twice that times its size, seam or not.
    assert np.all(span <= 2.0 * 0.5 * xyz + 1e-9)
    # Away from the seam (u = 0, where y = 0 < x) and the rims, each corner has its nearest point's UV.
    r = np.hypot(rv[:, 0], rv[:, 1])
    on_side = np.abs(rv[:, 2]) < 0.95
    off_seam = (np.abs(rv[:, 1]) > 0.03) | (rv[:, 0] < 0)
    away = ((on_side & off_seam) | (np.abs(rv[:, 2]) > 0.98) & (r < 0.34)) & unique
    plain = away[faces].all(axis=1).repeat(3)
    assert plain.mean() > 0.3
    np.testing.assert_allclose(got[plain], want[faces.ravel()][plain], atol=1e-9)


def test_face_values_are_those_of_the_triangle_nearest_each_face_centre_among_its_corners():
    # face_values decides only the faces whose corners' triangles hold different values: against every
    # face decided the slow way (each corner's triangle tried at the face's centre, the first of ties).
    v, f = mixed_mesh()
    result = trimesh.creation.icosphere(subdivisions=3, radius=0.47)
    faces = np.asarray(result.faces)
    rv = np.asarray(result.vertices)
    for values in (np.random.default_rng(5).integers(0, 3, len(f)), np.arange(len(f)) % 2):
        m = map_surface(SurfaceIndex(v, f), rv, faces.ravel(), np.repeat(np.arange(len(faces)), 3), len(faces))
        got = m.face_values(values)
        corner_tri = m.vertex.triangle[faces]
        centres = rv[faces].mean(axis=1)
        want = np.empty(len(faces), dtype=values.dtype)
        clear = np.ones(len(faces), dtype=bool)
        for i, (c, ts) in enumerate(zip(centres, corner_tri)):
            d = np.array([np.linalg.norm(reference_closest(c, v[f[t, 0]][None], v[f[t, 1]][None],
                                                           v[f[t, 2]][None])[0] - c) for t in ts])
            want[i] = values[ts[int(np.argmin(d))]]
            # Two triangles whose nearest points meet on their shared edge tie: rounding picks either.
            clear[i] = np.all((d - d.min() > 1e-9) | (values[ts] == want[i]))
        assert clear.mean() > 0.99
        np.testing.assert_array_equal(got[clear], want[clear])
        np.testing.assert_array_equal(got, values[m.face_triangle])
