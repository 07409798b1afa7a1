"""Skin mesh of an identity: implicit smooth union of the skeleton's primitives, polygonised with marching
cubes, cleaned to one watertight, consistently oriented 2-manifold, plus smooth skinning weights."""
from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components
from skimage.measure import marching_cubes

from .skeleton import Primitive, Skeleton

INFLUENCES = 4  # skinning weights kept per vertex


def primitive_sdf(prim: Primitive, pts: np.ndarray) -> np.ndarray:
    """Approximate signed distance of `pts` [N,3] to one primitive (negative inside)."""
    if prim.kind == "capsule":
        ab = prim.b - prim.a
        t = np.clip((pts - prim.a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        closest = prim.a + t[:, None] * ab
        return np.linalg.norm(pts - closest, axis=1) - (prim.ra + t * (prim.rb - prim.ra))
    # Ellipsoid: the usual first-order distance estimate k0 (k0 - 1) / k1.
    q = pts - prim.a
    k0 = np.linalg.norm(q / prim.r, axis=1)
    k1 = np.maximum(np.linalg.norm(q / prim.r ** 2, axis=1), 1e-12)
    return k0 * (k0 - 1.0) / k1


def smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum (smooth union of two fields) with blend radius k."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1.0 - h) + a * h - k * h * (1.0 - h)


def skin_field(skel: Skeleton, pts: np.ndarray) -> np.ndarray:
    """The implicit skin: primitives folded in order with their own blend radii."""
    field = primitive_sdf(skel.primitives[0], pts)
    for prim in skel.primitives[1:]:
        field = smooth_min(field, primitive_sdf(prim, pts), prim.blend)
    return field


def polygonise(skel: Skeleton, h: float, shift: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Marching cubes of the skin field at voxel size h (grid moved by shift * h along every axis);
    returns the largest component, outward oriented."""
    lo = np.min([np.minimum(p.a, p.b if p.b is not None else p.a) for p in skel.primitives], axis=0)
    hi = np.max([np.maximum(p.a, p.b if p.b is not None else p.a) for p in skel.primitives], axis=0)
    reach = max(max(p.ra, p.rb) if p.kind == "capsule" else float(p.r.max()) for p in skel.primitives)
    lo, hi = lo - reach - (3 + shift) * h, hi + reach + 3 * h
    axes = [lo[i] + h * np.arange(int(np.ceil((hi[i] - lo[i]) / h)) + 1) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    field = skin_field(skel, grid.reshape(-1, 3)).reshape(grid.shape[:3])
    # A grid value of exactly 0 makes marching cubes emit coincident vertices (zero-area triangles).
    field[np.abs(field) < 1e-9] = 1e-9
    verts, faces, _, _ = marching_cubes(field, level=0.0, spacing=(h, h, h), method="lewiner")
    verts = verts.astype(np.float64) + lo
    verts, faces = largest_component(verts, faces.astype(np.int64))
    if signed_volume(verts, faces) < 0:
        faces = faces[:, ::-1].copy()
    return verts, faces


def largest_component(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Keep the connected component (through shared vertices) with the most vertices."""
    n = len(verts)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    adj = sparse.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, labels = connected_components(adj, directed=False)
    used = np.zeros(n, bool)
    used[faces.ravel()] = True
    counts = np.bincount(labels[used], minlength=labels.max() + 1)
    keep = labels == np.argmax(counts)
    remap = -np.ones(n, np.int64)
    remap[keep] = np.arange(keep.sum())
    faces = remap[faces]
    faces = faces[(faces >= 0).all(axis=1)]
    return verts[keep], faces


def signed_volume(verts: np.ndarray, faces: np.ndarray) -> float:
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def mesh_problems(verts: np.ndarray, faces: np.ndarray) -> list[str]:
    """Why the mesh is not a single watertight, consistently oriented, outward 2-manifold (empty if it is)."""
    problems = []
    n = len(verts)
    if faces.min() < 0 or faces.max() >= n:
        return ["face index out of range"]
    if np.any((faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 2] == faces[:, 0])):
        problems.append("face with a repeated vertex")
    area2 = np.linalg.norm(np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]]), axis=1)
    if np.any(area2 <= 1e-14):
        problems.append(f"{int((area2 <= 1e-14).sum())} zero-area faces")
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    d_keys = directed[:, 0] * n + directed[:, 1]
    if len(np.unique(d_keys)) != len(d_keys):
        problems.append("a directed edge is used twice (inconsistent orientation or non-manifold edge)")
    und = np.sort(directed, axis=1)
    _, counts = np.unique(und[:, 0] * n + und[:, 1], return_counts=True)
    if np.any(counts != 2):
        problems.append(f"{int((counts != 2).sum())} edges not shared by exactly two faces")
    # Vertex manifoldness: the faces around each vertex form a single fan. Nodes are directed edges (v, u);
    # each face (a, b, c) links (a,b)-(a,c), (b,c)-(b,a), (c,a)-(c,b); one link component per vertex.
    rev = np.concatenate([faces[:, [0, 2]], faces[:, [1, 0]], faces[:, [2, 1]]])
    keys, inv = np.unique(np.concatenate([d_keys, rev[:, 0] * n + rev[:, 1]]), return_inverse=True)
    m = len(d_keys)
    link = sparse.coo_matrix((np.ones(m), (inv[:m], inv[m:])), shape=(len(keys), len(keys)))
    n_links, _ = connected_components(link, directed=False)
    used = len(np.unique(faces))
    if n_links != used:
        problems.append(f"{n_links - used} non-manifold vertices")
    if used != n:
        problems.append(f"{n - used} unreferenced vertices")
    adj = sparse.coo_matrix((np.ones(m), (directed[:, 0], directed[:, 1])), shape=(n, n))
    if connected_components(adj, directed=False)[0] != 1:
        problems.append("more than one connected component")
    if signed_volume(verts, faces) <= 0:
        problems.append("faces oriented inward")
    return problems


def vertex_adjacency(faces: np.ndarray, n: int) -> sparse.csr_matrix:
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    adj = sparse.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    adj = ((adj + adj.T) > 0).astype(np.float64)
    return adj


def skin_weights(skel: Skeleton, verts: np.ndarray, faces: np.ndarray, tau: float,
                 smooth_iters: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Smooth LBS weights: a soft assignment of each vertex to the bones whose primitives it lies on
    (softmin of primitive distances with temperature tau), diffused over the mesh, then cut to the
    strongest INFLUENCES bones. Returns (joint indices int64 [V,K], weights float32 [V,K], rows sum to 1)."""
    n_joints = len(skel.names)
    dist = np.full((len(verts), n_joints), np.inf)
    for prim in skel.primitives:
        dist[:, prim.bone] = np.minimum(dist[:, prim.bone], primitive_sdf(prim, verts))
    rel = np.maximum(dist - dist.min(axis=1, keepdims=True), 0.0)
    w = np.exp(-rel / tau)
    w /= w.sum(axis=1, keepdims=True)
    adj = vertex_adjacency(faces, len(verts))
    deg = np.asarray(adj.sum(axis=1)).ravel()
    for _ in range(smooth_iters):
        w = 0.5 * w + 0.5 * (adj @ w) / deg[:, None]
    idx = np.argsort(-w, axis=1)[:, :INFLUENCES]
    top = np.take_along_axis(w, idx, axis=1)
    top /= top.sum(axis=1, keepdims=True)
    return idx.astype(np.int64), top.astype(np.float32)
