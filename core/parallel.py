"""Threads for numpy work: large array operations release the GIL, so independent pieces (the three
axes of the voxeliser, slabs of a material) run on every core without copying data to processes."""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

#: Worker threads: the machine's cores, capped where more would only add memory.
THREADS = max(1, min(8, os.cpu_count() or 1))


def map_threads(fn, items) -> list:
    """[fn(item) for item in items], the items spread over up to THREADS threads; the first error raises."""
    items = list(items)
    if len(items) <= 1 or THREADS == 1:
        return [fn(item) for item in items]
    with ThreadPoolExecutor(max_workers=min(THREADS, len(items))) as pool:
        return list(pool.map(fn, items))
