"""The identity catalogue and the build of one identity (rest mesh, skinning weights), cached as .npz."""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import sparse

from . import skeleton as sk
from .rig import Rig, skinning_matrix
from .skin import mesh_problems, polygonise, primitive_sdf, skin_weights
from .space import model_scale

GENERATOR_VERSION = 2          # bump when a change alters generated identities (invalidates caches)
PER_TYPE = 6                   # identities per body type
HELD_OUT_PER_TYPE = 1          # of which S2 holds out the last one(s)
VERTEX_RANGE = (3000, 8000)
VERTEX_TARGET = 5500


@dataclass(frozen=True)
class IdentitySpec:
    name: str
    body_type: str
    type_index: int
    k: int


def catalogue() -> list[IdentitySpec]:
    """All identities: PER_TYPE of each body type, named like "fox_03"."""
    return [IdentitySpec(f"{bt}_{k:02d}", bt, ti, k)
            for ti, bt in enumerate(sk.BODY_TYPES) for k in range(PER_TYPE)]


def validation_specs() -> list[IdentitySpec]:
    """One extra identity per body type, k = PER_TYPE (e.g. "fox_06"), built by the same generator and seed
    stream as the catalogue. Neither training nor S1 / S2 uses them: they are the new half of split "val"
    (dataset.split_parts). Not part of catalogue(), so nothing that enumerates the catalogue changes."""
    return [IdentitySpec(f"{bt}_{PER_TYPE:02d}", bt, ti, PER_TYPE) for ti, bt in enumerate(sk.BODY_TYPES)]


def is_held_out(spec: IdentitySpec) -> bool:
    return spec.k >= PER_TYPE - HELD_OUT_PER_TYPE


@dataclass
class Identity:
    """A rigged animal in rest pose (world frame, metres)."""
    name: str
    body_type: str
    params: dict
    skel: sk.Skeleton
    verts: np.ndarray      # float64 [V,3] rest pose = canonical pose
    faces: np.ndarray      # int64 [F,3]
    weight_idx: np.ndarray # int64 [V,4]
    weights: np.ndarray    # float32 [V,4]
    scale: float           # 0.35 / sigma_1 of the rest surface

    @property
    def rig(self) -> Rig:
        if not hasattr(self, "_rig"):
            self._rig = Rig(self.skel)
        return self._rig

    @property
    def skinning(self) -> sparse.csr_matrix:
        """Weights as a sparse [V, J] matrix, for rig.skin."""
        if not hasattr(self, "_skinning"):
            self._skinning = skinning_matrix(self.weight_idx, self.weights, len(self.skel.names))
        return self._skinning


def _tips_covered(skel: sk.Skeleton, verts: np.ndarray, h: float) -> list[str]:
    """Capsule ends (tail tip, toes, snout, ears) that the kept component does not reach."""
    leaves = skel.rest[np.setdiff1d(np.arange(len(skel.names)), skel.parents)]
    missing = []
    for prim in skel.primitives:
        if prim.kind != "capsule" or np.linalg.norm(leaves - prim.b, axis=1).min() > 1e-9:
            continue
        if np.linalg.norm(verts - prim.b, axis=1).min() > prim.rb + 2.5 * h:
            missing.append(skel.names[prim.bone])
    return missing


def build_identity(spec: IdentitySpec, seed: int) -> Identity:
    """Sample proportions, polygonise at the voxel size that lands in VERTEX_RANGE, skin and check."""
    rng = np.random.default_rng([seed, spec.type_index, spec.k, GENERATOR_VERSION])
    params = sk.sample_params(spec.body_type, rng)
    skel = sk.build_skeleton(params)
    h = 0.05 * params["L"]
    verts, faces = polygonise(skel, h)
    for _ in range(4):
        # Vertex count of marching cubes scales as 1/h^2; thin parts are widened to survive the voxel size.
        h *= np.sqrt(len(verts) / VERTEX_TARGET)
        skel = sk.build_skeleton(params, min_radius=1.3 * h)
        verts, faces = polygonise(skel, h)
        if VERTEX_RANGE[0] + 300 <= len(verts) <= VERTEX_RANGE[1] - 300:
            break
    for attempt in range(5):
        # A grid corner almost on the surface gives marching cubes a zero-area triangle: shift the grid.
        if attempt:
            verts, faces = polygonise(skel, h, shift=(0.37 * attempt) % 1.0)
        problems = mesh_problems(verts, faces)
        if not VERTEX_RANGE[0] <= len(verts) <= VERTEX_RANGE[1]:
            problems.append(f"{len(verts)} vertices, outside {VERTEX_RANGE}")
        missing = _tips_covered(skel, verts, h)
        if missing:
            problems.append(f"parts lost in polygonisation: {missing}")
        if not problems:
            break
    if problems:
        raise RuntimeError(f"identity {spec.name}: " + "; ".join(problems))
    idx, w = skin_weights(skel, verts, faces, tau=0.3 * params["leg_r"] * params["L"])
    return Identity(spec.name, spec.body_type, params, skel, verts, faces, idx, w, model_scale(verts, faces))


def save_identity(ident: Identity, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")   # concurrent builders never share a temp file
    np.savez(tmp, verts=ident.verts, faces=ident.faces, weight_idx=ident.weight_idx, weights=ident.weights,
             joint_rest=ident.skel.rest, joint_parents=ident.skel.parents,
             meta=np.array(json.dumps({"name": ident.name, "body_type": ident.body_type, "params": ident.params,
                                       "joints": ident.skel.names, "scale": ident.scale,
                                       "generator_version": GENERATOR_VERSION})))
    tmp.replace(path)


def load_identity(path: Path) -> Identity:
    with np.load(path) as z:
        meta = json.loads(str(z["meta"]))
        skel = sk.Skeleton(meta["joints"], z["joint_parents"], z["joint_rest"])
        return Identity(meta["name"], meta["body_type"], meta["params"], skel, z["verts"], z["faces"],
                        z["weight_idx"], z["weights"], float(meta["scale"]))
