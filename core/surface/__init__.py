"""Surfaces: nearest points on a triangle mesh, UV islands, and a source's surface data on a result."""
