"""The file command's front end (options, presets, exit codes), shared by its Blender and trimesh paths."""
