"""Minimal Wavefront OBJ reading and writing (vertices and triangles only)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def write_obj(path: str | Path, verts: np.ndarray, faces: np.ndarray, comment: str = "",
              float_format: str = "{:.6f}") -> None:
    """Write atomically (temporary file, then rename); faces are 0-based in memory, 1-based on disk.
    `float_format` "{:.9g}" round-trips float32 exactly."""
    path = Path(path)
    fmt = f"v {float_format} {float_format} {float_format}"
    lines = [f"# {line}" for line in comment.splitlines()]
    lines += [fmt.format(x, y, z) for x, y, z in np.asarray(verts, dtype=np.float64)]
    lines += [f"f {a} {b} {c}" for a, b, c in np.asarray(faces, dtype=np.int64) + 1]
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)


def read_obj(path: str | Path, dtype=np.float64) -> tuple[np.ndarray, np.ndarray]:
    """(vertices [V, 3] as `dtype`, 0-based triangles [F, 3] int64); `f a/b/c` keeps the position index."""
    verts, faces = [], []
    for line in Path(path).read_text().splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            verts.append([float(x) for x in parts[1:4]])
        elif parts[0] == "f":
            faces.append([int(x.split("/")[0]) - 1 for x in parts[1:4]])
    return np.array(verts, dtype=dtype), np.array(faces, dtype=np.int64)
