"""A job: mesh in, weathered mesh out, dense or in tiles, its memory and time, in a child process."""
