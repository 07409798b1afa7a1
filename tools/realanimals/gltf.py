"""A small glTF 2.0 / GLB reader for skinned, animated meshes (numpy only).

What the baker needs and nothing more: the JSON document, its buffers (GLB binary chunk, external .bin files
next to a .gltf, or base64 data URIs), typed accessors (strided buffer views, normalized integers, sparse
accessors), node transforms and the default scene. The format is the Khronos glTF 2.0 specification's.
"""
from __future__ import annotations

import base64
import json
import struct
from pathlib import Path

import numpy as np

COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
GLB_MAGIC, CHUNK_JSON, CHUNK_BIN = 0x46546C67, 0x4E4F534A, 0x004E4942


class Document:
    """A parsed glTF file: `json` (the document) and `buffers` (bytes per buffer)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        data = self.path.read_bytes()
        glb_bin = None
        if data[:4] == b"glTF":
            magic, _version, length = struct.unpack_from("<III", data, 0)
            if magic != GLB_MAGIC or length > len(data):
                raise ValueError(f"{path}: not a GLB file")
            offset = 12
            doc = None
            while offset + 8 <= length:
                size, kind = struct.unpack_from("<II", data, offset)
                chunk = data[offset + 8:offset + 8 + size]
                if kind == CHUNK_JSON:
                    doc = json.loads(chunk)
                elif kind == CHUNK_BIN and glb_bin is None:
                    glb_bin = chunk
                offset += 8 + size
            if doc is None:
                raise ValueError(f"{path}: GLB without a JSON chunk")
        else:
            doc = json.loads(data)
        self.json = doc
        self.buffers = [self._buffer(b, glb_bin) for b in doc.get("buffers", [])]

    def _buffer(self, desc: dict, glb_bin: bytes | None) -> bytes:
        uri = desc.get("uri")
        if uri is None:
            if glb_bin is None:
                raise ValueError(f"{self.path}: a buffer without uri outside a GLB")
            return glb_bin
        if uri.startswith("data:"):
            return base64.b64decode(uri.split(",", 1)[1])
        return (self.path.parent / uri).read_bytes()

    def accessor(self, index: int) -> np.ndarray:
        """Accessor `index` as a float64 (or integer) array [count, width]; normalized ints scaled to [0, 1]
        / [-1, 1] as the specification says."""
        acc = self.json["accessors"][index]
        dtype = np.dtype(COMPONENT[acc["componentType"]])
        width, count = WIDTH[acc["type"]], acc["count"]
        if "bufferView" in acc:
            view = self.json["bufferViews"][acc["bufferView"]]
            buf = self.buffers[view["buffer"]]
            start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
            stride = view.get("byteStride") or dtype.itemsize * width
            raw = np.ndarray((count, width), dtype=dtype, buffer=buf, offset=start,
                             strides=(stride, dtype.itemsize)).copy()
        else:
            raw = np.zeros((count, width), dtype=dtype)
        if "sparse" in acc:
            sp = acc["sparse"]
            idx = self._view_array(sp["indices"], np.dtype(COMPONENT[sp["indices"]["componentType"]]), 1,
                                   sp["count"])[:, 0]
            raw[idx] = self._view_array(sp["values"], dtype, width, sp["count"])
        if acc.get("normalized") and dtype.kind in "iu":
            info = np.iinfo(dtype)
            return np.maximum(raw.astype(np.float64) / info.max, -1.0)
        return raw.astype(np.float64) if dtype.kind == "f" else raw

    def _view_array(self, ref: dict, dtype: np.dtype, width: int, count: int) -> np.ndarray:
        view = self.json["bufferViews"][ref["bufferView"]]
        buf = self.buffers[view["buffer"]]
        start = view.get("byteOffset", 0) + ref.get("byteOffset", 0)
        return np.frombuffer(buf, dtype=dtype, count=count * width, offset=start).reshape(count, width)

    def scene_roots(self) -> list[int]:
        """Root nodes of the default scene (the first scene when none is named; every parentless node when
        the file has no scenes)."""
        scenes = self.json.get("scenes")
        if scenes:
            return list(scenes[self.json.get("scene", 0)].get("nodes", []))
        children = {c for n in self.json.get("nodes", []) for c in n.get("children", [])}
        return [i for i in range(len(self.json.get("nodes", []))) if i not in children]


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] of unit quaternions [..., 4] in glTF's (x, y, z, w) order."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def trs_matrix(t, r, s) -> np.ndarray:
    """The 4x4 matrix T * R * S of a node (glTF's order)."""
    m = np.eye(4)
    m[:3, :3] = quat_to_matrix(np.asarray(r, float)) * np.asarray(s, float)[None, :]
    m[:3, 3] = t
    return m


def node_trs(node: dict):
    """(translation, rotation, scale) of a node; a node given by `matrix` is decomposed (no shear)."""
    if "matrix" in node:
        m = np.asarray(node["matrix"], float).reshape(4, 4).T  # column-major in the file
        scale = np.linalg.norm(m[:3, :3], axis=0)
        rot = m[:3, :3] / scale
        if np.linalg.det(rot) < 0:
            scale[0], rot[:, 0] = -scale[0], -rot[:, 0]
        return m[:3, 3].copy(), matrix_to_quat(rot), scale
    return (np.asarray(node.get("translation", [0, 0, 0]), float),
            np.asarray(node.get("rotation", [0, 0, 0, 1]), float),
            np.asarray(node.get("scale", [1, 1, 1]), float))


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """(x, y, z, w) of a rotation matrix (Shepperd's method)."""
    tr = np.trace(m)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / s]
        q[i] = 0.25 * s
        q[j] = (m[j, i] + m[i, j]) / s
        q[k] = (m[k, i] + m[i, k]) / s
    return np.asarray(q)
