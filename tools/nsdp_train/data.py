"""synthquad splits as training reads them (tools/synthquad; docs/MODEL.md "Data"), or DeformingThings4D's."""

import multiprocessing
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def open_dataset(split, tcfg, log=print):
    """The synthquad split, built/cached on first use; an identity the generator refuses to build is left
    out with a warning (and named in the log) rather than stopping the run. `train.data` "dt4d" reads
    DeformingThings4D instead (nsdp_train.dt4d)."""
    if tcfg["data"] == "dt4d":
        from .dt4d import open_dataset as open_dt4d
        return open_dt4d(split, tcfg, REPO, log=log)
    from synthquad import Dataset
    augment = tcfg["articulate"] if split == "train" else False
    ds = Dataset(split=split, root=str(REPO / tcfg["data_root"]), seed=tcfg["data_seed"], lazy=True,
                 augment=augment, frame_scale=tcfg["frame_scale"])
    ds.drop_unbuildable(log=log)
    return ds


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
