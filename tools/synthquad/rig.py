"""Forward kinematics and linear blend skinning.

A pose is a local rotation vector (axis-angle, radians) per joint plus a root rotation and translation.
Axes are the world's (rest orientations are the identity), which gives the rotation signs a fixed meaning:
  about +x: hanging limbs swing backward (+y), front parts (neck, head) dip, the tail rises;
  about +z: the head turns to the animal's left (+x);
  about +y: the back rolls toward the left (+x).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse

from .skeleton import LEGS, Skeleton


def rotation_matrices(rv: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vectors [..., 3] -> matrices [..., 3, 3]."""
    theta = np.linalg.norm(rv, axis=-1, keepdims=True)
    axis = rv / np.maximum(theta, 1e-12)
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    zero = np.zeros_like(x)
    k = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(rv.shape[:-1] + (3, 3))
    s, c = np.sin(theta)[..., None], np.cos(theta)[..., None]
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye + s * k + (1.0 - c) * (k @ k)


@dataclass
class Pose:
    """Local joint rotations [J,3] and root motion (rotation vector about the root joint, translation)."""
    local: np.ndarray
    root_rot: np.ndarray
    root_trans: np.ndarray

    @staticmethod
    def rest(n_joints: int) -> "Pose":
        return Pose(np.zeros((n_joints, 3)), np.zeros(3), np.zeros(3))


def forward_kinematics(skel: Skeleton, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """Global joint rotations [J,3,3] and positions [J,3]. Parents precede children in `skel`."""
    local = rotation_matrices(pose.local)
    rot = np.empty_like(local)
    pos = np.empty_like(skel.rest)
    for j, p in enumerate(skel.parents):
        if p < 0:
            rot[j] = rotation_matrices(pose.root_rot) @ local[j]
            pos[j] = skel.rest[j] + pose.root_trans
        else:
            rot[j] = rot[p] @ local[j]
            pos[j] = pos[p] + rot[p] @ (skel.rest[j] - skel.rest[p])
    return rot, pos


def skinning_matrix(idx: np.ndarray, w: np.ndarray, n_joints: int) -> sparse.csr_matrix:
    """The LBS weights as a sparse [V, J] matrix."""
    rows = np.repeat(np.arange(len(idx)), idx.shape[1])
    return sparse.csr_matrix((w.ravel().astype(np.float64), (rows, idx.ravel())), shape=(len(idx), n_joints))


def skin(rest_verts: np.ndarray, weights: sparse.csr_matrix, rot: np.ndarray, pos: np.ndarray,
         rest_joints: np.ndarray) -> np.ndarray:
    """LBS: v' = sum_j w_vj (R_j (v - r_j) + x_j), with the affine maps blended per vertex first."""
    offset = pos - np.einsum("jab,jb->ja", rot, rest_joints)          # x_j - R_j r_j
    blended = weights @ np.concatenate([rot.reshape(-1, 9), offset], axis=1)   # [V, 12]
    x, y, z = rest_verts[:, 0:1], rest_verts[:, 1:2], rest_verts[:, 2:3]
    return blended[:, 0:9:3] * x + blended[:, 1:9:3] * y + blended[:, 2:9:3] * z + blended[:, 9:12]


class Rig:
    """Named joint groups of a skeleton, for writing motions."""

    def __init__(self, skel: Skeleton):
        self.skel = skel
        self.n = len(skel.names)
        self.root = skel.index("root")
        self.spine = [skel.index(n) for n in ("root", "spine1", "spine2", "chest")]
        self.neck = skel.chain("neck") + [skel.index("head")]   # neck joints then the head
        self.head = skel.index("head")
        self.jaw = skel.index("jaw0")
        self.snout = skel.chain("snout")[:-1]
        self.tail = skel.chain("tail")[:-1]                      # rotating tail joints (tip excluded)
        self.legs = {leg: skel.chain(leg)[:4] for leg in LEGS}   # top, mid, low, toe
