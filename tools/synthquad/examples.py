"""The repository's examples/: an S2 fox in a non-rest pose (metres, not normalised) and three handle files
(SPEC section 5), each moving one region and pinning the others."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from . import motion as mo
from .dataset import Dataset, Sequence
from nsdp_mesh.obj import write_obj
from .rig import forward_kinematics, skin
from .space import REGIONS, model_scale, regions, surface_centroid

EXAMPLE_IDENTITY = "fox_05"            # held out of training (S2)
HANDLE_KEYS = {"vertices", "region", "sphere", "offset", "target"}


def validate_handles(doc: dict, n_verts: int) -> None:
    """Raise ValueError unless `doc` is a handle file as SPEC 5 defines it (known keys only)."""
    def finite(v, n, what):
        if not (isinstance(v, list) and len(v) == n and all(isinstance(x, (int, float)) and math.isfinite(x)
                                                             for x in v)):
            raise ValueError(f"{what}: expected {n} finite numbers, got {v!r}")
    if set(doc) - {"space", "handles"}:
        raise ValueError(f"unknown top-level keys {sorted(set(doc) - {'space', 'handles'})}")
    if doc.get("space", "mesh") not in ("mesh", "model"):
        raise ValueError(f"space must be mesh or model, got {doc['space']!r}")
    for k, h in enumerate(doc["handles"]):
        if set(h) - HANDLE_KEYS:
            raise ValueError(f"handle {k}: unknown keys {sorted(set(h) - HANDLE_KEYS)}")
        selectors = [key for key in ("vertices", "region", "sphere") if key in h]
        if len(selectors) != 1:
            raise ValueError(f"handle {k}: needs exactly one of vertices / region / sphere")
        if "offset" in h and "target" in h:
            raise ValueError(f"handle {k}: both offset and target")
        if "vertices" in h:
            v = h["vertices"]
            if not v or not all(isinstance(i, int) and 0 <= i < n_verts for i in v):
                raise ValueError(f"handle {k}: vertex index out of range or empty list")
        if "region" in h and h["region"] not in REGIONS:
            raise ValueError(f"handle {k}: unknown region {h['region']!r}")
        if "sphere" in h:
            finite(h["sphere"].get("center"), 3, f"handle {k} sphere center")
            finite([h["sphere"].get("radius")], 1, f"handle {k} sphere radius")
        if "offset" in h:
            finite(h["offset"], 3, f"handle {k} offset")
        if "target" in h:
            finite(h["target"], 3, f"handle {k} target")
            if len(h.get("vertices", [])) != 1:
                raise ValueError(f"handle {k}: target needs exactly one vertex")


def _program_regions(verts: np.ndarray, faces: np.ndarray, r: float = 0.1) -> dict[str, np.ndarray]:
    """Regions as `nsdp deform` computes them: on the source normalised with its own moments (SPEC 4/5)."""
    return regions((verts - surface_centroid(verts, faces)) * model_scale(verts, faces), r)


def _pick_pose(ds: Dataset, rng: np.random.Generator) -> tuple[Sequence, float, dict]:
    """First walk frame where head, tail and the four feet are separate, non-empty regions (with a margin,
    so that the Rust and Python region tests cannot disagree on a boundary vertex)."""
    parts = ["head", "tail", "front-left-foot", "front-right-foot", "back-left-foot", "back-right-foot"]
    ident = ds.identity(EXAMPLE_IDENTITY)
    for _ in range(200):
        seq = ds.sample_sequence(rng, identity=EXAMPLE_IDENTITY, motion="walk")
        t = float(rng.uniform(0.1, 0.9))
        verts = seq.world(t)
        tight, loose = _program_regions(verts, ident.faces, 0.09), _program_regions(verts, ident.faces, 0.11)
        if min(tight[p].sum() for p in parts) < 8:
            continue
        if any((loose[a] & loose[b]).any() for i, a in enumerate(parts) for b in parts[i + 1:]):
            continue
        return seq, t, _program_regions(verts, ident.faces)
    raise RuntimeError("no walk frame with separable regions found")


def _dump(doc: dict) -> str:
    """JSON with one handle per line (readable diffs, small files)."""
    rows = ",\n    ".join(json.dumps(h) for h in doc["handles"])
    return f'{{ "space": {json.dumps(doc["space"])},\n  "handles": [\n    {rows} ] }}\n'


def make_examples(root: str | Path, out: str | Path, seed: int = 0) -> list[Path]:
    """Write fox_pose.obj and the three handle files into `out`; returns the written paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ds = Dataset("s2", root=root, seed=0, lazy=True)
    seq, t, reg = _pick_pose(ds, np.random.default_rng(seed))
    ident = seq.identity
    ground = np.array([0.0, 0.0, -seq.world(t)[:, 2].min()])    # stand on z = 0
    verts = seq.world(t) + ground
    write_obj(out / "fox_pose.obj", verts, ident.faces,
              comment=f"synthquad {ident.name} ({ident.body_type}, S2), motion walk at t={t:.3f}, metres, z up,"
                      f" head toward -y\nmade by: python -m synthquad examples --out examples --seed {seed}")
    L, leg = ident.params["L"], ident.params["leg_f"] * ident.params["L"]
    pinned = lambda *names: [{"region": n} for n in names]  # noqa: E731
    files = {}
    lift = [0.0, round(-0.25 * L, 4), round(0.45 * leg, 4)]
    files["lift_front_left_foot.json"] = {"space": "mesh", "handles": [
        {"region": "front-left-foot", "offset": lift},
        *pinned("front-right-foot", "back-left-foot", "back-right-foot", "head", "tail")]}
    files["raise_tail.json"] = {"space": "mesh", "handles": [
        {"region": "tail", "offset": [0.0, round(-0.1 * L, 4), round(0.6 * L, 4)]},
        *pinned("front-left-foot", "front-right-foot", "back-left-foot", "back-right-foot", "head")]}
    # Head turn from the rig: the same frame with the neck and head yawed to the animal's left.
    pose = mo.pose_at(ident.rig, seq.params, t)
    pose.local[ident.rig.neck] += mo.Z * (np.radians(40.0) / len(ident.rig.neck))
    rot, pos = forward_kinematics(ident.skel, pose)
    turned = skin(ident.verts, ident.skinning, rot, pos, ident.skel.rest) + ground
    # The whole head (skull, snout, jaw, ears: vertices skinned mostly to them), not only the snout-tip slab.
    head_bones = [j for j, n in enumerate(ident.skel.names) if n == "head" or n.startswith(("snout", "jaw", "ear"))]
    head = np.flatnonzero(np.asarray(ident.skinning[:, head_bones].sum(axis=1)).ravel() >= 0.5)
    others = reg["tail"] | reg["feet"]
    if (others[head]).any():
        raise RuntimeError("head handle overlaps a pinned region")
    files["turn_head.json"] = {"space": "mesh", "handles": [
        *[{"vertices": [int(i)], "target": [round(float(c), 6) for c in turned[i]]} for i in head],
        *pinned("front-left-foot", "front-right-foot", "back-left-foot", "back-right-foot", "tail")]}
    written = [out / "fox_pose.obj"]
    for name, doc in files.items():
        validate_handles(doc, len(verts))
        path = out / name
        path.write_text(_dump(doc))
        written.append(path)
    return written
