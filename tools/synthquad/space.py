"""Model space (SPEC section 4) and handle regions (SPEC section 5)."""
from __future__ import annotations

import numpy as np

PARTIAL_RANGE = 0.1
TARGET_SIGMA = 0.35
REGIONS = ("head", "tail", "feet", "front-left-foot", "front-right-foot", "back-left-foot", "back-right-foot")


def surface_moments(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted surface centroid and covariance, exact over the triangles (SPEC 4)."""
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    total = area.sum()
    s = a + b + c
    mu = (area[:, None] * s).sum(axis=0) / (3.0 * total)
    second = (np.einsum("f,fi,fj->ij", area, a, a) + np.einsum("f,fi,fj->ij", area, b, b)
              + np.einsum("f,fi,fj->ij", area, c, c) + np.einsum("f,fi,fj->ij", area, s, s)) / (12.0 * total)
    return mu, second - np.outer(mu, mu)


def face_areas(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    a = verts[faces[:, 0]]
    e1, e2 = verts[faces[:, 1]] - a, verts[faces[:, 2]] - a
    cx = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]
    cy = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
    cz = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    return 0.5 * np.sqrt(cx * cx + cy * cy + cz * cz)


def surface_centroid(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted centroid: each face's area shared out to its three vertices (same value as SPEC 4)."""
    area = face_areas(verts, faces)
    vertex_area = np.bincount(faces.ravel(), weights=np.repeat(area, 3), minlength=len(verts))
    return vertex_area @ verts / (3.0 * area.sum())


def model_scale(verts: np.ndarray, faces: np.ndarray) -> float:
    """0.35 / sigma_1, sigma_1^2 the largest eigenvalue of the surface covariance."""
    _, cov = surface_moments(verts, faces)
    return TARGET_SIGMA / float(np.sqrt(np.linalg.eigvalsh(cov)[-1]))


def to_model(verts: np.ndarray, faces: np.ndarray, scale: float) -> np.ndarray:
    """Remove this frame's surface centroid and apply the identity's scale (axes are already model axes)."""
    return ((verts - surface_centroid(verts, faces)) * scale).astype(np.float32)


def regions(verts: np.ndarray, r: float = PARTIAL_RANGE) -> dict[str, np.ndarray]:
    """The release's handle regions on model-space vertices: bounding-box slabs of width r (SPEC 5)."""
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    x, y, z = verts[:, 0], verts[:, 1], verts[:, 2]
    feet = z < lo[2] + r
    out = {"head": y < lo[1] + r, "tail": y > hi[1] - r, "feet": feet}
    for name, side, end in (("front-left-foot", x > 0, y < 0), ("front-right-foot", x < 0, y < 0),
                            ("back-left-foot", x > 0, y > 0), ("back-right-foot", x < 0, y > 0)):
        out[name] = feet & side & end
    return out
