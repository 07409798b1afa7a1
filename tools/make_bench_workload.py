#!/usr/bin/env python3
"""Write the fixed benchmark workload of issue 5 (see benches/README.md) under target/bench-workload/.

  make_bench_workload.py [--out target/bench-workload] [--seed 1] [--vertices 5000]

Files:
  model.safetensors   released configuration, portable random weights of --seed (tools/export_weights.py
                      --random --portable --seed 1; the same bits as Rust `portable_model_file(released, 1)`)
  config.json         the released nsdp.config
  source.obj          closed quadruped (make_golden.animal_mesh) with exactly --vertices vertices, in model space
  handles.json        head and tail dragged (offsets), feet pinned (SPEC 5 regions), "space": "model"
  handles_b.json      the same regions with other offsets (re-deformation benchmark)
  handles.npz         per vertex mask [V] and masked target [V,3] of handles.json / handles_b.json, float32,
                      computed as nsdp does for --points vertices (for the PyTorch side)
  workload.json       what was written and how

The mesh: marching cubes at the coarsest grid spacing that stays below --vertices, then the longest edge is
split at its midpoint (one new vertex, the surface stays closed and consistently oriented) until the count is
exact, then it is mapped to model space (SPEC 4). Deterministic: no randomness in the mesh; --seed only picks
the weights. Same arguments, same bytes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

TOOLS = Path(__file__).resolve().parent

import export_weights  # noqa: E402
from make_golden import (  # noqa: E402
    MIN_ORIGIN_DISTANCE, REGION_RANGE, animal_mesh, check_region_margins, normalise_to_model_space,
)
from nsdp_mesh.obj import write_obj  # noqa: E402
from nsdp_ref.config import RELEASED  # noqa: E402

SCRIPT = "tools/make_bench_workload.py"
# Spacings tried, coarse to fine; the first one with fewer vertices than asked for is refined by edge splits.
SPACINGS = [round(0.060 - 0.001 * i, 3) for i in range(40)]
HANDLES = {"space": "model", "handles": [
    {"region": "head", "offset": [0.0, -0.05, 0.08]},
    {"region": "tail", "offset": [0.0, 0.03, 0.06]},
    {"region": "feet"},
]}
HANDLES_B = {"space": "model", "handles": [
    {"region": "head", "offset": [0.04, 0.02, -0.06]},
    {"region": "tail", "offset": [-0.05, 0.0, 0.04]},
    {"region": "feet"},
]}


def split_longest_edges(vertices: np.ndarray, faces: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Split the longest edge (lowest vertex pair on ties) at its midpoint until there are `count` vertices."""
    v = [tuple(p) for p in vertices]
    f = [list(t) for t in faces]
    while len(v) < count:
        fa = np.asarray(f)
        edges = np.sort(np.concatenate([fa[:, [0, 1]], fa[:, [1, 2]], fa[:, [2, 0]]]), axis=1)
        edges = np.unique(edges, axis=0)
        va = np.asarray(v)
        length = np.linalg.norm(va[edges[:, 0]] - va[edges[:, 1]], axis=1)
        a, b = edges[int(np.argmax(length))]  # argmax: first maximum, edges are sorted
        m = len(v)
        v.append(tuple((va[a] + va[b]) / 2.0))
        new_faces = []
        for tri in f:
            for r in range(3):
                u, w, x = tri[r], tri[(r + 1) % 3], tri[(r + 2) % 3]
                if {u, w} == {a, b}:
                    new_faces += [[u, m, x], [m, w, x]]
                    break
            else:
                new_faces.append(tri)
        f = new_faces
    return np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)


def check_closed(faces: np.ndarray) -> None:
    """Every directed edge once and its reverse once: closed and consistently oriented."""
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    pairs = set(map(tuple, directed))
    if len(pairs) != len(directed) or any((b, a) not in pairs for a, b in pairs):
        raise RuntimeError("the workload mesh is not closed and consistently oriented")


def source_mesh(count: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(float32 model-space vertices [count,3], faces, marching-cubes spacing)."""
    previous = None
    for spacing in SPACINGS:
        vertices, faces = animal_mesh(spacing)
        if len(vertices) >= count:
            break
        previous = (vertices, faces, spacing)
    if previous is None or len(vertices) < count:
        raise RuntimeError(f"no spacing in {SPACINGS[0]}..{SPACINGS[-1]} reaches {count} vertices")
    vertices, faces, spacing = previous
    vertices, faces = split_longest_edges(vertices, faces, count)
    check_closed(faces)
    model = normalise_to_model_space(vertices, faces).astype(np.float32)
    if np.linalg.norm(model, axis=1).min() < MIN_ORIGIN_DISTANCE:
        raise RuntimeError("a workload vertex lies near the origin (FPS would skip it)")
    return model, faces, spacing


def vertex_handles(vertices: np.ndarray, handles: dict) -> tuple[np.ndarray, np.ndarray]:
    """SPEC 5 regions on the bounding box of the (model-space) vertices, in float32 as nsdp evaluates them:
    mask [V] and target·mask [V, 3]; a region vertex moves by its entry's offset, feet are pinned."""
    lo, hi = vertices.min(0), vertices.max(0)
    r = np.float32(REGION_RANGE)
    x, y, z = vertices[:, 0], vertices[:, 1], vertices[:, 2]
    regions = {"head": y < lo[1] + r, "tail": y > hi[1] - r, "feet": z < lo[2] + r}
    mask = np.zeros(len(vertices), dtype=bool)
    target = np.zeros_like(vertices)
    for h in handles["handles"]:
        sel = regions[h["region"]]
        if np.any(sel & mask):
            raise RuntimeError(f"region {h['region']} overlaps an earlier handle")
        target[sel] = vertices[sel] + np.asarray(h.get("offset", (0.0, 0.0, 0.0)), dtype=np.float32)
        mask |= sel
    return mask.astype(np.float32), target * mask[:, None].astype(np.float32)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=str(TOOLS.parent / "target" / "bench-workload"), help="output folder")
    p.add_argument("--seed", type=int, default=1, help="seed of the portable random weights (default 1)")
    p.add_argument("--vertices", type=int, default=5000, help="vertices of the source mesh (default 5000)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(RELEASED.to_json() + "\n")
    rc = export_weights.main(["--random", "--portable", "--config", str(out / "config.json"),
                              "--seed", str(args.seed), "-o", str(out / "model.safetensors")])
    if rc != 0:
        return rc

    vertices, faces, spacing = source_mesh(args.vertices)
    box = (vertices.min(0).astype(np.float64), vertices.max(0).astype(np.float64))
    check_region_margins(vertices, box)
    write_obj(out / "source.obj", vertices, faces,
              f"{SCRIPT}: {len(vertices)} vertices, {len(faces)} faces, model space (SPEC 4)", "{:.9g}")
    arrays = {}
    for name, handles in (("handles", HANDLES), ("handles_b", HANDLES_B)):
        (out / f"{name}.json").write_text(json.dumps(handles, indent=1) + "\n")
        mask, target = vertex_handles(vertices, handles)
        arrays[f"{name}.mask"], arrays[f"{name}.target"] = mask, target
    np.savez(out / "handles.npz", **arrays)
    info = {
        "script": SCRIPT, "seed": args.seed, "config": json.loads(RELEASED.to_json()),
        "vertices": len(vertices), "faces": len(faces), "marching_cubes_spacing": spacing,
        "handle_vertices": int(arrays["handles.mask"].sum()),
        "handles": HANDLES, "handles_b": HANDLES_B,
    }
    (out / "workload.json").write_text(json.dumps(info, indent=1) + "\n")
    print(f"wrote {out}: {len(vertices)} vertices, {len(faces)} faces, "
          f"{info['handle_vertices']} handle vertices (spacing {spacing})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
