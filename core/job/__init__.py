"""A job: mesh in, weathered mesh out, dense or in tiles, its memory and time, in a child process.

``run.weather_mesh`` is the entry (``core.weather_mesh``); below it, one job a module: ``units`` (bounds,
voxel size, the settings in voxels), ``costs`` (the memory/time model), ``memory`` (the budget), ``plan``
(dense or tiled, the tiles' cut and halos), ``dense`` and ``tiled/`` (the two ways to run it), ``result``
(``WeatheredMesh``), ``worn_away`` (the refusal of a stone worn away whole); ``process`` runs jobs in a child
process and gives their tiles a cluster's executor.
"""
