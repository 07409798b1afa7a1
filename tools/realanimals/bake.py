"""Skinned glTF animals -> welded meshes posed by their animation clips (numpy only).

`Animal.load(path)` reads every triangle primitive of the default scene, welds vertices by rest position
(glTF seams, duplicated primitives), drops degenerate and repeated faces, and keeps per welded vertex its
skin (joints and weights of the first primitive vertex at that position). `Animal.pose(clip, t)` evaluates
the clip at time t (seconds): channels sampled (LINEAR with slerp for rotations, STEP, CUBICSPLINE), node
world matrices from the default scene's roots, linear blend skinning with the skin's inverse bind matrices
(a skinned mesh ignores its own node's transform, as glTF 2.0 says); unskinned meshes follow their node.
`Animal.rest()` is the same with no clip: the nodes' own transforms, the pose the skin was bound in.

Positions come out in model axes (SPEC 4): glTF's y-up is mapped to z-up, and each animal is turned about
the up axis so that its head points to -y (`facing`, found from the rest pose's head joint).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .gltf import Document, node_trs, trs_matrix

# glTF (x, y, z) with y up and +z forward  ->  model axes: x left, -y forward, z up (SPEC 4)
GLTF_TO_MODEL = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
HEAD_NAMES = ("head",)


def slerp(q0: np.ndarray, q1: np.ndarray, u: float) -> np.ndarray:
    """Spherical interpolation of unit quaternions along the shorter arc."""
    d = float(np.dot(q0, q1))
    if d < 0.0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + u * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(d)
    return (np.sin((1 - u) * theta) * q0 + np.sin(u * theta) * q1) / np.sin(theta)


@dataclass
class Channel:
    node: int
    path: str            # translation | rotation | scale
    times: np.ndarray    # [K]
    values: np.ndarray   # [K, width] (CUBICSPLINE: [K, 3, width] in-tangent, value, out-tangent)
    interpolation: str

    def at(self, t: float) -> np.ndarray:
        times, vals = self.times, self.values
        cubic = self.interpolation == "CUBICSPLINE"
        value = (lambda k: vals[k, 1]) if cubic else (lambda k: vals[k])
        if t <= times[0]:
            return value(0)
        if t >= times[-1]:
            return value(len(times) - 1)
        k = int(np.searchsorted(times, t, side="right")) - 1
        dt = times[k + 1] - times[k]
        u = (t - times[k]) / dt if dt > 0 else 0.0
        if self.interpolation == "STEP":
            return vals[k]
        if cubic:
            u2, u3 = u * u, u * u * u
            p0, m0 = vals[k, 1], vals[k, 2] * dt
            p1, m1 = vals[k + 1, 1], vals[k + 1, 0] * dt
            out = (2 * u3 - 3 * u2 + 1) * p0 + (u3 - 2 * u2 + u) * m0 + (-2 * u3 + 3 * u2) * p1 + (u3 - u2) * m1
            return out / np.linalg.norm(out) if self.path == "rotation" else out
        if self.path == "rotation":
            return slerp(vals[k], vals[k + 1], u)
        return (1 - u) * vals[k] + u * vals[k + 1]


@dataclass
class Clip:
    name: str
    duration: float
    channels: list


@dataclass
class Part:
    """One mesh node's triangles: positions, skin (joints [V,4] into skin_joints, weights [V,4]) or none."""
    node: int
    positions: np.ndarray
    joints: np.ndarray | None
    weights: np.ndarray | None
    skin_joints: list | None
    inverse_bind: np.ndarray | None


@dataclass
class Animal:
    name: str
    path: Path
    faces: np.ndarray            # [F, 3] into the welded vertices
    clips: list
    facing: np.ndarray = field(repr=False)     # 3x3: model axes of this animal (head to -y)
    _doc: Document = field(repr=False, default=None)
    _parts: list = field(repr=False, default=None)
    _weld: list = field(repr=False, default=None)   # per part: (indices into the part, welded index)
    _n: int = 0
    _parents: dict = field(repr=False, default=None)
    _rest: np.ndarray = field(repr=False, default=None)   # rest(), skinned once at load

    @classmethod
    def load(cls, path: str | Path, name: str | None = None) -> "Animal":
        doc = Document(path)
        parts, tris = _read_parts(doc)
        parents = _parents(doc)
        clips = _read_clips(doc)
        animal = cls(name or Path(path).stem, Path(path), np.zeros((0, 3), np.int64), clips, np.eye(3), doc,
                     parts, None, 0, parents)
        rest_parts = animal._pose_parts(None, 0.0)
        animal._weld, animal.faces, animal._n = _weld(rest_parts, tris)
        unturned = animal._assemble(rest_parts)  # facing is still the identity here
        animal.facing = _facing(animal, doc, unturned)
        animal._rest = unturned @ animal.facing.T
        return animal

    @property
    def n_vertices(self) -> int:
        return self._n

    def rest(self) -> np.ndarray:
        """The bind (rest) pose in model axes, float64 [V, 3]."""
        return self._rest.copy()

    def pose(self, clip: int, t: float) -> np.ndarray:
        """Clip `clip` at `t` seconds in model axes, float64 [V, 3] (same vertex order as rest())."""
        return self._assemble(self._pose_parts(self.clips[clip], t))

    def _assemble(self, posed: list) -> np.ndarray:
        out = np.zeros((self._n, 3))
        for verts, (src, dst) in zip(posed, self._weld):
            out[dst] = verts[src]
        return out @ (GLTF_TO_MODEL.T @ self.facing.T)

    def _pose_parts(self, clip: Clip | None, t: float) -> list:
        world = _world_matrices(self._doc, self._parents, clip, t)
        out = []
        for part in self._parts:
            homog = np.concatenate([part.positions, np.ones((len(part.positions), 1))], axis=1)
            if part.joints is None:
                out.append((homog @ world[part.node].T)[:, :3])
                continue
            mats = np.stack([world[j] for j in part.skin_joints]) @ part.inverse_bind  # [J, 4, 4]
            blend = np.einsum("vk,vkij->vij", part.weights, mats[part.joints])
            out.append(np.einsum("vij,vj->vi", blend, homog)[:, :3])
        return out


def _read_parts(doc: Document):
    j = doc.json
    roots = doc.scene_roots()
    in_scene, stack = set(), list(roots)
    while stack:
        n = stack.pop()
        in_scene.add(n)
        stack.extend(j["nodes"][n].get("children", []))
    parts, tris = [], []
    for index in sorted(in_scene):
        node = j["nodes"][index]
        if "mesh" not in node:
            continue
        skin = j["skins"][node["skin"]] if "skin" in node else None
        for prim in j["meshes"][node["mesh"]]["primitives"]:
            if prim.get("mode", 4) != 4:
                continue
            pos = doc.accessor(prim["attributes"]["POSITION"])
            idx = (doc.accessor(prim["indices"])[:, 0].astype(np.int64) if "indices" in prim
                   else np.arange(len(pos)))
            joints = weights = ibm = None
            if skin is not None and "JOINTS_0" in prim["attributes"]:
                joints = doc.accessor(prim["attributes"]["JOINTS_0"]).astype(np.int64)
                weights = doc.accessor(prim["attributes"]["WEIGHTS_0"])
                weights = weights / np.maximum(weights.sum(axis=1, keepdims=True), 1e-12)
                n_j = len(skin["joints"])
                ibm = (doc.accessor(skin["inverseBindMatrices"]).reshape(n_j, 4, 4).transpose(0, 2, 1)
                       if "inverseBindMatrices" in skin else np.tile(np.eye(4), (n_j, 1, 1)))
            parts.append(Part(index, pos, joints, weights, list(skin["joints"]) if joints is not None else None, ibm))
            tris.append(idx.reshape(-1, 3))
    if not parts:
        raise ValueError(f"{doc.path}: no triangle primitive in the default scene")
    return parts, tris


def _parents(doc: Document) -> dict:
    return {c: i for i, n in enumerate(doc.json.get("nodes", [])) for c in n.get("children", [])}


def _read_clips(doc: Document) -> list:
    clips = []
    for a, anim in enumerate(doc.json.get("animations", [])):
        channels, end = [], 0.0
        for ch in anim["channels"]:
            target = ch["target"]
            if target.get("path") not in ("translation", "rotation", "scale") or "node" not in target:
                continue
            sampler = anim["samplers"][ch["sampler"]]
            times = doc.accessor(sampler["input"])[:, 0]
            values = doc.accessor(sampler["output"])
            interp = sampler.get("interpolation", "LINEAR")
            if interp == "CUBICSPLINE":
                values = values.reshape(len(times), 3, -1)
            channels.append(Channel(target["node"], target["path"], times, values, interp))
            end = max(end, float(times[-1]))
        if channels:
            clips.append(Clip(anim.get("name", f"clip{a}"), end, channels))
    return clips


def _world_matrices(doc: Document, parents: dict, clip: Clip | None, t: float) -> list:
    nodes = doc.json["nodes"]
    trs = [list(node_trs(n)) for n in nodes]
    if clip is not None:
        slot = {"translation": 0, "rotation": 1, "scale": 2}
        for ch in clip.channels:
            trs[ch.node][slot[ch.path]] = ch.at(t)
    local = [trs_matrix(*node) for node in trs]
    world = [None] * len(nodes)

    def resolve(i):
        if world[i] is None:
            p = parents.get(i)
            world[i] = local[i] if p is None else resolve(p) @ local[i]
        return world[i]
    for i in range(len(nodes)):
        resolve(i)
    return world


def _weld(posed: list, tris: list):
    """Weld by rest position (1e-6 of the extent): per part (its used vertex indices, their welded index),
    the welded faces without degenerate or repeated triangles, and the welded count."""
    allpos = np.concatenate(posed)
    extent = float(np.ptp(allpos, axis=0).max()) or 1.0
    keys = np.round(allpos / (1e-6 * extent)).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    # welded vertices numbered in order of first appearance, so the order follows the file
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    welded = rank[inverse]
    weld, faces, offset = [], [], 0
    for verts, tri in zip(posed, tris):
        ids = welded[offset:offset + len(verts)]
        used = np.unique(tri)
        weld.append((used, ids[used]))
        faces.append(ids[tri])
        offset += len(verts)
    faces = np.concatenate(faces)
    ok = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    faces = faces[ok]
    _, keep = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
    faces = faces[np.sort(keep)]
    # only vertices some face uses
    used = np.unique(faces)
    remap = -np.ones(len(order), np.int64)
    remap[used] = np.arange(len(used))
    weld = [(src[remap[dst] >= 0], remap[dst[remap[dst] >= 0]]) for src, dst in weld]
    return weld, remap[faces], len(used)


def _facing(animal: Animal, doc: Document, rest: np.ndarray) -> np.ndarray:
    """The turn about z (model up) that puts the head at -y: the rest pose's joint whose name contains
    'head' (else the end of the longest horizontal extent that is higher) decides. `rest`: the rest pose in
    model axes, not yet turned."""
    centre = rest.mean(axis=0)
    world = _world_matrices(doc, animal._parents, None, 0.0)
    heads = [i for i, n in enumerate(doc.json["nodes"]) if any(h in n.get("name", "").lower() for h in HEAD_NAMES)]
    if heads:
        head = GLTF_TO_MODEL @ world[heads[0]][:3, 3]
        direction = head[:2] - centre[:2]
    else:
        ext = np.ptp(rest, axis=0)
        axis = int(np.argmax(ext[:2]))
        hi = rest[:, axis] > centre[axis]
        up_hi, up_lo = rest[hi, 2].mean(), rest[~hi, 2].mean()
        direction = np.zeros(2)
        direction[axis] = 1.0 if up_hi > up_lo else -1.0
    # snap to the nearest of the four axis directions: artists model along an axis
    angle = np.arctan2(direction[1], direction[0])
    quarter = int(np.round(angle / (np.pi / 2))) % 4           # 0: +x, 1: +y, 2: -x, 3: -y
    turn = {0: -np.pi / 2, 1: np.pi, 2: np.pi / 2, 3: 0.0}[quarter]  # rotate that direction onto -y
    c, s = np.cos(turn), np.sin(turn)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
