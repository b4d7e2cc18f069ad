"""Fragments across tiles: ``drop_fragments``' rule (connected pieces over the whole stone, judged against
the original part they came from) made exact over tiles.

Every tile labels its cube grown by one voxel on its upper sides (26-connected, cc3d), which holds every
26-adjacent pair of voxels whose lower corner lies in the cube, once for the weathered and once for the
original voxels (``fragment_links``). A node is (tile, label); a voxel beyond a cube links the node it has
there to the node its own tile gives it on that tile's lower faces; one connected-components pass over those
links (scipy.sparse.csgraph) gives the global pieces and parts, their sizes (voxels in the cubes) and which
part each piece came from, for the dense rule's decision (a single piece is kept, as there;
``dropped_labels``). The few tiles whose cube or mesh halo holds a dropped voxel (``affected_tiles``) are
meshed again from the final voxels of their neighbourhood (``final_voxels``; voxelise and mesh only: the
weathered cubes are kept as bits, the dropped labels found again by labelling the same grown cube).
"""
from __future__ import annotations

import numpy as np

from ...settings import WeatherSettings
from ...volume.grid import Grid
from ..plan import AIR, PROCESS, STONE, cube_bounds


def fragment_links(shape, occ, lo, hi) -> dict:
    """Per volume (weathered 'w', original 'o'): the labels of the cube grown by one voxel upwards, each
    label's voxels in the cube, its labels on the cube's three lower faces and on the three layers beyond
    the cube (planes, in the smallest integer type; see the module docstring); for 'w' also the original
    label each weathered label lies in. `lo`, `hi`: the cube in the tile's box."""
    from ...volume.morphology import label_pieces, label_sizes

    ext_hi = np.minimum(hi + 1, shape.shape)
    ext = tuple(slice(a, b) for a, b in zip(lo, ext_hi))
    n = tuple(int(b - a) for a, b in zip(lo, hi))
    inner = tuple(slice(0, k) for k in n)
    out, grown = {}, {}
    for name, vol in (("w", shape), ("o", occ)):
        labels, count = label_pieces(vol[ext])
        labels = labels.astype(np.uint16 if count < 2**16 else np.uint32, copy=False)
        grown[name] = labels
        # copies: a plane kept as a view would keep the whole grown cube's labels alive with the result
        low = [labels[tuple(slice(0, 1) if b == a else slice(0, n[b]) for b in range(3))].squeeze(a).copy()
               for a in range(3)]
        over = [labels[tuple(slice(n[a], n[a] + 1) if b == a else slice(None) for b in range(3))].squeeze(a).copy()
                if labels.shape[a] > n[a] else None for a in range(3)]
        out[name] = {"count": count, "sizes": label_sizes(labels[inner], count),
                     "low": low, "over": over}
    # each weathered piece lies inside one part of the original: the part of any of its voxels
    w, o = grown["w"], grown["o"]
    origin = np.zeros(out["w"]["count"] + 1, dtype=np.int64)
    if out["o"]["count"] == 1:
        origin[1:] = 1
    else:
        stone = w > 0
        origin[w[stone]] = o[stone]
    out["w"]["origin"] = origin
    return out


def dropped_labels(results, kinds, grid: Grid, tile: int, settings: WeatherSettings) -> dict:
    """{tile index: labels of its grown cube whose voxels in the cube drop}, by drop_fragments' rule on the
    global pieces. A node is (tile, label of its grown cube); the layer beyond a cube lies on its upper
    neighbours' lower faces, voxel for voxel, which links the node a voxel has in one to the node it has
    in the other."""
    from scipy import sparse
    from scipy.sparse import csgraph

    fraction = float(settings.drop_fragments)
    shape = np.asarray(grid.shape, np.int64)
    counts = np.asarray(kinds.shape)
    tiles_ = sorted(results) + [tuple(int(i) for i in idx) for idx in np.argwhere(kinds == STONE)]

    def dims(index):
        lo, hi = cube_bounds(index, tile, counts, shape)
        return tuple(int(x) for x in hi - lo)

    def info(index, name):
        if index in results:
            return results[index].fragments[name]
        # a stone tile: one label (1) for the whole grown cube
        n = dims(index)
        grown = tuple(k + (1 if (np.asarray(index) * tile + k)[a] < shape[a] else 0)
                      for a, k in enumerate(n))
        ones = np.ones
        return {"count": 1, "sizes": np.array([0, int(np.prod(n))]), "origin": np.array([0, 1]),
                "low": [ones(tuple(n[b] for b in range(3) if b != a), np.uint16) for a in range(3)],
                "over": [ones(tuple(grown[b] for b in range(3) if b != a), np.uint16) if grown[a] > n[a] else None
                         for a in range(3)]}

    comps, sizes, bases = {}, {}, {}
    for name in ("w", "o"):
        base, size_parts, tile_base = 0, [], {}
        for index in tiles_:
            tile_base[index] = base
            size_parts.append(np.asarray(info(index, name)["sizes"], np.int64))
            base += info(index, name)["count"] + 1
        edges = [np.zeros((0, 2), np.int64)]
        for index in tiles_:
            n = dims(index)
            for a, layer in enumerate(info(index, name)["over"]):
                if layer is None:
                    continue
                others = [b for b in range(3) if b != a]
                # the layer's part over each upper neighbour: the same rows, or the one row beyond
                for step in np.ndindex(2, 2):
                    if any(s and layer.shape[i] <= n[b] for i, (s, b) in enumerate(zip(step, others))):
                        continue
                    owner = np.asarray(index).copy()
                    owner[a] += 1
                    part = []
                    for i, (s, b) in enumerate(zip(step, others)):
                        owner[b] += s
                        part.append(slice(n[b], n[b] + 1) if s else slice(0, n[b]))
                    owner = tuple(int(x) for x in owner)
                    if not all(0 <= x < c for x, c in zip(owner, counts)) or kinds[owner] == AIR:
                        continue
                    here = layer[tuple(part)]
                    there = info(owner, name)["low"][a][tuple(slice(0, 1) if s else slice(None) for s in step)]
                    both = (here > 0) & (there > 0)
                    # one key per pair: a 1-D unique is many times faster than unique rows
                    width = int(info(owner, name)["count"]) + 1
                    keys = np.unique(here[both].astype(np.int64) * width + there[both])
                    edges.append(np.stack([keys // width + tile_base[index], keys % width + tile_base[owner]], 1))
        e = np.concatenate(edges)
        graph = sparse.coo_matrix((np.ones(len(e), np.int8), (e[:, 0], e[:, 1])), shape=(base, base))
        _, comp = csgraph.connected_components(graph, directed=False)
        comps[name], bases[name] = comp, tile_base
        sizes[name] = np.bincount(comp, weights=np.concatenate(size_parts), minlength=comp.max() + 1)
    w_comp, w_base, o_comp, o_base = comps["w"], bases["w"], comps["o"], bases["o"]
    # the pieces: components holding a voxel of some cube; each lies in the part of any of its voxels
    nodes, origin = [], []
    for index in tiles_:
        w = info(index, "w")
        has = np.flatnonzero(np.asarray(w["sizes"])[1:]) + 1
        nodes.append(w_base[index] + has)
        origin.append(o_comp[o_base[index] + np.asarray(w["origin"])[has]])
    nodes = np.concatenate(nodes) if nodes else np.zeros(0, np.int64)
    origin = np.concatenate(origin) if origin else np.zeros(0, np.int64)
    real = w_comp[nodes]
    pieces = np.unique(real)
    if len(pieces) <= 1:
        return {}
    part_of = np.zeros(w_comp.max() + 1, np.int64)
    part_of[real] = origin
    keep = sizes["w"][pieces] >= fraction * sizes["o"][part_of[pieces]]
    gone = np.zeros(w_comp.max() + 1, bool)
    gone[pieces[~keep]] = True
    dropped = {}
    for index in sorted(results):
        count = results[index].fragments["w"]["count"]
        labels = np.flatnonzero(gone[w_comp[w_base[index] + np.arange(1, count + 1)]]) + 1
        if len(labels):
            dropped[index] = labels
    return dropped


def affected_tiles(dropped, kinds, tile: int, mesh: int, counts) -> list:
    """Processed tiles whose cube grown by the mesh halo meets a cube that lost a fragment."""
    if not dropped:
        return []
    reach = -(-mesh // tile)
    out = set()
    for index in dropped:
        for d in np.ndindex(*(2 * reach + 1,) * 3):
            n = tuple(int(i + o - reach) for i, o in zip(index, d))
            if all(0 <= x < c for x, c in zip(n, counts)) and kinds[n] == PROCESS:
                out.add(n)
    return sorted(out)


def final_voxels(results, kinds, grid: Grid, tile: int, dropped):
    """Apply the drops to the kept cubes and return a reader of the final voxels on any box."""
    from ...volume.morphology import label_pieces

    shape = np.asarray(grid.shape, np.int64)
    counts = np.asarray(kinds.shape)
    raw, final_cubes = {}, {}

    def weathered(index):
        if index not in raw:
            lo, hi = cube_bounds(index, tile, counts, shape)
            dims = tuple(int(x) for x in hi - lo)
            if kinds[index] == PROCESS:
                raw[index] = np.unpackbits(results[index].core, count=int(np.prod(dims))).reshape(dims).view(bool)
            else:
                raw[index] = np.full(dims, kinds[index] == STONE)
        return raw[index]

    def read(lo, hi, cube):
        out = np.zeros(tuple(int(x) for x in hi - lo), dtype=bool)
        first, last = np.minimum(lo // tile, counts - 1), np.minimum((hi - 1) // tile, counts - 1)
        for offset in np.ndindex(*(int(x) for x in last - first + 1)):
            index = tuple(int(i + f) for i, f in zip(offset, first))
            c_lo, c_hi = cube_bounds(index, tile, counts, shape)
            a, b = np.maximum(lo, c_lo), np.minimum(hi, c_hi)
            out[tuple(slice(x - y, z - y) for x, z, y in zip(a, b, lo))] = \
                cube(index)[tuple(slice(x - c, z - c) for x, z, c in zip(a, b, c_lo))]
        return out

    def final(index):
        if index not in final_cubes:
            bits = weathered(index)
            if index in dropped:
                # the tile's grown cube, rebuilt from the weathered cubes, gives the tile's own labels
                lo, hi = cube_bounds(index, tile, counts, shape)
                labels, _ = label_pieces(read(lo, np.minimum(hi + 1, shape), weathered))
                inner = tuple(slice(0, int(x)) for x in hi - lo)
                bits = bits & ~np.isin(labels[inner], dropped[index])
            final_cubes[index] = bits
        return final_cubes[index]

    return lambda lo, hi: read(np.asarray(lo, np.int64), np.asarray(hi, np.int64), final)
