"""Examples -> batches: padding, the batch of a step, numpy -> torch."""

import numpy as np

from .examples import make_example

CLOUD_KEYS = ["cloud_source", "cloud_canonical", "cloud_target", "cloud_mask"]
QUERY_KEYS = ["query_source", "query_canonical", "query_target"]


def collate_arrays(examples, rng):
    """Stacks examples (numpy); clouds are padded to the longest by repeating the example's own points.
    This is what data workers return: they never touch torch."""
    longest = max(len(e["cloud_mask"]) for e in examples)
    batch = {k: [] for k in CLOUD_KEYS}
    for e in examples:
        n = len(e["cloud_mask"])
        idx = np.concatenate([np.arange(n), rng.integers(0, n, size=longest - n)])
        for k in CLOUD_KEYS:
            batch[k].append(e[k][idx])
    out = {k: np.stack(v) for k, v in batch.items()}
    for k in QUERY_KEYS:
        out[k] = np.stack([e[k] for e in examples])
    out["n_surface"] = examples[0]["n_surface"]
    out["n_handle"] = examples[0].get("n_handle", 0)
    out["n_edge"] = examples[0].get("n_edge", 0)
    return out


def to_tensors(arrays):
    """collate_arrays' output as tensors; the mask becomes float32 [B, N, 1]."""
    import torch
    out = {k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v for k, v in arrays.items()}
    out["cloud_mask"] = out["cloud_mask"].to(torch.float32).unsqueeze(-1)
    return out


def collate(examples, rng):
    """Stacks examples into tensors (collate_arrays, then to_tensors)."""
    return to_tensors(collate_arrays(examples, rng))


def to_device(batch, device):
    import torch
    return {k: v.to(device) if torch.is_tensor(v) else v for k, v in batch.items()}


def batch_arrays(dataset, rng, tcfg, n_cloud):
    """One training batch (numpy): batch_size pairs drawn from `rng`, then their examples."""
    pairs = [dataset.sample_pair(rng) for _ in range(tcfg["batch_size"])]
    return collate_arrays([make_example(p, rng, tcfg, n_cloud) for p in pairs], rng)


def batch_arrays_for_step(dataset, tcfg, n_cloud, step):
    """Training batch number `step` when data_workers > 0: a function of (seed, step) alone."""
    return batch_arrays(dataset, np.random.default_rng([tcfg["seed"], 1, step]), tcfg, n_cloud)
