"""The material volume: which mineral sits where (procedural sources, the image stack), in world space."""
