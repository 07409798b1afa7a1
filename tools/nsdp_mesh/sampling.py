"""Area-weighted surface sampling (SPEC section 5's cloud; the training recipe's samples): a sample is a face
and barycentric weights, so the same sample can be evaluated on every pose of one connectivity."""
from __future__ import annotations

import numpy as np


def face_areas(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Triangle areas [F]."""
    tri = verts[faces]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def sample_surface(verts: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator):
    """Area-weighted face choice on `verts`, uniform barycentric weights: (face index [n], bary [n, 3]).
    Draws, in order: the faces, then r1 [n], then r2 [n] (callers' seeds depend on that order)."""
    area = face_areas(verts, faces)
    fidx = rng.choice(len(faces), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    bary = np.stack([1.0 - s, s * (1.0 - r2), s * r2], axis=1)
    return fidx, bary


def on_triangles(verts: np.ndarray, faces: np.ndarray, fidx: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Points with barycentric weights `bary` on triangles `fidx` of a pose."""
    return np.einsum("nk,nkc->nc", bary, verts[faces[fidx]])


def sample_points(verts: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """n area-weighted surface points of `verts` (sample_surface, then on_triangles)."""
    fidx, bary = sample_surface(verts, faces, n, rng)
    return on_triangles(verts, faces, fidx, bary)


def face_normals(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit face normals of a pose (zero for degenerate faces)."""
    tri = verts[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.maximum(length, 1e-12)
