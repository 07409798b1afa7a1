"""Contact sheets for eyeballing the data: one identity in every motion family of a split (side + top views,
flat-shaded, painter's algorithm). Needs Pillow (a dependency of scikit-image)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from .dataset import Dataset, Sequence
from .motion import sample_params

_LIGHT = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])


def _view(verts: np.ndarray, faces: np.ndarray, a: int, b: int, size: int) -> Image.Image:
    """Orthographic view onto axes (a, b), the third axis as depth (nearest drawn last)."""
    c = 3 - a - b
    tri = verts[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    s = (size - 20) / float((hi - lo)[[a, b]].max())
    img = Image.new("RGB", (size, size), "white")
    draw = ImageDraw.Draw(img)
    # Side view looks from -x (depth = -x), top view from +z (depth = z): draw far faces first.
    depth = tri[:, :, c].mean(axis=1) * (1.0 if c == 2 else -1.0)
    for f in np.argsort(depth):
        shade = int(60 + 180 * abs(n[f] @ _LIGHT))
        draw.polygon([((p[a] - lo[a]) * s + 10, size - ((p[b] - lo[b]) * s + 10)) for p in tri[f]],
                     fill=(shade, shade, shade))
    return img


def contact_sheet(ds: Dataset, identity: str, out: str | Path, t: float = 0.6, seed: int = 0,
                  size: int = 220) -> Path:
    """Write a PNG with one row per motion family of `ds`: side view (y, z) and top view (y, x)."""
    ident = ds.identity(identity)
    rows = []
    for k, family in enumerate(ds.motions):
        params = sample_params(family, ident.params, np.random.default_rng([seed, k]), ident.rig.n)
        verts = Sequence(ident, params).world(t)
        rows.append((_view(verts, ident.faces, 1, 2, size), _view(verts, ident.faces, 1, 0, size)))
    sheet = Image.new("RGB", (2 * size, size * len(rows)), "white")
    for k, (side, top) in enumerate(rows):
        sheet.paste(side, (0, k * size))
        sheet.paste(top, (size, k * size))
        ImageDraw.Draw(sheet).text((4, k * size + 4), ds.motions[k], fill=(200, 0, 0))
    out = Path(out)
    sheet.save(out)
    return out
