"""Hash-based randomness: reproducible, order-independent, in range, and smooth where asked."""
import numpy as np

from core.material.noise import hash_uniform, permute_index, value_noise, value_noise_grid


def test_hash_is_a_function_of_its_keys_only():
    i = np.arange(1000)
    a = hash_uniform(i, 3, -7, seed=5, stream=2)
    perm = np.random.default_rng(0).permutation(1000)
    assert np.array_equal(hash_uniform(i[perm], 3, -7, seed=5, stream=2), a[perm])
    assert not np.array_equal(hash_uniform(i, 3, -7, seed=6, stream=2), a)
    assert not np.array_equal(hash_uniform(i, 3, -7, seed=5, stream=3), a)


def test_hash_is_uniform_and_uncorrelated():
    u = hash_uniform(np.arange(200_000), 0, 0, seed=1)
    assert u.min() >= 0 and u.max() < 1
    counts = np.histogram(u, bins=20, range=(0, 1))[0]
    assert counts.min() > 0.9 * 10_000 and counts.max() < 1.1 * 10_000
    assert abs(np.corrcoef(u[:-1], u[1:])[0, 1]) < 0.01


def test_value_noise_is_bounded_smooth_and_matches_the_lattice():
    rng = np.random.default_rng(2)
    p = rng.uniform(-30, 30, (20_000, 3))
    n = value_noise(p, 4.0, seed=3)
    assert np.abs(n).max() <= 1.0
    # On lattice points it is exactly the hashed lattice value.
    lattice = np.array([[8.0, -4.0, 12.0], [0.0, 0.0, 0.0]])
    k = (lattice / 4.0).astype(np.int64)
    assert np.allclose(value_noise(lattice, 4.0, seed=3), 2 * hash_uniform(k[:, 0], k[:, 1], k[:, 2], seed=3) - 1, atol=1e-6)
    # Smooth: nearby points have nearby values.
    d = value_noise(p + 0.05, 4.0, seed=3) - n
    assert np.abs(d).max() < 0.1


def test_dense_sparse_and_grid_evaluations_agree():
    xs, ys, zs = np.arange(-6, 9) * 0.7, np.arange(2, 11) * 0.7, np.arange(-3, 5) * 0.7
    grid = value_noise_grid(xs, ys, zs, 2.5, seed=4, stream=9)
    pts = np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), -1)
    dense = value_noise(pts, 2.5, seed=4, stream=9)
    far = np.concatenate([pts.reshape(-1, 3), [[1e5, -1e5, 1e5]]])  # forces the sparse path
    sparse = value_noise(far, 2.5, seed=4, stream=9)[:-1].reshape(grid.shape)
    # bit-identical: material_volume evaluates a slab densely or point by point and must not tell
    np.testing.assert_array_equal(grid, dense)
    np.testing.assert_array_equal(sparse, dense)


def test_permute_index_is_a_keyed_bijection_read_pointwise():
    for n in (1, 2, 3, 7, 8, 9, 100, 1024, 1025, 4097):
        for key in (0, -5, 2**40):
            q = permute_index(np.arange(n), n, key, seed=3, stream=1)
            assert q.dtype == np.int64
            np.testing.assert_array_equal(np.sort(q), np.arange(n))  # every index once: a permutation
    n = 1000
    full = permute_index(np.arange(n), n, 4, seed=3)
    # Pointwise: any subset, in any order and shape, reads the same entries.
    pick = np.random.default_rng(0).permutation(n)[:300]
    np.testing.assert_array_equal(permute_index(pick, n, 4, seed=3), full[pick])
    np.testing.assert_array_equal(permute_index(pick.reshape(10, 30), n, np.full((10, 1), 4), seed=3),
                                  full[pick].reshape(10, 30))
    # Keys far apart (hashed per element, not from a table of the key range) give each key's own values.
    wide = permute_index(pick[:, None], n, np.array([[4, 2**40, -(2**40)]]), seed=3)
    np.testing.assert_array_equal(wide[:, 0], full[pick])
    np.testing.assert_array_equal(wide[:, 1], permute_index(pick, n, 2**40, seed=3))
    np.testing.assert_array_equal(wide[:, 2], permute_index(pick, n, -(2**40), seed=3))
    # Keys, seeds and streams choose different permutations.
    for other in (permute_index(np.arange(n), n, 5, seed=3), permute_index(np.arange(n), n, 4, seed=4),
                  permute_index(np.arange(n), n, 4, seed=3, stream=1)):
        assert np.mean(other != full) > 0.95


def test_permute_index_looks_random():
    # Over many keys an index lands anywhere alike, neighbours land independently, and a permutation has
    # about one fixed point (a random permutation's expectation).
    n, keys = 97, np.arange(20_000)
    first = permute_index(0, n, keys, seed=1)
    counts = np.bincount(first, minlength=n)
    expected = len(keys) / n
    assert counts.min() > 0.6 * expected and counts.max() < 1.4 * expected
    second = permute_index(1, n, keys, seed=1)
    assert abs(np.mean(first < second) - 0.5) < 0.02
    assert abs(np.corrcoef(first, second)[0, 1]) < 0.03
    table = permute_index(np.arange(n)[:, None], n, keys[None, :2000], seed=1)
    assert 0.8 < np.mean(np.sum(table == np.arange(n)[:, None], axis=0)) < 1.2
