#!/usr/bin/env python3
"""Where a method's normals are off: per handle set, the face-normal error of its outputs against the target
on the handle faces (a vertex of the face is a handle vertex), the faces one ring around them, and the rest.

Reads a `tools/evaluate.py --out` folder (its pairs, handle files and the method's OBJ outputs, which share the
target's connectivity). The error of a face is 1 − n·n′ of its unit normals in the output and the target; each
region's number is the area-weighted mean over the region's faces (target areas), averaged over pairs. Then the
FNC points each region loses (SPEC 7's FNC is the mean over all faces of |n·n′|: a region loses the sum of its
faces' 1 − |n·n′| over the face count, ×100), which add up to 100 − FNC.

  python3 tools/normals_by_region.py --out target/eval-real --split val-real --tag model-92d770c10fff_refine-none
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from nsdp_mesh.obj import read_obj
from nsdp_mesh.sampling import face_areas, face_normals

REGIONS = ("handle", "ring", "rest")


def handle_faces(faces, handle_vertices):
    """The faces with a handle vertex (mask [F])."""
    return np.isin(faces, list(handle_vertices)).any(1)


def region_errors(target, output, faces, handle_vertices):
    """{region: area-weighted mean 1 − n·n′} of one output (regions without faces are left out)."""
    area = face_areas(target, faces)
    error = 1.0 - (face_normals(target, faces) * face_normals(output, faces)).sum(1)
    out = {}
    for name, mask in zip(REGIONS, regions(faces, handle_vertices)):
        if mask.any() and area[mask].sum() > 0:
            out[name] = float(np.average(error[mask], weights=area[mask]))
    return out


def regions(faces, handle_vertices):
    """(handle, ring, rest) face masks."""
    handle = handle_faces(faces, handle_vertices)
    near = np.zeros(faces.max() + 1, bool)
    near[faces[handle].ravel()] = True
    ring = near[faces].any(1) & ~handle
    return handle, ring, ~handle & ~ring


def fnc_lost(target, output, faces, handle_vertices):
    """{region: FNC points it loses}: Σ over its faces of 1 − |n·n′|, over all faces, ×100."""
    lost = 1.0 - np.abs((face_normals(target, faces) * face_normals(output, faces)).sum(1))
    return {name: 100.0 * float(lost[mask].sum()) / len(faces)
            for name, mask in zip(REGIONS, regions(faces, handle_vertices))}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="a tools/evaluate.py --out folder")
    p.add_argument("--split", default="val-real", help="split folder under the pairs (default val-real)")
    p.add_argument("--tag", required=True,
                   help="the outputs' name before _<handles>.obj, e.g. model-<sha12>_refine-none")
    args = p.parse_args(argv)
    pairs = sorted(d for d in Path(args.out).glob(f"pairs-*/{args.split}/*") if (d / "target.obj").exists())
    if not pairs:
        sys.exit(f"no pairs under {args.out}/pairs-*/{args.split}")
    for handles in ("release", "free"):
        per_region = {r: [] for r in REGIONS}
        lost = {r: [] for r in REGIONS}
        shares = []
        for d in pairs:
            output = d / f"{args.tag}_{handles}.obj"
            if not output.exists():
                continue
            target, faces = read_obj(d / "target.obj")
            vertices = set()
            for h in json.loads((d / f"handles_{handles}.json").read_text())["handles"]:
                vertices.update(h["vertices"])
            out = read_obj(output)[0]
            for r, e in region_errors(target, out, faces, vertices).items():
                per_region[r].append(e)
            for r, e in fnc_lost(target, out, faces, vertices).items():
                lost[r].append(e)
            shares.append(handle_faces(faces, vertices).mean())
        if not shares:
            print(f"{handles}: no outputs named {args.tag}_{handles}.obj")
            continue
        cells = ", ".join(f"{r} {np.mean(v):.4f}" for r, v in per_region.items() if v)
        print(f"{handles} ({len(shares)} pairs, handle faces {100 * np.mean(shares):.0f} % of the faces): {cells}")
        points = {r: np.mean(v) for r, v in lost.items()}
        print(f"  FNC points lost: " + ", ".join(f"{r} {v:.2f}" for r, v in points.items())
              + f" (FNC {100 - sum(points.values()):.2f})")


if __name__ == "__main__":
    main()
