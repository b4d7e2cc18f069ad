"""Voxelisation against analytic solids: exact inside/outside for closed meshes, a sensible solid for open,
overlapping and inverted ones, a sub-voxel signed distance, and clear refusals."""
import numpy as np
import pytest
import trimesh
from hypothesis import given, settings, strategies as st

from core.errors import WeatheringError
from core.volume.voxelise import SDF_BAND, Voxels, voxelise


def centres(grid):
    return grid.slab_points(0, grid.shape[0])


def box_distance(points, half, rotation=np.eye(3), centre=(0, 0, 0)):
    """Signed distance to an (optionally rotated) box with half-extents `half`."""
    q = (np.asarray(points) - centre) @ rotation  # world -> box frame (rotation columns are box axes)
    a = np.abs(q) - np.asarray(half)
    return np.linalg.norm(np.maximum(a, 0), axis=-1) + np.minimum(a.max(axis=-1), 0)


def sagitta(mesh, radius):
    """How far the flat facets of a tessellated sphere sit inside the true sphere."""
    edge = mesh.edges_unique_length.max()
    return edge * edge / (8 * radius) * 1.2


def rotated_box(half, angle, axis):
    r = trimesh.transformations.rotation_matrix(angle, axis)
    m = trimesh.creation.box(extents=2 * np.asarray(half))
    m.apply_transform(r)
    return m, r[:3, :3]


def assert_matches(vox, signed_distance, margin):
    """Every voxel centre farther than `margin` (world) from the surface is classified exactly."""
    d = signed_distance(centres(vox.grid))
    sure = np.abs(d) > margin
    wrong = vox.occupancy[sure] != (d[sure] < 0)
    assert not wrong.any(), f"{wrong.sum()} of {sure.sum()} unambiguous voxels misclassified"


# --- closed meshes: exact ------------------------------------------------------------------------


def test_sphere_inside_outside_and_grid():
    m = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    vox = voxelise(m.vertices, m.faces, resolution=48)
    assert isinstance(vox, Voxels)
    g = vox.grid
    assert g.voxel_size == pytest.approx(2.0 / 48)
    assert np.allclose(np.asarray(g.origin) / g.voxel_size, np.rint(np.asarray(g.origin) / g.voxel_size))
    assert vox.occupancy.shape == vox.sdf.shape == g.shape
    assert vox.occupancy.dtype == bool and vox.sdf.dtype == np.float32
    assert_matches(vox, lambda p: np.linalg.norm(p, axis=-1) - 1.0, sagitta(m, 1.0))
    # volume of the solid ~ the mesh's own
    assert vox.occupancy.sum() * g.voxel_size**3 == pytest.approx(m.volume, rel=0.01)


@pytest.mark.parametrize("padding", [0, 5])
def test_padding_keeps_background_on_every_side(padding):
    m = trimesh.creation.box(extents=[1.0, 0.6, 0.3])
    vox = voxelise(m.vertices, m.faces, resolution=20, padding=padding)
    occ = vox.occupancy
    for axis in range(3):
        filled = np.flatnonzero(occ.any(axis=tuple(a for a in range(3) if a != axis)))
        assert filled[0] >= padding + 2
        assert occ.shape[axis] - 1 - filled[-1] >= padding + 2


def test_padding_only_adds_background_on_the_same_lattice():
    m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    a = voxelise(m.vertices, m.faces, resolution=30)
    b = voxelise(m.vertices, m.faces, resolution=30, padding=7)
    assert b.grid.shape == tuple(n + 14 for n in a.grid.shape)
    assert np.allclose(np.asarray(b.grid.origin) + 7 * b.grid.voxel_size, a.grid.origin)
    core = (slice(7, -7),) * 3
    assert np.array_equal(b.occupancy[core], a.occupancy) and np.array_equal(b.sdf[core], a.sdf)
    assert b.occupancy.sum() == a.occupancy.sum()


def test_voxel_size_instead_of_resolution():
    m = trimesh.creation.box(extents=[1.0, 0.5, 0.5])
    m.apply_translation([0.013, 0.021, 0.007])  # no voxel centre on a face
    vox = voxelise(m.vertices, m.faces, voxel_size=0.05)
    assert vox.grid.voxel_size == 0.05
    assert vox.occupancy.sum() == 20 * 10 * 10


def test_axis_aligned_box_with_faces_and_edges_on_voxel_centres():
    # Faces, edges and the faces' diagonals pass exactly through voxel centres: every ray through a
    # shared edge or vertex must be counted once, or whole rows would flip.
    half = np.array([1.0, 0.7, 0.5])
    m = trimesh.creation.box(extents=2 * half)
    vox = voxelise(m.vertices, m.faces, resolution=80)
    assert_matches(vox, lambda p: box_distance(p, half), 1e-9)


def test_octahedron_rays_through_vertices():
    # |x|+|y|+|z| <= 1 with its six vertices on voxel centres: axis rays hit four faces at one vertex.
    m = trimesh.creation.icosahedron()
    v = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    f = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    assert trimesh.Trimesh(v, f).is_volume
    del m
    vox = voxelise(v, f, resolution=20)
    assert_matches(vox, lambda p: (np.abs(p).sum(axis=-1) - 1) / np.sqrt(3), 1e-9)


def test_torus():
    m = trimesh.creation.torus(major_radius=1.0, minor_radius=0.3, major_sections=96, minor_sections=48)
    vox = voxelise(m.vertices, m.faces, resolution=64)

    def d(p):
        return np.hypot(np.hypot(p[..., 0], p[..., 1]) - 1.0, p[..., 2]) - 0.3

    assert_matches(vox, d, 0.01)
    assert vox.occupancy[vox.grid.shape[0] // 2, vox.grid.shape[1] // 2, :].sum() == 0  # the hole is open


def test_thin_plate_three_voxels_thick():
    m, rot = rotated_box([1.0, 1.0, 0.03], 0.2, [1, 0, 0])
    vox = voxelise(m.vertices, m.faces, resolution=100)
    assert_matches(vox, lambda p: box_distance(p, [1.0, 1.0, 0.03], rot), 1e-6)
    # the plate is in one piece and its thickness survives
    g = vox.grid
    assert vox.occupancy.sum() * g.voxel_size**3 == pytest.approx(2 * 2 * 0.06, rel=0.05)


@settings(max_examples=12, deadline=None)
@given(
    angle=st.floats(0, np.pi),
    axis=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(0.1, 1)),
    shift=st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3)),
    res=st.integers(12, 40),
)
def test_any_rotated_translated_box_is_exact(angle, axis, shift, res):
    half = np.array([0.5, 0.35, 0.2])
    m, rot = rotated_box(half, angle, axis)
    m.apply_translation(shift)
    vox = voxelise(m.vertices, m.faces, resolution=res)
    assert_matches(vox, lambda p: box_distance(p, half, rot, shift), 1e-9)


# --- signed distance ------------------------------------------------------------------------------


def test_sdf_is_sub_voxel_near_the_surface():
    m = trimesh.creation.icosphere(subdivisions=5, radius=1.5)
    vox = voxelise(m.vertices, m.faces, resolution=100)
    h = vox.grid.voxel_size
    true = (np.linalg.norm(centres(vox.grid), axis=-1) - 1.5) / h
    near = np.abs(true) < 1.0
    err = vox.sdf[near] - true[near]
    assert np.sqrt(np.mean(err**2)) < 0.05
    assert np.abs(err).max() < 0.1
    # the sign is the occupancy, the magnitude is clamped to the band
    assert np.all((vox.sdf < 0) == vox.occupancy)
    assert np.abs(vox.sdf).max() <= SDF_BAND
    mid = (np.abs(true) > 1.0) & (np.abs(true) < 2.5)
    assert np.abs(vox.sdf[mid] - true[mid]).max() < 0.5


def test_sdf_exact_for_planes():
    half = np.array([0.5, 0.35, 0.2])
    m, rot = rotated_box(half, 0.7, [1, 2, 3])
    vox = voxelise(m.vertices, m.faces, resolution=40)
    h = vox.grid.voxel_size
    true = box_distance(centres(vox.grid), half, rot) / h
    # centres within a voxel of a face and well inside the other two slabs see one plane only
    s = (np.abs(centres(vox.grid) @ rot) - half) / h
    near = np.abs(s) < 1.0
    inside = s < -8.0
    one_plane = np.zeros(vox.grid.shape, bool)
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        one_plane |= near[..., a] & inside[..., b] & inside[..., c]
    assert one_plane.sum() > 100
    # exact up to float32, except that an axis meeting the plane more than 8 voxels away is left out,
    # which overstates the distance by at most 2% at one voxel
    err = np.abs(vox.sdf[one_plane] - true[one_plane])
    assert np.all(err <= 0.02 * np.abs(true[one_plane]) + 1e-5)
    assert np.median(err) < 1e-5


# --- meshes that are not closed or not clean ------------------------------------------------------


def open_sphere(cut=0.8):
    s = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    keep = s.triangles_center[:, 2] < cut
    return s.vertices, s.faces[keep]


def test_open_mesh_gives_the_solid_closed_across_the_hole():
    v, f = open_sphere(cut=0.8)
    assert not trimesh.Trimesh(v, f).is_watertight
    vox = voxelise(v, f, resolution=60)
    p = centres(vox.grid)
    r = np.linalg.norm(p, axis=-1)
    h = vox.grid.voxel_size
    # well inside the sphere and below the rim: solid; outside the sphere: empty
    assert vox.occupancy[(r < 1 - h) & (p[..., 2] < 0.7)].all()
    assert not vox.occupancy[r > 1 + h].any()
    # the hole is closed flat rather than flooding or emptying the solid
    cap = (np.pi * 0.25**2 * (3 - 0.25) / 3)  # volume above z = 0.75 of the unit sphere
    vol = vox.occupancy.sum() * h**3
    assert 4 / 3 * np.pi - 1.2 * cap < vol < 4 / 3 * np.pi


def test_bowl_is_filled_to_its_rim():
    # half a sphere, open at the top: neither empty nor inside out, but the half ball
    s = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    f = s.faces[s.triangles_center[:, 2] < 0]
    vox = voxelise(s.vertices, f, resolution=50)
    p = centres(vox.grid)
    h = vox.grid.voxel_size
    r = np.linalg.norm(p, axis=-1)
    assert vox.occupancy[(r < 1 - h) & (p[..., 2] < -h)].all()
    assert not vox.occupancy[(r > 1 + h) | (p[..., 2] > h)].any()
    assert vox.occupancy.sum() * h**3 == pytest.approx(2 / 3 * np.pi, rel=0.05)


def test_open_part_overlapping_an_inside_out_part():
    # Suzanne-like trouble at once: a head with a hole, an 'eye' that is inside out and pokes through it
    v_head, f_head = open_sphere(cut=0.8)
    eye = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    eye.apply_translation([0.0, 0.0, 0.85])
    v = np.vstack([v_head, eye.vertices])
    f = np.vstack([f_head, eye.faces[:, ::-1] + len(v_head)])
    vox = voxelise(v, f, resolution=60)
    p = centres(vox.grid)
    h = vox.grid.voxel_size
    r = np.linalg.norm(p, axis=-1)
    r_eye = np.linalg.norm(p - [0, 0, 0.85], axis=-1)
    assert vox.occupancy[(r < 1 - h) & (p[..., 2] < 0.7)].all()
    assert vox.occupancy[r_eye < 0.3 - h].all()
    assert not vox.occupancy[(r > 1 + h) & (r_eye > 0.3 + h)].any()


def test_inverted_normals_give_the_same_solid():
    m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    a = voxelise(m.vertices, m.faces, resolution=32)
    b = voxelise(m.vertices, m.faces[:, ::-1], resolution=32)
    assert np.array_equal(a.occupancy, b.occupancy)
    assert np.allclose(a.sdf, b.sdf)


def test_faces_wound_against_their_neighbours_give_the_same_solid():
    m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    clean = voxelise(m.vertices, m.faces, resolution=32)
    faces = m.faces.copy()
    flip = np.random.default_rng(3).random(len(faces)) < 0.3
    faces[flip] = faces[flip][:, ::-1]
    assert not trimesh.Trimesh(m.vertices, faces, process=False).is_winding_consistent
    messy = voxelise(m.vertices, faces, resolution=32)
    assert np.array_equal(messy.occupancy, clean.occupancy)
    assert np.allclose(messy.sdf, clean.sdf)


def test_overlapping_parts_give_their_union():
    # two boxes crossing like a plus sign, with coplanar top and bottom faces
    b1 = trimesh.creation.box(extents=[1.0, 0.6, 0.6])
    b2 = trimesh.creation.box(extents=[0.6, 1.0, 0.6])
    b2.apply_translation([0.31, 0.23, 0.0])
    v = np.vstack([b1.vertices, b2.vertices])
    f = np.vstack([b1.faces, b2.faces + len(b1.vertices)])
    vox = voxelise(v, f, resolution=60)
    # one part inside out changes nothing
    inverted = np.vstack([b1.faces, b2.faces[:, ::-1] + len(b1.vertices)])
    assert np.array_equal(voxelise(v, inverted, resolution=60).occupancy, vox.occupancy)

    def d(p):
        return np.minimum(box_distance(p, [0.5, 0.3, 0.3]), box_distance(p, [0.3, 0.5, 0.3], centre=[0.31, 0.23, 0]))

    assert_matches(vox, d, 1e-9)
    # The faces buried inside the union are not surface: centres next to them but deep in the solid
    # keep the full band. (The axis estimate may read concave corners as up to sqrt(3) nearer.)
    depth = -d(centres(vox.grid)) / vox.grid.voxel_size
    buried_face = np.abs(centres(vox.grid)[..., 0] - 0.01) < vox.grid.voxel_size
    deep = (depth > SDF_BAND * np.sqrt(3) + 0.5) & buried_face
    assert deep.sum() > 50
    assert np.all(vox.sdf[deep] == -SDF_BAND)


def test_unwelded_corners_behave_like_the_welded_mesh():
    # STL-style: every triangle has its own three vertices, one part inside out
    b1 = trimesh.creation.box(extents=[1.0, 0.6, 0.6])
    b2 = trimesh.creation.box(extents=[0.6, 1.0, 0.6])
    b2.apply_translation([0.31, 0.23, 0.1])
    welded_v = np.vstack([b1.vertices, b2.vertices])
    welded_f = np.vstack([b1.faces, b2.faces + len(b1.vertices)])
    soup = np.vstack([b1.triangles, b2.triangles[:, ::-1]]).reshape(-1, 3)
    a = voxelise(welded_v, welded_f, resolution=40)
    b = voxelise(soup, np.arange(len(soup)).reshape(-1, 3), resolution=40)
    assert np.array_equal(a.occupancy, b.occupancy)


def test_degenerate_triangles_and_loose_vertices_are_ignored():
    m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    clean = voxelise(m.vertices, m.faces, resolution=32)
    n = len(m.vertices)
    v = np.vstack([m.vertices, [[50.0, 50.0, 50.0], [-7.0, 3.0, 2.0]]])  # loose, far away
    junk = np.array([[0, 0, 1], [2, 2, 2], [0, 1, 0]])  # repeated corners
    mid = (m.vertices[0] + m.vertices[1]) / 2
    v = np.vstack([v, mid])
    collinear = np.array([[0, 1, n + 2]])
    vox = voxelise(v, np.vstack([m.faces, junk, collinear]), resolution=32)
    assert vox.grid == clean.grid
    assert np.array_equal(vox.occupancy, clean.occupancy)


def test_inputs_are_left_alone():
    m = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    v = np.array(m.vertices)
    f = np.array(m.faces)
    v.flags.writeable = False
    f.flags.writeable = False
    voxelise(v, f, resolution=16)
    assert np.array_equal(v, m.vertices) and np.array_equal(f, m.faces)


def test_lists_and_float_indices_are_accepted():
    m = trimesh.creation.box(extents=[1, 1, 1])
    a = voxelise(m.vertices.tolist(), m.faces.astype(float).tolist(), resolution=10)
    b = voxelise(m.vertices, m.faces, resolution=10)
    assert np.array_equal(a.occupancy, b.occupancy)


# --- refusals -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "vertices, triangles, kwargs, words",
    [
        (np.zeros((0, 3)), np.zeros((0, 3), int), dict(resolution=10), "no faces"),
        (np.eye(3), np.array([[0, 0, 0], [1, 1, 2]]), dict(resolution=10), "zero area"),
        (np.zeros((4, 2)), np.array([[0, 1, 2]]), dict(resolution=10), "(V, 3)"),
        (np.eye(3), np.array([[0, 1]]), dict(resolution=10), "(T, 3)"),
        (np.eye(3), np.array([[0, 1, 3]]), dict(resolution=10), "indices"),
        (np.eye(3), np.array([[0, 1, -1]]), dict(resolution=10), "indices"),
        (np.eye(3), np.array([[0.5, 1, 2]]), dict(resolution=10), "integer"),
        (np.array([[0, 0, 0], [1, 0, 0], [np.nan, 1, 0]]), np.array([[0, 1, 2]]), dict(resolution=10), "finite"),
        (np.eye(3), np.array([[0, 1, 2]]), dict(), "exactly one"),
        (np.eye(3), np.array([[0, 1, 2]]), dict(resolution=10, voxel_size=0.1), "exactly one"),
        (np.eye(3), np.array([[0, 1, 2]]), dict(resolution=0), "resolution"),
        (np.eye(3), np.array([[0, 1, 2]]), dict(resolution=2.5), "resolution"),
        (np.eye(3), np.array([[0, 1, 2]]), dict(voxel_size=-1.0), "voxel size"),
        (np.eye(3), np.array([[0, 1, 2]]), dict(voxel_size=float("nan")), "voxel size"),
        (np.eye(3), np.array([[0, 1, 2]]), dict(resolution=10, padding=-1), "padding"),
        (np.eye(3), np.array([[0, 1, 2]]), dict(resolution=100000), "voxels"),
    ],
)
def test_bad_input_is_refused_with_a_reason(vertices, triangles, kwargs, words):
    with pytest.raises(WeatheringError, match=words.replace("(", r"\(").replace(")", r"\)")):
        voxelise(vertices, triangles, **kwargs)


def test_a_sheet_encloses_nothing_and_says_so():
    plane = trimesh.creation.box(extents=[1, 1, 1])
    top = plane.faces[plane.triangles_center[:, 2] > 0.49]
    with pytest.raises(WeatheringError, match="encloses no voxel"):
        voxelise(plane.vertices, top, resolution=16)
    with pytest.raises(WeatheringError, match="encloses no voxel"):
        voxelise(plane.vertices, top, voxel_size=0.3)


# --- the fast paths against plain ones -------------------------------------------------------------


def plain_occupancy(hits, shape):
    """The vote as first written: per axis a whole int16 winding grid by cumulative sum, the even-odd rule
    on the rays whose crossings do not sum to zero."""
    total = np.zeros(shape, dtype=np.uint8)
    for h in hits:
        n, stride = shape[h.axis], (shape[1] * shape[2], shape[2], 1)[h.axis]
        winding = np.zeros(shape, dtype=np.int16)
        np.add.at(winding.reshape(-1), h.key + stride, -h.sign.astype(np.int16))
        winding = np.cumsum(winding, axis=h.axis, dtype=np.int16)
        parity = np.zeros(shape, dtype=np.uint8)
        np.bitwise_xor.at(parity.reshape(-1), h.key + stride, 1)
        parity = np.bitwise_xor.accumulate(parity, axis=h.axis)
        last = np.take(winding, [n - 1], axis=h.axis)
        odd = np.broadcast_to(last != 0, shape)
        total += np.where(odd, parity == 1, winding != 0)
        total += np.where(odd, parity != np.take(parity, [n - 1], axis=h.axis), winding != last)
    return total >= 3


def plain_signed_distance(occupancy, hits):
    """The distance as first written: every axis' maxima scattered over a whole grid, offset by offset."""
    shape = occupancy.shape
    inv2 = np.zeros(shape, dtype=np.float32)
    for h in hits:
        axis, n = h.axis, shape[h.axis]
        stride = (shape[1] * shape[2], shape[2], 1)[axis]
        lo, hi = [slice(None)] * 3, [slice(None)] * 3
        lo[axis], hi[axis] = slice(0, -1), slice(1, None)
        differ = np.zeros(shape, dtype=bool)
        differ[tuple(lo)] = occupancy[tuple(lo)] != occupancy[tuple(hi)]
        below = np.flatnonzero(differ)
        frac = np.full(len(below), 0.5, dtype=np.float32)
        matched = np.zeros(len(below), dtype=bool)
        low, high = h.frac < 1e-4, h.frac > 1 - 1e-4
        for key, fr in ((h.key, h.frac), (h.key[low] - stride, np.ones(low.sum(), np.float32)),
                        (h.key[high] + stride, np.zeros(high.sum(), np.float32))):
            pos = np.minimum(np.searchsorted(below, key), len(below) - 1)
            match = (below[pos] == key) & ~matched[pos]
            frac[pos[match]] = fr[match]
            matched[pos[match]] = True
        coord = (below // stride) % n
        down, up = np.maximum(frac, 1e-4), np.maximum(1 - frac, 1e-4)
        part = np.zeros(inv2.size, dtype=np.float32)
        for o in range(8):
            ok = coord - o >= 0
            np.maximum.at(part, below[ok] - o * stride, 1 / (down[ok] + o) ** 2)
            ok = coord + 1 + o < n
            np.maximum.at(part, below[ok] + (1 + o) * stride, 1 / (up[ok] + o) ** 2)
        inv2 += part.reshape(shape)
    distance = 1.0 / np.sqrt(np.maximum(inv2, np.float32(1 / SDF_BAND**2)))
    return np.where(occupancy, -distance, distance)


def soup(count=300, seed=1):
    """Triangles anywhere: rays that cross them an odd number of times and sum to anything."""
    corners = np.random.default_rng(seed).normal(size=(count * 3, 3))
    return corners, np.arange(count * 3).reshape(-1, 3)


def messy_sphere():
    m = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    faces = m.faces[m.triangles_center[:, 2] < 0.8].copy()
    faces[::7] = faces[::7, ::-1]
    return m.vertices, faces


@pytest.mark.parametrize("mesh", ["sphere", "messy", "soup", "overlap"])
def test_occupancy_is_the_plain_winding_count(mesh):
    from core.volume import voxelise as vx

    s = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    v, f = {
        "sphere": (s.vertices, s.faces),
        "messy": messy_sphere(),
        "soup": soup(),
        "overlap": (np.vstack([s.vertices, s.vertices * 0.5 + 0.4]), np.vstack([s.faces, s.faces + len(s.vertices)])),
    }[mesh]
    p, grid = vx.index_triangles(v, f, voxel_size=0.045)
    hits, occupancy = vx._rays(p, grid.shape)
    assert np.array_equal(occupancy, plain_occupancy(hits, grid.shape))


@pytest.mark.parametrize("mesh", ["messy", "soup", "overlap"])
def test_boxes_and_sparse_lattices_of_messy_meshes_voxelise_like_the_whole_grid(mesh):
    """Tiles voxelise boxes (solid_box) and classify tiles from sparse lattices (occupancy_at): the same
    votes as the whole grid's, the even-odd rule on inconsistent rays included."""
    from core.volume import voxelise as vx

    s = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    v, f = {
        "messy": messy_sphere(),
        "soup": soup(),
        "overlap": (np.vstack([s.vertices, s.vertices * 0.5 + 0.4]), np.vstack([s.faces, s.faces + len(s.vertices)])),
    }[mesh]
    p, grid = vx.index_triangles(v, f, voxel_size=0.045)
    whole = vx._rays(p, grid.shape)[1]
    rng = np.random.default_rng(5)
    for _ in range(4):
        lo = rng.integers(0, np.array(grid.shape) - 2)
        hi = lo + rng.integers(1, np.array(grid.shape) - lo + 1)
        near = vx.triangles_near(p, lo, hi)
        got, _ = vx.solid_box(p[near], grid.shape, lo, hi)
        assert np.array_equal(got, whole[tuple(slice(a, b) for a, b in zip(lo, hi))])
        lines = [np.sort(rng.choice(n, size=rng.integers(1, n + 1), replace=False)) for n in grid.shape]
        assert np.array_equal(vx.occupancy_at(p, grid.shape, lines), whole[np.ix_(*lines)])


@pytest.mark.parametrize("threads", [True, False])
def test_signed_distance_is_the_plain_scatter_in_many_slabs(threads):
    from core.volume import voxelise as vx

    # a flat, tilted shell, so the grid has broad planes across axis 0 and the distance many slabs, and
    # a soup inside it for rays that disagree
    s = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    s.apply_scale([0.3, 1.0, 1.0])
    s.apply_transform(trimesh.transformations.rotation_matrix(0.2, [0, 1, 1]))
    corners, faces = soup(60, seed=2)
    v = np.vstack([s.vertices, corners * 0.2])
    f = np.vstack([s.faces, faces + len(s.vertices)])
    p, grid = vx.index_triangles(v, f, voxel_size=2 / 230)
    assert (1 << 19) // (grid.shape[1] * grid.shape[2]) * 4 < grid.shape[0]
    hits, occupancy = vx._rays(p, grid.shape)
    sdf = vx._signed_distance(occupancy, hits, threads)
    assert sdf.dtype == np.float32
    assert np.array_equal(sdf, plain_signed_distance(occupancy, hits))
