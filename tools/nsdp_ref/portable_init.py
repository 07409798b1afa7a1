"""Weights from (tensor name, seed) alone, so the Rust side can rebuild a model without storing it.

u(name, seed, i) = (splitmix64(((fnv1a64(name) ^ (seed * GOLDEN mod 2^64)) + i) mod 2^64) >> 40) / 2^24, with i
the flat row-major element index; the value is computed from u in float64 and rounded to float32 (see
`value_kind` for which formula applies to which tensor). All uint64 arithmetic wraps, as in Rust.
"""

from __future__ import annotations

import numpy as np
import torch

GOLDEN = 0x9E3779B97F4A7C15
MASK64 = (1 << 64) - 1


def fnv1a64(name: str) -> int:
    """64-bit FNV-1a of the UTF-8 bytes of name."""
    h = 0xCBF29CE484222325
    for b in name.encode("utf-8"):
        h = ((h ^ b) * 0x100000001B3) & MASK64
    return h


def _splitmix64(x: np.ndarray) -> np.ndarray:
    """splitmix64 of uint64 array x (wrapping arithmetic)."""
    with np.errstate(over="ignore"):
        z = x + np.uint64(GOLDEN)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


def uniforms(name: str, seed: int, count: int) -> np.ndarray:
    """u(name, seed, i) for i in 0..count, float64 values in [0, 1) with 24 significant bits."""
    base = np.uint64(fnv1a64(name) ^ ((seed * GOLDEN) & MASK64))
    with np.errstate(over="ignore"):
        x = base + np.arange(count, dtype=np.uint64)
    return (_splitmix64(x) >> np.uint64(40)).astype(np.float64) / float(1 << 24)


def value_kind(name: str, state_shapes: dict[str, tuple[int, ...]]) -> str:
    """Which formula fills tensor `name`: linear_weight, linear_bias, bn_weight, bn_bias, running_mean, running_var."""
    module, _, leaf = name.rpartition(".")
    if leaf == "weight":
        return "linear_weight" if len(state_shapes[name]) >= 2 else "bn_weight"
    if leaf == "bias":
        weight = state_shapes.get(f"{module}.weight")
        if weight is None:
            raise ValueError(f"portable_init: bias {name} has no {module}.weight to tell its module type")
        return "linear_bias" if len(weight) >= 2 else "bn_bias"
    if leaf in ("running_mean", "running_var"):
        return leaf
    raise ValueError(f"portable_init: no rule for tensor {name}")


def portable_values(name: str, shape: tuple[int, ...], kind: str, seed: int) -> np.ndarray:
    """The float32 values of one tensor."""
    u = uniforms(name, seed, int(np.prod(shape, dtype=np.int64)))
    if kind == "linear_weight":
        fan_in = shape[1] * (shape[2] if len(shape) == 3 else 1)
        v = (2.0 * u - 1.0) / np.sqrt(float(fan_in))
    elif kind == "linear_bias":
        v = (2.0 * u - 1.0) * 0.1
    elif kind == "bn_weight":
        v = 0.75 + 0.5 * u
    elif kind in ("bn_bias", "running_mean"):
        v = 0.2 * (2.0 * u - 1.0)
    elif kind == "running_var":
        v = 0.5 + u
    else:
        raise ValueError(f"portable_init: unknown kind {kind}")
    return v.astype(np.float32).reshape(shape)


def portable_state_dict(shapes: dict[str, tuple[int, ...]], seed: int) -> dict[str, torch.Tensor]:
    """Fill every tensor of a state dict (names without num_batches_tracked) from (name, seed)."""
    return {
        name: torch.from_numpy(portable_values(name, tuple(shape), value_kind(name, shapes), seed))
        for name, shape in shapes.items()
    }
