"""The fixed validation batches and their metrics: training-time monitors and the checkpoint selection.

They come from synthquad's `val` split (issue 16; docs/MODEL.md "Data"), never from S1/S2, which are read once
per exported model by tools/evaluate.py (issue 19)."""

import numpy as np
import torch

from .batching import collate
from .examples import make_example, random_handles, release_handles
from .model import end_to_end, squared_error


def validation_sets(tcfg, n_cloud, dataset, name=None, n_pairs=None):
    """Fixed batches of `val_pairs` pairs of `dataset` (the `val_split`, or the split `name`), seeded apart
    from training: the release's handles (NAME) and the same pairs with random patches only (NAME_free).
    No handle or edge queries."""
    tcfg = dict(tcfg, n_handle_queries=0, n_edge_faces=0)
    name = name or tcfg["val_split"]
    rng = np.random.default_rng([tcfg["val_seed"], 3])
    pairs = [dataset.sample_pair(rng) for _ in range(n_pairs or tcfg["val_pairs"])]
    free = dict(tcfg, max_random_regions=0)
    return {
        name: collate([make_example(p, rng, tcfg, n_cloud, release_handles(p.regions)) for p in pairs], rng),
        f"{name}_free": collate([make_example(p, rng, tcfg, n_cloud, random_handles(p, rng, free)) for p in pairs], rng),
    }


def selection_label(tcfg):
    """The splits selection scores on, as best.pt records them: "val", or "val+val-real"."""
    return tcfg["val_split"] + ("+val-real" if tcfg.get("val_real") else "")


def selection_score(metrics, split="val"):
    """What selection minimises: the end-to-end l2 with release handles plus that with free handles, summed
    over the validation splits that were evaluated (`split`, and val-real where the run validates on it)."""
    splits = [split] + (["val-real"] if "val-real_l2" in metrics else [])
    return sum(metrics[f"{s}_l2"] + metrics[f"{s}_free_l2"] for s in splits)


def selectable(metrics, tcfg):
    """Whether a validation may become best.pt: always, or with `train.selection_val_max` only while its
    synthquad l2 (release + free handles, the network's) stays at most that — the shape of the export rules'
    (b), which a score summed over the splits does not see when val-real's larger numbers move (MODEL.md)."""
    limit = tcfg.get("selection_val_max")
    split = tcfg["val_split"]
    return limit is None or metrics[f"{split}_l2"] + metrics[f"{split}_free_l2"] <= limit


@torch.no_grad()
def evaluate(model, val_sets):
    """Surface l2 of the end-to-end output, of the canonical pose, and of 'no deformation', per val set."""
    model.eval()  # the next Trainer.step sets the training mode again
    out = {}
    for name, batch in val_sets.items():
        ns = batch["n_surface"]
        query_c, query_t = end_to_end(model, batch)
        out[f"{name}_l2"] = squared_error(query_t, batch["query_target"], ns)[0].item()
        out[f"{name}_canonical_l2"] = squared_error(query_c, batch["query_canonical"], ns)[0].item()
        out[f"{name}_identity_l2"] = squared_error(batch["query_source"], batch["query_target"], ns)[0].item()
        # the handle points of the cloud, decoded: how far the output misses the targets it was given
        _, cloud_t = end_to_end(model, dict(batch, query_source=batch["cloud_source"]))
        miss = ((cloud_t - batch["cloud_target"]) ** 2).sum(-1)
        mask = batch["cloud_mask"][..., 0]
        out[f"{name}_handle_l2"] = ((miss * mask).sum() / mask.sum()).item()
    return out
