"""synthquad: a seeded generator of rigged procedural quadrupeds and their animations (issue 4).

    from synthquad import Dataset
    ds = Dataset(split="train", root="data/synthquad", seed=0)
    pair = ds.sample_pair(np.random.default_rng(0))

See README.md for the data, the splits and the command line (`python -m synthquad --help`).
"""
from .dataset import (ALL_MOTIONS, HELD_OUT_MOTIONS, SPLITS, TRAIN_ONLY_MOTIONS, Dataset, Pair, Sequence,
                      split_identities, split_motions, split_parts)

__all__ = ["Dataset", "Pair", "Sequence", "SPLITS", "ALL_MOTIONS", "HELD_OUT_MOTIONS", "TRAIN_ONLY_MOTIONS",
           "split_identities", "split_motions", "split_parts"]
