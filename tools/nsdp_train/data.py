"""The training data as training reads it: synthquad splits (tools/synthquad; docs/MODEL.md "Data") with the
real rigged animals of tools/realanimals mixed in (issue 25), or DeformingThings4D's (nsdp_train.dt4d)."""

import multiprocessing
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
VAL_REAL = "val-real"


def training_splits(tcfg):
    """The splits a run reads: train, the val split, and val-real where the run validates on it."""
    return ["train", tcfg["val_split"]] + ([VAL_REAL] if tcfg.get("val_real") else [])


def open_dataset(split, tcfg, log=print):
    """The split training reads: synthquad's (built/cached on first use; an identity the generator refuses
    to build is left out with a warning), for `train` mixed with the real animals when `real_share` > 0;
    `val-real` is the held-out real animals. `train.data` "dt4d" reads DeformingThings4D instead
    (nsdp_train.dt4d)."""
    if split == VAL_REAL:
        return open_real(VAL_REAL, tcfg)
    if tcfg["data"] == "dt4d":
        from .dt4d import open_dataset as open_dt4d
        return open_dt4d(split, tcfg, REPO, log=log)
    from synthquad import Dataset
    augment = tcfg["articulate"] if split == "train" else False
    ds = Dataset(split=split, root=str(REPO / tcfg["data_root"]), seed=tcfg["data_seed"], lazy=True,
                 augment=augment, frame_scale=tcfg["frame_scale"])
    ds.drop_unbuildable(log=log)
    if split == "train" and tcfg.get("real_share"):
        return Mixed(ds, open_real("train", tcfg), tcfg["real_share"])
    return ds


def calibration_dataset(train, tcfg, real=None):
    """What BatchNorm's calibration pairs are drawn from (nsdp_train.batchnorm): the training data, or with
    `calib_real_share` set, its synthquad part mixed with the real animals' train species at that share
    (`real`, opened here when not given) — with the same draws as training data of that real_share."""
    share = tcfg.get("calib_real_share")
    if share is None:
        return train
    synthetic = train.synthetic if isinstance(train, Mixed) else train
    if not share:
        return synthetic
    return Mixed(synthetic, open_real("train", tcfg) if real is None else real, share)


def open_real(split, tcfg):
    from realanimals import RealAnimals
    return RealAnimals(split, root=(REPO / tcfg["real_root"]).resolve(), settings=tcfg.get("real_augment"))


class Mixed:
    """Training pairs from two sources: the real animals with probability `share`, synthquad otherwise
    (one uniform draw per pair, before the pair's own draws)."""

    def __init__(self, synthetic, real, share):
        self.synthetic, self.real, self.share = synthetic, real, float(share)
        self.identities = list(synthetic.identities) + list(real.identities)

    def sample_pair(self, rng):
        return (self.real if rng.random() < self.share else self.synthetic).sample_pair(rng)


def _build(args):
    root, seed, split, name = args
    from synthquad import Dataset
    Dataset(split, root=root, seed=seed, lazy=True, progress=False).identity(name)


def build_cache(tcfg, splits=("train", "val"), jobs=None):
    """Builds the cache of every identity of `splits` on `jobs` processes (all cores by default); returns
    how many identities and seconds it took."""
    if tcfg["data"] == "dt4d":
        raise SystemExit("--build-cache: DeformingThings4D's .anime files are read as they are; nothing to build")
    from synthquad import split_identities
    root = str(REPO / tcfg["data_root"])
    work = sorted({(root, tcfg["data_seed"], split, name) for split in splits for name in split_identities(split)},
                  key=lambda w: w[3])
    start = time.time()
    with multiprocessing.Pool(jobs) as pool:
        pool.map(_build, work)
    return len(work), time.time() - start
