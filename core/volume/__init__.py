"""Volumes: the voxel grid, mesh → voxels, the paper's morphology on voxels, and voxels → mesh."""
