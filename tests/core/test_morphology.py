"""Morphology against a brute-force reading of the paper's set definitions (§3.1)."""
import itertools

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from core.volume import morphology as mo
from core.errors import WeatheringError


def as_set(volume):
    return {tuple(int(c) for c in v) for v in np.argwhere(volume)}


def trans(points, d):
    return {(p[0] + d[0], p[1] + d[1], p[2] + d[2]) for p in points}


def brute_dilation(volume, se):
    out = set()
    for e in se:
        out |= trans(as_set(volume), e)
    return out


def brute_erosion(volume, se):
    a = as_set(volume)
    universe = set(itertools.product(*(range(n) for n in volume.shape)))
    out = universe
    for e in se:
        out &= trans(a, -np.asarray(e))
    return out


def inside(points, shape):
    return {p for p in points if all(0 <= c < n for c, n in zip(p, shape))}


def brute_opening(volume, se):
    """The paper's opening on unbounded sets, seen through the array: the erosion is taken over every
    voxel of Z³ (only translates A − e can hold it, so those are the candidates), the dilation of that
    set is then cut to the array."""
    a = as_set(volume)
    candidates = set().union(*(trans(a, -np.asarray(e)) for e in se)) if len(se) else set()
    eroded = {x for x in candidates if all((x[0] + e[0], x[1] + e[1], x[2] + e[2]) in a for e in se)}
    opened = set()
    for e in se:
        opened |= trans(eroded, e)
    return inside(opened, volume.shape)


def brute_ball(radius):
    r = int(np.ceil(radius))
    return {v for v in itertools.product(range(-r, r + 1), repeat=3) if np.sqrt(sum(c * c for c in v)) <= radius + 1e-12}


@pytest.mark.parametrize("radius", [0, 0.5, 1, 1.5, np.sqrt(2), np.sqrt(3), 2, 2.9, 3, 4.25, 6])
def test_ball_is_every_offset_within_the_radius(radius):
    got = mo.ball(radius)
    assert got.shape[1] == 3 and got.dtype.kind == "i"
    assert {tuple(v) for v in got} == brute_ball(radius)
    assert len(got) == len({tuple(v) for v in got})


def test_ball_zero_is_the_origin():
    assert mo.ball(0).tolist() == [[0, 0, 0]]


def test_papers_figure_4_example():
    # Fig. 2/4: a small object opened with E = {(0,0,0), (1,0,0)} loses voxels that have no neighbour along +i.
    a = np.zeros((4, 3, 3), bool)
    a[0:2, 0, 0] = True
    a[2, 1, 1] = True
    se = np.array([[0, 0, 0], [1, 0, 0]])
    assert as_set(mo.erosion(a, se)) == {(0, 0, 0)}
    assert as_set(mo.opening(a, se)) == {(0, 0, 0), (1, 0, 0)}
    assert as_set(mo.dilation(a, se)) == {(0, 0, 0), (1, 0, 0), (2, 0, 0), (2, 1, 1), (3, 1, 1)}


volumes = st.builds(
    lambda seed, p, shape: np.random.default_rng(seed).random(shape) < p,
    st.integers(0, 2**31), st.floats(0.2, 0.95),
    st.tuples(st.integers(1, 7), st.integers(1, 7), st.integers(1, 7)),
)
offsets = st.lists(st.tuples(st.integers(-3, 3), st.integers(-3, 3), st.integers(-3, 3)), min_size=1, max_size=6)


@settings(max_examples=150, deadline=None)
@given(volumes, offsets)
def test_generic_se_matches_set_definitions(volume, se):
    se = np.array(se)
    assert as_set(mo.dilation(volume, se)) == inside(brute_dilation(volume, se), volume.shape)
    assert as_set(mo.erosion(volume, se)) == brute_erosion(volume, se)
    assert as_set(mo.opening(volume, se)) == brute_opening(volume, se)


def test_opening_with_an_se_without_the_origin_keeps_voxels_whose_erosion_lies_outside_the_array():
    # erosion(A, {(1,0,0)}) of the voxel (0,1,1) is (-1,1,1), outside the array; the paper's sets are
    # unbounded, so the dilation brings the voxel back.
    a = np.zeros((3, 3, 3), bool)
    a[0, 1, 1] = True
    se = np.array([[1, 0, 0]])
    assert as_set(mo.opening(a, se)) == {(0, 1, 1)} == brute_opening(a, se)
    # The same along every axis and sign, with SEs reaching several voxels.
    rng = np.random.default_rng(3)
    for _ in range(20):
        volume = rng.random((5, 4, 6)) < 0.6
        se = rng.integers(-3, 4, size=(3, 3))
        se = se[np.any(se != 0, axis=1)]
        assert as_set(mo.opening(volume, se)) == brute_opening(volume, se)


@settings(max_examples=60, deadline=None)
@given(volumes, st.floats(0, 3.6))
def test_ball_fast_path_matches_set_definitions(volume, radius):
    se = mo.ball(radius)
    assert mo._ball_radius_squared(se) is not None and len(se) > 0
    limit = mo.SHIFT_LIMIT
    mo.SHIFT_LIMIT = 0  # every ball through the distance transform, however small
    try:
        assert as_set(mo.erosion(volume, se)) == brute_erosion(volume, se)
        assert as_set(mo.dilation(volume, se)) == inside(brute_dilation(volume, se), volume.shape)
    finally:
        mo.SHIFT_LIMIT = limit
    assert as_set(mo.erosion(volume, se)) == brute_erosion(volume, se)
    assert as_set(mo.dilation(volume, se)) == inside(brute_dilation(volume, se), volume.shape)


@pytest.mark.parametrize("radius", [1, 2.5, 4])
def test_ball_fast_path_equals_generic_path_on_larger_volumes(radius):
    rng = np.random.default_rng(int(radius * 10))
    from scipy import ndimage
    a = ndimage.binary_closing(rng.random((24, 22, 20)) < 0.55, iterations=2)
    se = mo.ball(radius)
    shuffled = se[rng.permutation(len(se))][:-1]  # a ball minus one offset is not a ball: generic path
    assert mo._ball_radius_squared(shuffled) is None
    generic_e = np.ones_like(a)
    for e in se:
        generic_e &= mo.erosion(a, e[None, :])
    generic_d = np.zeros_like(a)
    for e in se:
        generic_d |= mo.dilation(a, e[None, :])
    assert np.array_equal(mo.erosion(a, se), generic_e)
    assert np.array_equal(mo.dilation(a, se), generic_d)
    assert np.array_equal(mo.opening(a, se), mo.dilation(generic_e, se))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(0, 7), st.sampled_from([1, 2, 4, 8]),
       st.tuples(*[st.integers(1, 23)] * 3))
def test_near_blocks_holds_every_voxel_within_reach_along_each_axis(seed, reach, block, shape):
    rng = np.random.default_rng(seed)
    a = rng.random(shape) < rng.choice([0.002, 0.02, 0.2])
    near = mo.near_blocks(a, reach, block)
    assert near.shape == a.shape and near.dtype == bool
    # the cube of half-width `reach` around each True voxel (which holds its ball of that radius)
    cube = np.zeros_like(a)
    for x in np.argwhere(a):
        cube[tuple(slice(max(0, c - reach), c + reach + 1) for c in x)] = True
    assert not (cube & ~near).any()
    # and no more than whole blocks within that many blocks: nothing farther than reach + 2 blocks
    if a.any():
        far = np.ones_like(a)
        for x in np.argwhere(a):
            far[tuple(slice(max(0, c - reach - 2 * block), c + reach + 2 * block + 1) for c in x)] = False
        assert not (near & far).any()
    else:
        assert not near.any()


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.5, 5.0), st.sampled_from([2, 4, 8]))
def test_dilate_ball_near_is_exact_on_the_voxels_it_was_made_for(seed, radius, block):
    from scipy import ndimage
    rng = np.random.default_rng(seed)
    shape = tuple(rng.integers(8, 30, 3))
    stone = ndimage.binary_closing(rng.random(shape) < 0.5, iterations=2)
    b = stone & (rng.random(shape) < 0.3)
    r2 = mo.radius_squared(radius)
    near = mo.near_blocks(stone, int(np.floor(np.sqrt(r2))), block)
    # scipy's dilation with the ball as its structure: an implementation independent of ours
    # (its reach is ⌊√r²⌋, which a radius a hair under a whole number rounds up to: not int(radius))
    reach = int(np.floor(np.sqrt(r2)))
    ball = np.zeros((2 * reach + 1,) * 3, bool)
    ball[tuple((mo.ball(radius) + reach).T)] = True
    expected = ndimage.binary_dilation(b, structure=ball) if b.any() else np.zeros_like(b)
    got = mo.dilate_ball(b, r2, near=near)
    assert np.array_equal(got & stone, expected & stone)
    assert not (b & ~got).any()


def test_opening_properties_on_a_cube():
    a = np.zeros((30, 30, 30), bool)
    a[5:25, 5:25, 5:25] = True
    a[14:16, 14:16, 25:29] = True  # a thin spike
    e = mo.ball(3)
    o = mo.opening(a, e)
    assert not (o & ~a).any()  # anti-extensive
    assert np.array_equal(mo.opening(o, e), o)  # idempotent (§4.2)
    assert not o[14:16, 14:16, 26:29].any()  # the spike is removed (a ball tip may round its foot)
    assert not o[5, 5, 5] and o[15, 15, 5]  # corners rounded, faces kept


def test_inputs_are_not_modified():
    rng = np.random.default_rng(1)
    a = rng.random((8, 8, 8)) < 0.7
    keep = a.copy()
    se = np.array([[0, 0, 0], [1, 0, 0]])
    se_keep = se.copy()
    for f in (mo.dilation, mo.erosion, mo.opening):
        f(a, se)
        f(a, mo.ball(2))
    assert np.array_equal(a, keep) and np.array_equal(se, se_keep)


def test_se_larger_than_the_volume():
    a = np.ones((3, 3, 3), bool)
    assert not mo.erosion(a, np.array([[5, 0, 0]])).any()
    assert not mo.dilation(a, np.array([[5, 0, 0]])).any()
    assert not mo.erosion(a, mo.ball(2)).any()


def test_bad_input_is_refused():
    with pytest.raises(WeatheringError, match="3-D"):
        mo.erosion(np.ones((3, 3), bool), mo.ball(1))
    with pytest.raises(WeatheringError, match=r"\(n, 3\)"):
        mo.dilation(np.ones((3, 3, 3), bool), np.array([1, 2, 3]))
    with pytest.raises(WeatheringError, match="≥ 0"):
        mo.ball(-1)
    with pytest.raises(WeatheringError, match="True/False"):
        mo.opening(np.full((3, 3, 3), 2), mo.ball(1))
    with pytest.raises(ValueError):  # the error is a ValueError for callers that catch those
        mo.ball(float("nan"))


def test_scipy_fallback_gives_the_same_voxels(monkeypatch):
    # The extension must work where the optional `edt` wheel is missing.
    rng = np.random.default_rng(5)
    a = rng.random((20, 18, 16)) < 0.8
    se = mo.ball(2.5)
    with_edt = (mo.erosion(a, se), mo.dilation(a, se), mo.opening(a, se))
    monkeypatch.setattr(mo, "_edt", None)
    without = (mo.erosion(a, se), mo.dilation(a, se), mo.opening(a, se))
    for x, y in zip(with_edt, without):
        assert np.array_equal(x, y)


def brute_pieces(volume):
    """26-connected pieces by flood fill over the set of voxels: a set of frozensets."""
    todo = as_set(volume)
    pieces = set()
    steps = [d for d in itertools.product((-1, 0, 1), repeat=3) if d != (0, 0, 0)]
    while todo:
        seed = todo.pop()
        piece, front = {seed}, [seed]
        while front:
            p = front.pop()
            for d in steps:
                q = (p[0] + d[0], p[1] + d[1], p[2] + d[2])
                if q in todo:
                    todo.remove(q)
                    piece.add(q)
                    front.append(q)
        pieces.add(frozenset(piece))
    return pieces


def labelled_pieces(labels, count):
    assert labels.min() == 0 and (count == 0 or labels.max() == count)
    return {frozenset(as_set(labels == k)) for k in range(1, count + 1)}


@pytest.mark.parametrize("library", [True, False], ids=["cc3d", "scipy"])
@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.2, 0.6))
def test_label_pieces_matches_a_flood_fill(library, seed, density):
    # cc3d where its wheel is installed, scipy where not: both must find the same 26-connected pieces
    a = np.random.default_rng(seed).random((9, 8, 7)) < density
    saved = mo._cc3d
    try:
        if not library:
            mo._cc3d = None
        elif mo._cc3d is None:
            pytest.skip("cc3d is not installed")
        labels, count = mo.label_pieces(a)
    finally:
        mo._cc3d = saved
    assert labelled_pieces(labels, count) == brute_pieces(a)


@pytest.mark.parametrize("density, few", [(0.08, None), (0.22, None), (0.22, 8), (0.7, None)],
                         ids=["hundreds", "dozens", "eight", "one"])
@pytest.mark.parametrize("seed", range(3))
def test_label_sizes_and_keep_labels_match_their_definitions(seed, density, few):
    # label_sizes is bincount and keep_labels is keep[labels], whatever the count: one by one for few
    # labels, the big ones by comparison and the rest by bincount for many; on a box (a view) too
    rng = np.random.default_rng(seed)
    labels, count = mo.label_pieces(rng.random((30, 28, 26)) < density)
    if few:
        labels, count = np.where(labels <= few, labels, 0), few
    for view in (labels, labels[2:25, 1:, :20]):
        assert np.array_equal(mo.label_sizes(view, count), np.bincount(view.ravel(), minlength=count + 1))
    sizes = np.bincount(labels.ravel(), minlength=count + 1)
    for keep in (sizes >= np.median(sizes[1:]), sizes == sizes[1:].max(), sizes < sizes[1:].max(),
                 rng.random(count + 1) < 0.5):
        keep[0] = False
        assert np.array_equal(mo.keep_labels(labels, keep), keep[labels])


def pieces_on_bricks(volume):
    """BrickPieces' partition as labelled_pieces reads it: a label per voxel from its ``at``."""
    from core.volume.pieces import BrickPieces

    found = BrickPieces(volume)
    labels = np.zeros(volume.shape, np.int64)
    where = np.nonzero(volume)
    labels[where] = found.at(where)
    return found, labels


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.15, 0.97), st.tuples(*[st.integers(1, 27)] * 3))
def test_pieces_on_bricks_match_a_flood_fill(seed, density, shape):
    # rings of ten voxels round each brick the surface crosses, full bricks joined on the brick grid: the
    # same pieces as the flood fill, their sizes, and a voxel of each; shapes cut by the grid's edge or not,
    # a last axis of whole 64-bit words or not, and dense enough that whole bricks are full
    a = np.random.default_rng(seed).random(shape) < density
    if density > 0.6:
        a = ~mo.dilation(~a, mo.ball(1)) | (np.random.default_rng(seed + 1).random(shape) < 0.02)
    found, labels = pieces_on_bricks(a)
    assert {frozenset(as_set(labels == k)) for k in range(1, found.count + 1)} == brute_pieces(a)
    assert np.array_equal(found.sizes, np.bincount(labels.ravel(), minlength=found.count + 1))
    assert np.array_equal(found.at(found.first_voxels()), np.arange(1, found.count + 1))


@pytest.mark.parametrize("case", ["corner", "gap", "full only", "crumb in a ring", "edge cut", "all", "none",
                                  "random"])
def test_pieces_on_bricks_join_full_bricks_at_a_corner_and_keep_a_one_voxel_gap(case):
    a = np.zeros((24, 24, 24), bool)
    if case == "corner":  # two full bricks touching at one corner, through no ring: one piece
        a[0:8, 0:8, 0:8] = a[8:16, 8:16, 8:16] = True
    elif case == "gap":  # a voxel's gap between two solid blocks: two pieces, bricks of both full
        a[0:8, 0:16, 0:16] = a[9:24, 0:16, 0:16] = True
    elif case == "full only":  # a piece of full bricks only, beside a crumb
        a[8:24, 8:24, 8:16] = True
        a[2, 2, 2] = True
    elif case == "crumb in a ring":  # a crumb in one brick diagonal to a corner of another's piece
        a[7, 7, 7] = a[8, 8, 8] = a[15, 16, 15] = True
    elif case == "edge cut":  # stone up to a grid edge that cuts its last bricks
        a = np.ones((19, 13, 21), bool)
        a[5, :, :] = False
    elif case == "all":
        a[:] = True
    elif case == "random":  # many small pieces across many rings
        a = np.random.default_rng(5).random((24, 24, 24)) < 0.3
    found, labels = pieces_on_bricks(a)
    assert {frozenset(as_set(labels == k)) for k in range(1, found.count + 1)} == brute_pieces(a)
    assert np.array_equal(found.sizes, np.bincount(labels.ravel(), minlength=found.count + 1))
    keep = np.zeros(found.count + 1, bool)
    keep[1::2] = True
    assert np.array_equal(found.keep(keep), keep[labels])


@pytest.mark.parametrize("slabs", [False, True])
@pytest.mark.parametrize("shape", [(9, 10, 16), (17, 3, 8), (8, 8, 24), (5, 6, 7), (75, 4, 9)])
def test_brick_any_and_all_read_in_words_match_the_runs(shape, slabs, monkeypatch):
    # a bool volume with whole words along its last axis is reduced eight voxels at a time; slabs: a big
    # volume's slabs of whole bricks on every thread (the last one cut by the grid's edge or not)
    from core.volume import bricks
    from core.volume.bricks import brick_reduce, brick_runs

    if slabs:
        monkeypatch.setattr(bricks, "_SLABS_FROM", 0)
        monkeypatch.setattr(bricks, "THREADS", 2)

    rng = np.random.default_rng(sum(shape))
    for a in (rng.random(shape) < 0.5, rng.random(shape) < 0.97, np.ones(shape, bool)):
        for op in (np.logical_or, np.logical_and):
            runs = a
            for axis in range(3):
                runs = brick_runs(runs, axis, op)
            assert np.array_equal(brick_reduce(a, op), runs)
            assert np.array_equal(brick_reduce(a[:, :, ::-1], op), brick_reduce(np.ascontiguousarray(a[:, :, ::-1]), op))
