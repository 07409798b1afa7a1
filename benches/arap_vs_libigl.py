#!/usr/bin/env python3
"""nsdp's ARAP baseline (`--method arap`) with each energy kind against libigl's ARAP on the same mesh and the
same hard handles (issue 25 item 5, SPEC 8): spokes and spokes-and-rims, each against libigl's spokes and its
spokes-and-rims (its default for 3-D meshes).

  python3 benches/arap_vs_libigl.py [--nsdp target/release/nsdp] [--mesh examples/fox_pose.obj]
                                    [--handles H.json ...] [--iterations 50]

Default handles: examples/{lift_front_left_foot,raise_tail,turn_head}.json.

The region handles (SPEC 5) are resolved by nsdp: a vertex is a handle where the harmonic baseline's output
(handles exact) moved it by exactly one of the file's region offsets (or 0) and the ARAP baseline's did too;
those vertices and targets are written as a vertex handle file, which both programs then use. Both start at
the source with the handles on their targets. Prints, per handle file, the mean squared distance between the
outputs (l2, OBJ units², ×1e-6) and relative to libigl's own displacement. Needs numpy and libigl (pip
`libigl`, tools/requirements.txt).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
from pathlib import Path

import numpy as np


def read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    verts, faces = [], []
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            verts.append([float(t) for t in line.split()[1:4]])
        elif line.startswith("f "):
            faces.append([int(t.split("/")[0]) - 1 for t in line.split()[1:4]])
    return np.array(verts), np.array(faces, dtype=np.int64)


def nsdp_deform(nsdp: str, mesh: Path, handles: Path, out: Path, *extra: str) -> np.ndarray:
    subprocess.run([nsdp, "deform", "--mesh", str(mesh), "--handles", str(handles), "-o", str(out), "--quiet",
                    *extra], check=True)
    return read_obj(out)[0]


def resolved_handles(nsdp: str, mesh: Path, handles: Path, work: Path, source: np.ndarray):
    """The handle vertices and their targets, as nsdp resolved the region file (see the module docs); a vertex
    handle file as it is."""
    entries = json.loads(handles.read_text())["handles"]
    if all("vertices" in h for h in entries):
        idx = np.array([v for h in entries for v in h["vertices"]])
        return idx, np.array([h["target"] for h in entries for _ in h["vertices"]], dtype=np.float64)
    offsets = [np.zeros(3)] + [np.array(h["offset"]) for h in json.loads(handles.read_text())["handles"]
                               if "offset" in h]
    moved = [nsdp_deform(nsdp, mesh, handles, work / f"{m}.obj", "--method", m) - source
             for m in ("harmonic", "arap")]
    hit = np.zeros(len(source), dtype=bool)
    target = source.copy()
    for o in offsets:
        on = np.all([np.abs(d - o).max(axis=1) < 2e-6 for d in moved], axis=0)
        hit |= on
        target[on] = source[on] + o
    idx = np.flatnonzero(hit)
    return idx, target[idx]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--nsdp", default="target/release/nsdp")
    p.add_argument("--mesh", type=Path, default=Path("examples/fox_pose.obj"))
    p.add_argument("--handles", type=Path, nargs="+", default=[Path("examples") / f"{n}.json" for n in ("lift_front_left_foot", "raise_tail", "turn_head")])
    p.add_argument("--iterations", type=int, default=50, help="ARAP iterations of both (nsdp's default 50)")
    args = p.parse_args()
    import igl

    source, faces = read_obj(args.mesh)
    kinds = {"spokes": igl.ARAP_ENERGY_TYPE_SPOKES, "spokes-and-rims": igl.ARAP_ENERGY_TYPE_SPOKES_AND_RIMS}
    print(f"{args.mesh}: {len(source)} vertices, {len(faces)} faces; {args.iterations} iterations; l2 = mean "
          "squared distance between outputs x1e-6 (relative: / libigl's mean squared displacement)")
    gaps = {(ours, theirs): [] for ours in kinds for theirs in kinds}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for handles in args.handles:
            idx, targets = resolved_handles(args.nsdp, args.mesh, handles, work, source)
            doc = {"space": "mesh", "handles": [{"vertices": [int(i)], "target": t.tolist()}
                                                for i, t in zip(idx, targets)]}
            vertex_file = work / "vertex_handles.json"
            vertex_file.write_text(json.dumps(doc))
            ours = {k: nsdp_deform(args.nsdp, args.mesh, vertex_file, work / f"ours_{k}.obj", "--method", "arap",
                                   "--iterations", str(args.iterations), "--energy", k) for k in kinds}
            theirs = {}
            for name, kind in kinds.items():
                data = igl.ARAPData()
                data.max_iter = args.iterations
                data.energy = kind
                igl.arap_precomputation(source, faces, 3, idx.astype(np.int64), data)
                guess = source.copy()
                guess[idx] = targets
                theirs[name] = igl.arap_solve(targets, data, guess)
            print(f"{handles.name}: {len(idx)} handle vertices")
            for o, x in ours.items():
                for t, y in theirs.items():
                    l2 = float(((x - y) ** 2).sum(axis=1).mean())
                    scale = float(((y - source) ** 2).sum(axis=1).mean())
                    gaps[(o, t)].append(l2)
                    print(f"  nsdp {o:16s} vs libigl {t:16s}: l2 {l2 * 1e6:9.3f}  relative {l2 / scale:.4f}")
    print("mean over handle files:")
    for (o, t), v in gaps.items():
        print(f"  nsdp {o:16s} vs libigl {t:16s}: l2 {np.mean(v) * 1e6:9.3f}")


if __name__ == "__main__":
    main()
