#!/usr/bin/env python3
"""Write the golden files of tests/golden/ that the Rust tests compare against (see tests/golden/README.md).

  make_golden.py [--out tests/golden] [--seed 5] [--only small,released]

Inputs are realistic: a closed quadruped surface (smooth union of ellipsoids, marching cubes) normalised to
model space (SPEC section 4), point clouds sampled on it, handles on the regions of SPEC section 5. Every
intermediate tensor of both TD-Nets is recorded by the reference (nsdp_ref, `trace`). Same seed, same tensors.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
from skimage import measure

from export_weights import random_state  # noqa: E402
from nsdp_mesh.sampling import sample_points  # noqa: E402
from nsdp_ref.config import RELEASED, SMALL, Config  # noqa: E402
from nsdp_ref.geometry import farthest_point_sampling, knn  # noqa: E402
from nsdp_ref.model import NSDP  # noqa: E402
from nsdp_ref.modelfile import save_model, write_safetensors  # noqa: E402

SCRIPT = "tools/make_golden.py"
REGION_RANGE = 0.1  # SPEC section 5: partial range r
MIN_ORIGIN_DISTANCE = 0.04

# (centre, radii) of the ellipsoids whose smooth union is the quadruped; head toward -y, z up (SPEC section 4).
ANIMAL_PARTS = [
    ((0.0, 0.0, 0.0), (0.36, 0.80, 0.34)),     # body
    ((0.0, -0.72, 0.24), (0.20, 0.26, 0.22)),  # neck
    ((0.0, -1.00, 0.42), (0.22, 0.30, 0.20)),  # head
    ((0.0, -1.26, 0.36), (0.12, 0.12, 0.10)),  # snout
    ((0.22, -0.50, -0.50), (0.11, 0.11, 0.42)),  # front-left leg
    ((-0.22, -0.50, -0.50), (0.11, 0.11, 0.42)),  # front-right leg
    ((0.22, 0.52, -0.50), (0.12, 0.12, 0.42)),   # back-left leg
    ((-0.22, 0.52, -0.50), (0.12, 0.12, 0.42)),  # back-right leg
    ((0.0, 1.02, 0.22), (0.09, 0.38, 0.09)),     # tail
]


# ---------------------------------------------------------------- surface


def animal_mesh(spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """A closed, outward-oriented triangle mesh of the quadruped (float64 vertices, int64 faces)."""
    lo, hi = np.array([-0.6, -1.6, -1.1]), np.array([0.6, 1.6, 0.8])
    axes = [np.arange(lo[i], hi[i] + spacing, spacing) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    field = None
    for centre, radii in ANIMAL_PARTS:
        d = (np.linalg.norm((grid - centre) / radii, axis=-1) - 1.0) * min(radii)
        field = d if field is None else _smooth_min(field, d, 0.08)
    vertices, faces, _, _ = measure.marching_cubes(field, level=0.0, spacing=(spacing,) * 3)
    vertices = vertices + lo
    faces = faces.astype(np.int64)
    if _signed_volume(vertices, faces) < 0:
        faces = faces[:, ::-1].copy()
    _check_closed(faces)
    return vertices, faces


def _smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1 - h) + a * h - k * h * (1 - h)


def _signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    return float(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6.0)


def _check_closed(faces: np.ndarray) -> None:
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    if not np.all(counts == 2):
        raise RuntimeError("animal mesh is not closed (an edge is not shared by exactly two faces)")


def normalise_to_model_space(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """SPEC section 4: centre on the area-weighted surface centroid, scale the largest std to 0.35."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    total = area.sum()
    mu = (area[:, None] * (a + b + c) / 3.0).sum(0) / total
    s = a + b + c
    second = sum(np.einsum("f,fi,fj->ij", area, p, p) for p in (a, b, c, s)) / 12.0 / total
    sigma1 = np.sqrt(np.linalg.eigvalsh(second - np.outer(mu, mu))[-1])
    return (vertices - mu) * (0.35 / sigma1)


# ---------------------------------------------------------------- handles


def region_mask(points: np.ndarray, box_lo: np.ndarray, box_hi: np.ndarray, region: str) -> np.ndarray:
    """SPEC section 5 regions on the bounding box of the normalised source."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    if region == "head":
        return y < box_lo[1] + REGION_RANGE
    if region == "tail":
        return y > box_hi[1] - REGION_RANGE
    feet = z < box_lo[2] + REGION_RANGE
    if region == "feet":
        return feet
    end, side, _ = region.split("-")  # e.g. front-left-foot
    lateral = x > 0 if side == "left" else x < 0
    longitudinal = y < 0 if end == "front" else y > 0
    return feet & lateral & longitudinal


def apply_handles(points: np.ndarray, box: tuple[np.ndarray, np.ndarray], handles: list[dict]):
    """(mask [N] float32, masked target [N, 3] float32) for region handles with an offset or pinned."""
    mask = np.zeros(len(points), dtype=bool)
    target = np.zeros_like(points)
    for h in handles:
        sel = region_mask(points, *box, h["region"])
        if np.any(sel & mask):
            raise RuntimeError(f"region {h['region']} overlaps an earlier handle")
        target[sel] = points[sel] + np.asarray(h.get("offset", (0.0, 0.0, 0.0)))
        mask |= sel
    if not mask.any():
        raise RuntimeError("no point selected by the handles")
    return mask.astype(np.float32), (target * mask[:, None]).astype(np.float32)


def check_region_margins(vertices: np.ndarray, box: tuple[np.ndarray, np.ndarray], margin: float = 1e-5) -> None:
    """No vertex may sit so close to a region threshold that float32 rounding could flip its membership."""
    lo, hi = box
    for axis, threshold in ((1, lo[1] + REGION_RANGE), (1, hi[1] - REGION_RANGE), (2, lo[2] + REGION_RANGE)):
        if np.abs(vertices[:, axis] - threshold).min() < margin:
            raise RuntimeError(f"a vertex lies within {margin} of a region threshold on axis {axis}")
    if np.abs(vertices[:, 0]).min() < margin:
        raise RuntimeError("a vertex lies on the x = 0 plane that splits left and right feet")


# ---------------------------------------------------------------- golden files


def run_reference(model: NSDP, cloud, target, mask, queries) -> dict[str, torch.Tensor]:
    trace: dict[str, torch.Tensor] = {}
    with torch.no_grad():
        model(cloud[None], target[None], mask[None], queries[None], trace)
    return {k: v[0].contiguous() for k, v in trace.items()}


def network_case(model, cloud, target, mask, queries) -> dict[str, torch.Tensor]:
    tensors = {
        "input.cloud": cloud, "input.handle_mask": mask, "input.handle_target": target, "input.queries": queries,
    }
    tensors.update(run_reference(model, cloud, target, mask, queries))
    return tensors


def mesh_case(model, vertices, faces, mask, target) -> dict[str, torch.Tensor]:
    trace = run_reference(model, vertices, target, mask, vertices)
    return {"mesh.vertices": vertices, "mesh.faces": faces, "mesh.handle_mask": mask,
            "mesh.handle_target": target, "mesh.output": trace["output.queries"]}


def geometry_case(rng: np.random.Generator) -> dict[str, torch.Tensor]:
    """FPS/kNN on a lattice (many exact distance ties) with points at and near the origin."""
    lattice = np.stack(np.meshgrid(*[np.arange(-2, 3) * 0.125] * 3, indexing="ij"), -1).reshape(-1, 3)
    near_origin = np.array([[0.0, 0.0, 0.0], [0.02, 0.01, -0.01], [0.0, 0.0316, 0.0]])
    points = np.concatenate([near_origin, lattice, rng.normal(0, 0.3, (40, 3))]).astype(np.float32)
    pts = torch.from_numpy(points)
    return {
        "geometry.points": pts,
        "geometry.fps": farthest_point_sampling(pts[None], 64)[0],
        "geometry.knn": knn(pts[None], pts[None], 12)[0],
    }


def metadata(config: Config, seed: int, weights: str, extra: dict[str, str]) -> dict[str, str]:
    return {"script": SCRIPT, "torch": torch.__version__, "config": config.to_json(), "seed": str(seed),
            "weights": weights, **extra}


def write(path: Path, tensors: dict[str, torch.Tensor], meta: dict[str, str]) -> None:
    write_safetensors(path, dict(sorted(tensors.items())), meta)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB, {len(tensors)} tensors)")


def model_space_animal(spacing: float) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    vertices, faces = animal_mesh(spacing)
    vertices = normalise_to_model_space(vertices, faces).astype(np.float32)
    closest = np.linalg.norm(vertices, axis=1).min()
    if closest < MIN_ORIGIN_DISTANCE:
        raise RuntimeError(f"a vertex lies {closest:.3f} from the origin")
    box = (vertices.min(0).astype(np.float64), vertices.max(0).astype(np.float64))
    return vertices, faces, box


def as_tensors(*arrays):
    return [torch.from_numpy(np.ascontiguousarray(a)) for a in arrays]


def make_cloud_case(vertices, faces, box, n, q, handles, rng):
    cloud = sample_points(vertices.astype(np.float64), faces, n, rng).astype(np.float32)
    queries = sample_points(vertices.astype(np.float64), faces, q, rng)
    queries = (queries + rng.normal(0.0, 0.01, queries.shape)).astype(np.float32)
    mask, target = apply_handles(cloud.astype(np.float64), box, handles)
    return as_tensors(cloud, target, mask, queries)


SMALL_HANDLES = [{"region": "head", "offset": [0.0, -0.05, 0.08]}, {"region": "feet"}]
RELEASED_HANDLES = [
    {"region": "head", "offset": [0.03, -0.02, 0.06]},
    {"region": "tail", "offset": [0.0, 0.04, 0.10]},
    {"region": "back-left-foot"}, {"region": "back-right-foot"},
    {"region": "front-left-foot", "offset": [0.0, -0.06, 0.05]},
]
MESH_HANDLES = [{"region": "head", "offset": [0.0, -0.05, 0.08]}, {"region": "tail", "offset": [0.0, 0.03, 0.06]},
                {"region": "feet"}]


def make_small(out: Path, seed: int) -> None:
    rng = np.random.default_rng(seed)
    vertices, faces, box = model_space_animal(0.085)
    model_path = out / "small.model.safetensors"
    state = random_state(SMALL, seed, portable=False)
    save_model(model_path, state, SMALL, "random",
               {"nsdp.seed": str(seed), "nsdp.weights": "torch", "script": SCRIPT})
    model = NSDP(SMALL).eval()
    model.load_state_dict(state, strict=True)

    cloud, target, mask, queries = make_cloud_case(vertices, faces, box, 512, 400, SMALL_HANDLES, rng)
    tensors = network_case(model, cloud, target, mask, queries)
    tensors.update(geometry_case(rng))
    write(out / "small.safetensors", tensors, metadata(SMALL, seed, "torch", {
        "model": model_path.name, "handles": json.dumps(SMALL_HANDLES),
        "call": "NSDP.forward(cloud, handle_target, handle_mask, queries)"}))

    check_region_margins(vertices, box)
    v_mask, v_target = apply_handles(vertices.astype(np.float64), box, MESH_HANDLES)
    v, f, m, t = as_tensors(vertices, faces, v_mask, v_target)
    handles_json = json.dumps({"space": "model", "handles": MESH_HANDLES})
    write(out / "mesh-small.safetensors", mesh_case(model, v, f, m, t), metadata(SMALL, seed, "torch", {
        "model": model_path.name, "handles_json": handles_json,
        "call": "nsdp deform --points vertices --normalize none: cloud = queries = mesh.vertices"}))


def make_released(out: Path, seed: int, weights_seed: int = 1) -> None:
    rng = np.random.default_rng(seed + 1000)
    vertices, faces, box = model_space_animal(0.04)
    state = random_state(RELEASED, weights_seed, portable=True)
    model = NSDP(RELEASED).eval()
    model.load_state_dict(state, strict=True)
    cloud, target, mask, queries = make_cloud_case(vertices, faces, box, 5000, 512, RELEASED_HANDLES, rng)
    tensors = network_case(model, cloud, target, mask, queries)
    write(out / "released.safetensors", tensors, metadata(RELEASED, weights_seed, "portable_init", {
        "input_seed": str(seed), "handles": json.dumps(RELEASED_HANDLES),
        "call": "NSDP.forward(cloud, handle_target, handle_mask, queries)"}))


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "tests" / "golden"),
                   help="output folder (default tests/golden)")
    p.add_argument("--seed", type=int, default=5, help="seed of inputs and small-model weights (default 5)")
    p.add_argument("--only", default="small,released", help="comma list of: small (incl. mesh), released")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    torch.manual_seed(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    parts = set(args.only.split(","))
    if "small" in parts:
        make_small(out, args.seed)
    if "released" in parts:
        make_released(out, args.seed)
    return 0


if __name__ == "__main__":
    sys.exit(main())
