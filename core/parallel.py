"""Threads for numpy work: large array operations release the GIL, so independent pieces (the three
axes of the voxeliser, slabs of a material) run on every core without copying data to processes."""
from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

#: Worker threads: the machine's cores, capped where more would only add memory.
THREADS = max(1, min(8, os.cpu_count() or 1))


def map_threads(fn, items) -> list:
    """[fn(item) for item in items], the items spread over up to THREADS threads; the first error raises.
    Called from inside one of its own items it runs them in that thread: the outer call already keeps every
    core busy, and a pool per small inner call costs more than its work (the chunks of a big mesh)."""
    items = list(items)
    if len(items) <= 1 or THREADS == 1 or getattr(_inside, "item", False):
        return [fn(item) for item in items]

    def run(item):
        _inside.item = True
        try:
            return fn(item)
        finally:
            _inside.item = False

    with ThreadPoolExecutor(max_workers=min(THREADS, len(items))) as pool:
        return list(pool.map(run, items))


_inside = threading.local()
