#!/usr/bin/env python3
"""Write the dense-mesh workload of the handle-cap benchmark (benches/README.md): a closed ellipsoid body with
exactly `--vertices` vertices (a latitude-longitude grid plus two poles, the poles on the y axis, so that the
head and tail regions of SPEC 5 hold many vertices), and a handle file dragging head and tail.

  benches/dense_mesh.py [--vertices 1000002] [--out target/dense]   # writes dense.obj, handles.json

Pure Python, no randomness: same arguments, same bytes.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

# Semi-axes: long along y (head at -y, tail at +y), z up, as a quadruped's body in model space (SPEC 4).
AXES = (0.12, 0.45, 0.15)
HANDLES = {"space": "model", "handles": [
    {"region": "head", "offset": [0.0, -0.05, 0.08]},
    {"region": "tail", "offset": [0.0, 0.03, 0.06]},
]}


def grid_shape(vertices: int) -> tuple[int, int]:
    """(rings, segments) with rings * segments + 2 == vertices and the two as close to 1:2 as possible."""
    inner = vertices - 2
    best = None
    for rings in range(2, math.isqrt(inner) + 1):
        if inner % rings == 0:
            segments = inner // rings
            score = abs(math.log(segments / (2 * rings)))
            if segments >= 3 and (best is None or score < best[0]):
                best = (score, rings, segments)
    if best is None:
        raise SystemExit(f"--vertices {vertices}: vertices - 2 needs a factorisation rings x segments (>= 3)")
    return best[1], best[2]


def write_obj(path: Path, rings: int, segments: int) -> None:
    a, b, c = AXES
    lines = [f"v 0 {-b:.6f} 0"]  # head pole, vertex 1
    for r in range(1, rings + 1):
        theta = math.pi * r / (rings + 1)  # from the head pole (-y) to the tail pole (+y)
        y, s = -b * math.cos(theta), math.sin(theta)
        for k in range(segments):
            phi = 2 * math.pi * k / segments
            lines.append(f"v {a * s * math.cos(phi):.6f} {y:.6f} {c * s * math.sin(phi):.6f}")
    lines.append(f"v 0 {b:.6f} 0")  # tail pole
    tail = rings * segments + 2

    def at(r: int, k: int) -> int:
        return 2 + (r - 1) * segments + k % segments

    for k in range(segments):
        lines.append(f"f 1 {at(1, k)} {at(1, k + 1)}")  # counter-clockwise seen from outside
        lines.append(f"f {tail} {at(rings, k + 1)} {at(rings, k)}")
    for r in range(1, rings):
        for k in range(segments):
            p, q, u, v = at(r, k), at(r, k + 1), at(r + 1, k), at(r + 1, k + 1)
            lines.append(f"f {p} {v} {q}")
            lines.append(f"f {p} {u} {v}")
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vertices", type=int, default=1_000_002, help="exact vertex count (default 1,000,002)")
    p.add_argument("--out", default="target/dense", help="output folder (default target/dense)")
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rings, segments = grid_shape(args.vertices)
    write_obj(out / "dense.obj", rings, segments)
    (out / "handles.json").write_text(json.dumps(HANDLES, indent=1) + "\n")
    print(f"wrote {out}/dense.obj ({args.vertices} vertices, {rings} rings x {segments} segments) and handles.json")


if __name__ == "__main__":
    main()
