"""Tiled, out-of-core weathering: the dense job's result from cubes of the grid with halos.

How a job is cut and which tiles run is the plan's (``core.job.plan``, with the halos' derivation); what
it costs is ``core.job.costs``'s. Here: the tile worker (``task``: one tile, plain picklable data in and
out), the fragments judged across tiles (``fragments``), the weld of the tiles' pieces into one mesh
(``weld``), and the driver that runs them all (``driver.weather_tiled``). The stone worn away, the voxel
counts and the sdf's deepest value are sums and minima over tiles.

Tiles run on any ``concurrent.futures.Executor`` (default: threads); the tile function ``task.run_tile``
is a module-level function of one plain, picklable ``TileTask`` (the triangles near its box, its box, the
settings), so a ProcessPoolExecutor or a Dask ``Client.get_executor()`` runs it as well.
"""
