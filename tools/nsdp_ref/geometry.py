"""FPS and kNN with the tie and near-origin rules of SPEC section 2.

Squared distances are always `(dx*dx + dy*dy) + dz*dz` with `d = a - b` in float32, the exact expression the
Rust side uses, so both pick identical indices. Index selection is not differentiable and runs under no_grad.
"""

from __future__ import annotations

import torch

FPS_MIN_SQUARED_NORM = 1e-3
"""Points with x*x + y*y + z*z at or below this are never chosen nor updated (the release's CUDA kernel)."""

FPS_INITIAL_DISTANCE = 1e10

_KNN_ROWS_PER_CHUNK = 512


def squared_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """[B, M, 3] x [B, N, 3] -> [B, M, N] squared distances, evaluated as (dx*dx + dy*dy) + dz*dz."""
    dx = a[:, :, None, 0] - b[:, None, :, 0]
    dy = a[:, :, None, 1] - b[:, None, :, 1]
    dz = a[:, :, None, 2] - b[:, None, :, 2]
    return (dx * dx + dy * dy) + dz * dz


@torch.no_grad()
def knn(queries: torch.Tensor, points: torch.Tensor, k: int) -> torch.Tensor:
    """Indices [B, M, k] of the k nearest `points` [B, N, 3] of each query [B, M, 3].

    Ascending squared distance, the lowest index first on ties (a stable sort on distance).
    """
    queries = queries.detach().float()
    points = points.detach().float()
    if k > points.shape[1]:
        raise ValueError(f"knn: k = {k} exceeds the {points.shape[1]} points")
    chunks = []
    for start in range(0, queries.shape[1], _KNN_ROWS_PER_CHUNK):
        d = squared_distance(queries[:, start:start + _KNN_ROWS_PER_CHUNK], points)
        chunks.append(torch.sort(d, dim=-1, stable=True).indices[..., :k])
    return torch.cat(chunks, dim=1)


@torch.no_grad()
def farthest_point_sampling(xyz: torch.Tensor, npoint: int) -> torch.Tensor:
    """Indices [B, npoint] chosen by farthest point sampling of xyz [B, N, 3].

    First index 0; every distance starts at 1e10; each step takes the largest min-squared-distance to the chosen
    set, lowest index on ties; near-origin points are skipped; with no eligible point left a step picks 0.
    """
    xyz = xyz.detach().float()
    batch, n, _ = xyz.shape
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    eligible = (x * x + y * y) + z * z > FPS_MIN_SQUARED_NORM
    dev = xyz.device  # training may run on a GPU (tools/train.py --device)
    distance = torch.full((batch, n), FPS_INITIAL_DISTANCE, dtype=torch.float32, device=dev)
    never = torch.full_like(distance, -1.0)
    rows = torch.arange(batch, device=dev)
    chosen = torch.zeros(batch, npoint, dtype=torch.int64, device=dev)
    last = torch.zeros(batch, dtype=torch.int64, device=dev)
    for step in range(1, npoint):
        centre = xyz[rows, last]
        d = xyz - centre[:, None, :]
        d = (d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]) + d[..., 2] * d[..., 2]
        distance = torch.where(eligible, torch.minimum(distance, d), distance)
        # torch.argmax returns the first maximal index, i.e. the lowest index on ties.
        last = torch.argmax(torch.where(eligible, distance, never), dim=1)
        chosen[:, step] = last
    return chosen


def gather_points(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """values [B, N, C] at index [B, ...] -> [B, ..., C] (differentiable in values).

    One `index_select` of whole rows from the [B·N, C] view: the same values as `torch.gather` along dim 1,
    and in training 2-4x faster forward and backward on the CPU (its backward adds whole rows)."""
    batch, n, channels = values.shape
    if index.shape[0] != batch:
        raise ValueError(f"gather_points: index batch {index.shape[0]} for values batch {batch}")
    rows = index.reshape(batch, -1) + n * torch.arange(batch, device=index.device)[:, None]
    return values.reshape(batch * n, channels).index_select(0, rows.reshape(-1)).reshape(*index.shape, channels)
