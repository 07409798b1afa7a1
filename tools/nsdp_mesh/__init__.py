"""Meshes on the Python side, numpy only: the one OBJ reader/writer (`obj`) and the one area-weighted surface
sampler (`sampling`) that training, synthquad, the golden files and the benchmarks share."""

from .obj import read_obj, write_obj
from .sampling import face_areas, face_normals, on_triangles, sample_points, sample_surface

__all__ = ["read_obj", "write_obj", "face_areas", "face_normals", "on_triangles", "sample_points",
           "sample_surface"]
