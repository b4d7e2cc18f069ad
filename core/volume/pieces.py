"""Connected pieces of a bool volume (26-connected, as ``morphology.label_pieces``), and what a fragment
rule needs of them: their sizes, which piece of a coarser partition holds each, and the volume with some
removed.

A big volume is labelled on its 8³ bricks (issue 21): a labelling of the whole grid is a pass and a 32-bit
label per voxel (4 GiB at 1024³), where only the bricks a surface crosses need one.

* A *full* brick (stone in all its voxels) is connected within itself, and two full bricks next to each
  other (face, edge or corner) are connected: the full bricks are labelled on the brick grid.
* Each *partial* brick (some stone, some air, or cut by the grid's edge) is labelled with a ring of its
  neighbours' voxels (10³): every pair of 26-neighbours in the volume lies together in the ring of the brick
  holding one of them, so the labels of a ring are parts of the volume's pieces. The rings are labelled in
  one call, a blank plane between each.
* The pieces are the connected components of the graph whose nodes are those labels and the full bricks'
  components, joined wherever a ring voxel is a voxel of a neighbouring brick (once per pair of partial
  bricks, from one side; a full neighbour from the partial brick's side).

The same partition as ``label_pieces`` (tests compare them on many shapes); the numbering differs.
"""
from __future__ import annotations

import itertools
from functools import cached_property

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .bricks import BRICK, brick_reduce, brick_view, whole_bricks
from .morphology import as_volume, keep_labels, label_pieces, label_sizes

#: From this many voxels a volume is labelled on its bricks; below, a labelling of the grid is as fast.
ON_BRICKS_FROM = 1 << 24

_RING = BRICK + 2
#: The 26 directions to a neighbouring brick, and the 13 from which a pair of partial bricks is joined.
_DIRECTIONS = [d for d in itertools.product((-1, 0, 1), repeat=3) if d != (0, 0, 0)]
_FORWARD = [d for d in _DIRECTIONS if d > (0, 0, 0)]


def pieces(volume, *, on_bricks=None):
    """The 26-connected pieces of a bool volume: ``BrickPieces`` from ON_BRICKS_FROM voxels (or where
    on_bricks says so), else ``GridPieces``."""
    a = as_volume(volume)
    if on_bricks is None:
        on_bricks = a.size >= ON_BRICKS_FROM
    return BrickPieces(a) if on_bricks else GridPieces(a)


class GridPieces:
    """Pieces labelled over the whole grid: ``count``, ``sizes`` (voxels a piece, index 0 the background)."""

    def __init__(self, volume: np.ndarray):
        self.volume = volume
        self.labels, self.count = label_pieces(volume)

    @cached_property
    def sizes(self) -> np.ndarray:
        return label_sizes(self.labels, self.count)

    def part_of(self, parts: "GridPieces") -> np.ndarray:
        """For each piece (index 0 unused), the piece of `parts` holding it: a partition of a volume holding
        this one (weathering never adds voxels), labelled the same way."""
        origin = np.ones(self.count + 1, dtype=np.int64)
        if parts.count > 1:
            stone = self.labels != 0
            origin[self.labels[stone]] = parts.labels[stone]
        return origin

    def keep(self, keep: np.ndarray) -> np.ndarray:
        """The volume with the pieces whose `keep` (one bool a piece, index 0 False) is False removed."""
        return keep_labels(self.labels, keep)


class BrickPieces:
    """Pieces labelled on the bricks (the module's docstring): ``count``, ``sizes`` as ``GridPieces``'."""

    def __init__(self, volume: np.ndarray):
        a = volume
        self.volume = a
        stone = brick_reduce(a, np.logical_or)
        self.full = brick_reduce(a, np.logical_and) & whole_bricks(a.shape)
        self.coords = np.argwhere(stone & ~self.full)
        self.slot = np.full(stone.shape, -1, np.int64)
        self.slot[tuple(self.coords.T)] = np.arange(len(self.coords))
        full_labels, full_count = label_pieces(self.full)
        self.full_labels = full_labels

        own = self._gather()
        # each direction's neighbours, looked up once for the rings and the joins
        neighbours = {d: self._neighbour(d) for d in _DIRECTIONS}
        rings = self._rings(own, neighbours)
        # one labelling of every ring: a blank plane after each keeps them apart
        labels, local = label_pieces(rings.reshape(-1, _RING, _RING))
        self.rings = labels.reshape(rings.shape)
        self.local = local
        nodes = local + full_count + 1  # 0 (the air), the rings' labels, then the full bricks' pieces
        first, second = self._joins(local, neighbours)
        del neighbours
        # bool weights: duplicate joins sum to True (small integers would wrap to 0, which is no edge)
        graph = coo_matrix((np.ones(len(first), bool), (first, second)), shape=(nodes, nodes))
        _, component = connected_components(graph, directed=False)

        inner = self.rings[:, 1:1 + BRICK, 1:1 + BRICK, 1:1 + BRICK]
        node_size = np.zeros(nodes, np.int64)
        node_size[:local + 1] = np.bincount(inner.reshape(-1), minlength=local + 1)
        node_size[local + 1:] = np.bincount(full_labels[self.full], minlength=full_count + 1)[1:] * BRICK ** 3
        node_size[0] = 0
        size = np.bincount(component, weights=node_size).astype(np.int64)
        # A ring's voxels joined to nothing from this side (a neighbour joins that pair from its own) hold no
        # voxel of their own: their components are empty and no piece.
        real = size[component] > 0
        real[0] = False
        first = np.flatnonzero(real)[np.unique(component[real], return_index=True)[1]]
        first.sort()  # pieces numbered 1.. in the order of their first node, the air 0
        renumber = np.zeros(len(size), np.int64)
        renumber[component[first]] = np.arange(1, len(first) + 1)
        self.node_piece = np.where(real, renumber[component], 0)
        self.count = len(first)
        self.sizes = np.zeros(self.count + 1, np.int64)
        self.sizes[1:] = size[component[first]]
        self.sizes[0] = a.size - int(self.sizes[1:].sum())

    def _gather(self) -> np.ndarray:
        """The partial bricks' voxels, (n, 8, 8, 8), False beyond the grid."""
        a = self.volume
        out = np.zeros((len(self.coords),) + (BRICK,) * 3, bool)
        whole = whole_bricks(a.shape)[tuple(self.coords.T)]
        c = self.coords[whole]
        out[whole] = brick_view(a)[c[:, 0], c[:, 1], c[:, 2]]
        for b in np.flatnonzero(~whole):
            s = self.coords[b] * BRICK
            e = np.minimum(s + BRICK, a.shape)
            out[b, :e[0] - s[0], :e[1] - s[1], :e[2] - s[2]] = a[s[0]:e[0], s[1]:e[1], s[2]:e[2]]
        return out

    def _neighbour(self, d):
        """(slot, full): each partial brick's neighbour in direction d: its slot among the partial bricks
        (-1 if it is not one) and whether it is a full brick."""
        c = self.coords + np.asarray(d)
        inside = np.all((c >= 0) & (c < np.asarray(self.full.shape)), axis=1)
        c = np.clip(c, 0, np.asarray(self.full.shape) - 1)
        at = tuple(c.T)
        return np.where(inside, self.slot[at], -1), inside & self.full[at], at

    def _rings(self, own: np.ndarray, neighbours: dict) -> np.ndarray:
        """Each partial brick with the ring of voxels around it, (n, 11, 10, 10): the eleventh plane blank.
        neighbours: ``_neighbour(d)`` of each direction."""
        rings = np.zeros((len(own), _RING + 1, _RING, _RING), bool)
        rings[:, 1:1 + BRICK, 1:1 + BRICK, 1:1 + BRICK] = own
        for d in _DIRECTIONS:
            slot, full, _ = neighbours[d]
            dst = _ring_side(d)
            src = tuple(slice(None) if k == 0 else (0 if k > 0 else BRICK - 1) for k in d)
            have = np.flatnonzero(slot >= 0)
            rings[(have,) + dst] = own[(slot[have],) + src]
            rings[(np.flatnonzero(full),) + dst] = True
        return rings

    def _joins(self, local: int, neighbours: dict):
        """The graph's edges: ring voxels that are voxels of a neighbouring brick, node against node."""
        first, second = [], []
        for d in _DIRECTIONS:
            slot, full, at = neighbours[d]
            dst = _ring_side(d)
            if d in _FORWARD:
                have = np.flatnonzero(slot >= 0)
                # the same voxel in the neighbour's ring: one brick back along d
                there = tuple(s if isinstance(s, slice) else s - BRICK * k for s, k in zip(dst, d))
                mine = self.rings[(have,) + dst]
                theirs = self.rings[(slot[have],) + there]
                stone = mine != 0
                first.append(mine[stone])
                second.append(theirs[stone])
            which = np.flatnonzero(full)
            mine = self.rings[(which,) + dst].reshape(len(which), _side_voxels(d))
            node = local + self.full_labels[tuple(a[which] for a in at)]
            first.append(mine.reshape(-1))
            second.append(np.repeat(node, mine.shape[1]))
        return (np.concatenate(first).astype(np.int64, copy=False),
                np.concatenate(second).astype(np.int64, copy=False))

    def at(self, index) -> np.ndarray:
        """The piece at voxels `index` (three int arrays; 0 where there is no stone)."""
        index = [np.asarray(i, np.int64) for i in index]
        brick = tuple(i // BRICK for i in index)
        out = np.zeros(len(index[0]), np.int64)
        full = self.full[brick]
        out[full] = self.node_piece[self.local + self.full_labels[tuple(b[full] for b in brick)]]
        slot = self.slot[brick]
        part = slot >= 0
        inner = tuple(i[part] % BRICK + 1 for i in index)
        out[part] = self.node_piece[self.rings[(slot[part],) + inner]]
        return out

    def first_voxels(self) -> tuple:
        """One voxel of each piece (three int arrays, a row per piece 1..count)."""
        where = np.full(self.count + 1, -1, np.int64)
        inner = self.rings[:, 1:1 + BRICK, 1:1 + BRICK, 1:1 + BRICK]
        piece = self.node_piece[inner.reshape(-1)]
        # whichever voxel of a piece the repeated index keeps, it is one of that piece's
        where[piece] = np.arange(len(piece))
        index = np.zeros((self.count + 1, 3), np.int64)
        ring = where >= 0
        b, rest = np.divmod(where[ring], BRICK ** 3)
        index[ring] = self.coords[b] * BRICK + np.stack(np.unravel_index(rest, (BRICK,) * 3), axis=1)
        full = np.argwhere(self.full)
        fp = self.node_piece[self.local + self.full_labels[tuple(full.T)]]
        lacking = ~ring[fp]
        index[fp[lacking]] = full[lacking] * BRICK  # a piece of full bricks only: a corner of one
        return tuple(index[1:].T)

    def part_of(self, parts: "BrickPieces") -> np.ndarray:
        """As ``GridPieces.part_of``."""
        origin = np.ones(self.count + 1, dtype=np.int64)
        if parts.count > 1:
            origin[1:] = parts.at(self.first_voxels())
        return origin

    def keep(self, keep: np.ndarray) -> np.ndarray:
        """As ``GridPieces.keep``, written into a copy of the volume brick by brick."""
        out = self.volume.copy()
        piece_keep = np.asarray(keep, bool)
        dropped_full = np.argwhere(self.full & ~piece_keep[self.node_piece[self.local + self.full_labels]])
        brick_view(out)[tuple(dropped_full.T)] = False
        inner = self.rings[:, 1:1 + BRICK, 1:1 + BRICK, 1:1 + BRICK]
        kept = piece_keep[self.node_piece[inner]]
        changed = np.flatnonzero(np.any((inner != 0) & ~kept, axis=(1, 2, 3)))
        for b in changed:
            s = self.coords[b] * BRICK
            e = np.minimum(s + BRICK, out.shape)
            out[s[0]:e[0], s[1]:e[1], s[2]:e[2]] &= kept[b, :e[0] - s[0], :e[1] - s[1], :e[2] - s[2]]
        return out


def _ring_side(d) -> tuple:
    """Where a ring holds its neighbour's voxels in direction d (a brick's voxels at 1..8)."""
    return tuple(slice(1, 1 + BRICK) if k == 0 else (1 + BRICK if k > 0 else 0) for k in d)


def _side_voxels(d) -> int:
    """Voxels of a ring on the side towards direction d: a face's 64, an edge's 8, a corner's 1."""
    return BRICK ** sum(1 for k in d if k == 0)
