#!/usr/bin/env python3
"""Render OBJ meshes side by side (flat-shaded side and top views) into one PNG, to look at what nsdp ships.

  python3 tools/render.py --out fox.png examples/fox_pose.obj fox_lift.obj:refined fox_raw.obj:network

Each argument is PATH or PATH:LABEL; every mesh is drawn at the same scale (the union of their bounding boxes),
z up, so poses compare directly. Needs Pillow (a dependency of scikit-image, tools/requirements.txt).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from nsdp_mesh.obj import read_obj

LIGHT = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])


def view(verts, faces, a, b, lo, scale, size):
    """Orthographic flat-shaded view onto axes (a, b), painter's order along the third axis."""
    c = 3 - a - b
    tri = verts[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    img = Image.new("RGB", size, "white")
    draw = ImageDraw.Draw(img)
    depth = tri[:, :, c].mean(axis=1) * (1.0 if c == 2 else -1.0)
    for f in np.argsort(depth):
        shade = int(50 + 190 * abs(n[f] @ LIGHT))
        pts = [((p[a] - lo[a]) * scale + 10, size[1] - ((p[b] - lo[b]) * scale + 10)) for p in tri[f]]
        draw.polygon(pts, fill=(shade, shade, int(shade * 0.92)))
    return img


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("meshes", nargs="+", help="PATH or PATH:LABEL")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--width", type=int, default=420, help="pixels per view (default 420)")
    args = p.parse_args(argv)
    items = [(m.split(":", 1) + [Path(m).name])[:2] for m in args.meshes]
    meshes = [read_obj(path) for path, _ in items]
    allv = np.concatenate([v for v, _ in meshes])
    lo, hi = allv.min(axis=0), allv.max(axis=0)
    ext = hi - lo
    scale = (args.width - 20) / float(max(ext[1], ext[0]))
    side = (args.width, int(ext[2] * scale) + 20)
    top = (args.width, int(ext[0] * scale) + 20)
    sheet = Image.new("RGB", (args.width * len(items), 18 + side[1] + top[1]), "white")
    draw = ImageDraw.Draw(sheet)
    for k, ((_, label), (v, f)) in enumerate(zip(items, meshes)):
        draw.text((k * args.width + 8, 2), label, fill="black")
        sheet.paste(view(v, f, 1, 2, lo, scale, side), (k * args.width, 18))
        sheet.paste(view(v, f, 1, 0, lo, scale, top), (k * args.width, 18 + side[1]))
    sheet.save(args.out)
    print(f"wrote {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
