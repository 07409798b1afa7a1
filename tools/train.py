#!/usr/bin/env python3
"""Train the NSDP prior (backward + forward TD-Net) on synthquad, on the CPU.

Recipe (issue 4, item 2; docs/MODEL.md): per pair (source, canonical, target) of one animal, surface samples
share face and barycentric weights across the three poses; space samples add eps * n_pose (each pose's own
unit face normal, one eps ~ N(0, sigma^2) per sample, half sigma=0.02 and half sigma=0.1). Stage 1 trains
the backward net (source -> canonical) and the forward net (GT canonical + handles -> target) separately;
stage 2 fine-tunes end to end (source -> Omega_b -> Omega_f -> target). L2 = mean squared distance. Adam.

Handles: with probability `release_handle_prob` (>= 0.5) the release's set (head u tail u feet of
SPEC section 5), otherwise random regions and random surface patches. A cloud sample is a handle iff its
triangle's three vertices are; handle vertices are also appended to the cloud (SPEC section 5).

Runs resume from RUN_DIR/last.pt automatically. Examples:
  nice -n 19 python tools/train.py --config tools/train_config/small.yaml --run-dir runs/small
  python tools/train.py --config tools/train_config/small.yaml --bench 5        # steps/s, parameter count
  python tools/train.py --run-dir runs/small --export models/default.safetensors
"""

import argparse
import collections
import contextlib
import copy
import json
import math
import multiprocessing
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# On a shared 2-core machine at nice 19, spinning OpenMP workers burn our small share waiting for a
# descheduled peer: passive waiting measured 3.7 s/step against 6.2 s/step (docs/MODEL.md).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np
import torch
import yaml

TOOLS = Path(__file__).resolve().parent
REPO = TOOLS.parent
if str(TOOLS) not in sys.path:
    sys.path.insert(0, str(TOOLS))

# Everything the recipe reads, with its default; a config file may override any of it (unknown keys are
# refused so a typo does not silently train the default).
DEFAULT_TRAIN = {
    "data_root": "data/synthquad",
    "data_seed": 0,              # synthquad Dataset seed (identities, splits)
    "articulate": False,         # add synthquad's random-articulation sequences to the train split: true = as
                                 # one more family, a float = that share of the training sequences
    "seed": 0,                   # sampling, handles, init
    "threads": 2,
    "data_workers": 0,           # >0: worker processes make batches ahead, batch k from seed [seed, k] (GPU runs)
    "batch_size": 4,
    "n_surface": 1024,           # surface query samples per pair
    "n_space": 1024,             # space query samples per pair, half per sigma
    "space_sigmas": [0.02, 0.1],
    "w_surface": 1.0,
    "w_space": 1.0,
    "release_handle_prob": 0.5,  # the rest: random regions + random patches
    "patch_radius": [0.04, 0.15],
    "max_random_regions": 3,
    "max_random_patches": 3,
    "append_handle_vertices": True,
    "n_handle_queries": 0,       # handle vertices (drawn with replacement) added as queries per pair
    "w_handle": 1.0,             # weight of their squared error (forward net in stage 1, end to end in stage 2)
    "stage1_steps": 6000,
    "lr": 5.0e-4,
    "lr_stage2": 1.0e-4,
    "lr_halve_every": 0,         # steps; 0 = constant lr within a stage
    "lr_restart": None,          # [step, lr] or a list of them: from each step the lr is `lr`, halving counted
                                 # from there (the latest restart reached applies)
    "freeze_bn_step": None,      # from this step on BatchNorm runs on its running statistics (docs/MODEL.md)
    "calib_pairs": 32,           # training pairs whose joint batch statistics become BatchNorm's running stats
    "calib_seed": 4321,
    "w_canonical_stage2": 1.0,   # stage 2 keeps the canonical pose anchored with this weight
    "lr_mult": None,             # {parameter-name suffix: factor}: those parameters train at factor x the lr
    "adam_betas": [0.9, 0.999],
    "adam_eps": 1.0e-8,
    "grad_clip": 10.0,
    "ema_decay": None,           # e.g. 0.999: validation, export and diagnose use this moving average of the weights
    "checkpoint_minutes": 5.0,
    "log_every": 10,
    "val_every": 250,
    "val_pairs": 8,              # per split
    "val_seed": 1234,
}

REGION_NAMES = ["head", "tail", "front-left-foot", "front-right-foot", "back-left-foot", "back-right-foot"]


# ----------------------------------------------------------------------------------------------------------
# configuration

def load_config(path):
    """Reads a YAML/JSON config: `model: {encoder_kwargs, decoder_kwargs}` (release layout) and `train: {...}`.
    `base: OTHER.yaml` (beside it) takes that file's config, then this file's `train` keys over it, so a variant
    (say, for a GPU) cannot drift from the model it continues."""
    with open(path) as f:
        raw = yaml.safe_load(f)
    if raw.get("base"):
        if set(raw) - {"base", "train", "name"}:
            raise ValueError(f"{path}: a config with `base` may set only name and train")
        base = yaml.safe_load((Path(path).parent / raw["base"]).read_text())
        raw = {"name": raw.get("name", base.get("name")), "model": base["model"],
               "train": {**(base.get("train") or {}), **(raw.get("train") or {})}}
    return complete_config(raw, name=Path(path).stem)


def complete_config(raw, name="config"):
    """Fills train defaults, refuses unknown keys."""
    raw = copy.deepcopy(raw)
    model = raw.get("model") or {}
    if "encoder_kwargs" not in model or "decoder_kwargs" not in model:
        raise ValueError("config needs model.encoder_kwargs and model.decoder_kwargs")
    train = dict(DEFAULT_TRAIN)
    unknown = set(raw.get("train") or {}) - set(DEFAULT_TRAIN)
    if unknown:
        raise ValueError(f"unknown train keys: {sorted(unknown)}")
    train.update(raw.get("train") or {})
    if not 0.5 <= train["release_handle_prob"] <= 1.0:
        raise ValueError("release_handle_prob must be in [0.5, 1] (issue 4: at least half use the release set)")
    return {"name": raw.get("name", name), "model": model, "train": train}


def net_config(cfg):
    """The networks' configuration in the layout of SPEC section 3 (`nsdp.config`)."""
    return {"encoder": dict(cfg["model"]["encoder_kwargs"]), "decoder": dict(cfg["model"]["decoder_kwargs"])}


# ----------------------------------------------------------------------------------------------------------
# sampling (numpy; one pair at a time)

def sample_surface(verts, faces, n, rng):
    """Area-weighted face choice on `verts`, uniform barycentric weights: (face index [n], bary [n,3])."""
    tri = verts[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    fidx = rng.choice(len(faces), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    bary = np.stack([1.0 - s, s * (1.0 - r2), s * r2], axis=1)
    return fidx, bary


def on_triangles(verts, faces, fidx, bary):
    """Points with barycentric weights `bary` on triangles `fidx` of a pose."""
    return np.einsum("nk,nkc->nc", bary, verts[faces[fidx]])


def face_normals(verts, faces):
    """Unit face normals of a pose (zero for degenerate faces)."""
    tri = verts[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.maximum(length, 1e-12)


def sample_queries(poses, faces, n_surface, n_space, sigmas, rng):
    """Query samples shared across poses: a list (one [n_surface + n_space, 3] array per pose).

    The first n_surface rows lie on the surface; the rest are displaced by eps along each pose's own face
    normal, eps ~ N(0, sigma^2) identical across poses, the space samples split evenly over `sigmas`.
    """
    n = n_surface + n_space
    fidx, bary = sample_surface(poses[0], faces, n, rng)
    sigma = np.zeros(n)
    groups = np.array_split(np.arange(n_surface, n), len(sigmas))
    for group, s in zip(groups, sigmas):
        sigma[group] = s
    eps = rng.standard_normal(n) * sigma
    out = []
    for verts in poses:
        normals = face_normals(verts, faces)[fidx]
        out.append(on_triangles(verts, faces, fidx, bary) + eps[:, None] * normals)
    return out


def release_handles(regions):
    """The release's handle set: head u tail u feet (SPEC section 5, partial range 0.1)."""
    return regions["head"] | regions["tail"] | regions["feet"]


def random_handles(pair, rng, tcfg):
    """A random non-empty union of named regions and surface patches, so handles can go anywhere."""
    n_vertices = len(pair.source)
    while True:
        mask = np.zeros(n_vertices, dtype=bool)
        k_regions = int(rng.integers(0, tcfg["max_random_regions"] + 1))
        k_patches = int(rng.integers(0, tcfg["max_random_patches"] + 1))
        if k_regions + k_patches == 0:
            k_patches = 1
        for name in rng.choice(REGION_NAMES, size=k_regions, replace=False):
            mask |= pair.regions[str(name)]
        lo, hi = tcfg["patch_radius"]
        for _ in range(k_patches):
            mask |= pair.random_patch(rng, float(rng.uniform(lo, hi)))
        if mask.any():
            return mask


def choose_handles(pair, rng, tcfg):
    """Handle vertices of one training pair: (bool [V], "release" | "random")."""
    if rng.random() < tcfg["release_handle_prob"]:
        mask = release_handles(pair.regions)
        if mask.any():
            return mask, "release"
    return random_handles(pair, rng, tcfg), "random"


def cloud_handle_mask(faces, fidx, vertex_mask):
    """SPEC section 5: a surface sample is a handle iff all three vertices of its triangle are."""
    return vertex_mask[faces[fidx]].all(axis=1)


def make_example(pair, rng, tcfg, n_cloud, handle_mask=None):
    """Arrays for one pair: encoder clouds (source / canonical / target), handle mask, and query triplets."""
    faces = np.asarray(pair.faces, dtype=np.int64)
    poses = [np.asarray(p, dtype=np.float64) for p in (pair.source, pair.canonical, pair.target)]
    if handle_mask is None:
        handle_mask, _ = choose_handles(pair, rng, tcfg)
    fidx, bary = sample_surface(poses[0], faces, n_cloud, rng)
    clouds = [on_triangles(v, faces, fidx, bary) for v in poses]
    mask = cloud_handle_mask(faces, fidx, handle_mask)
    if tcfg["append_handle_vertices"]:
        idx = np.flatnonzero(handle_mask)
        clouds = [np.concatenate([c, v[idx]]) for c, v in zip(clouds, poses)]
        mask = np.concatenate([mask, np.ones(len(idx), dtype=bool)])
    queries = sample_queries(poses, faces, tcfg["n_surface"], tcfg["n_space"], tcfg["space_sigmas"], rng)
    n_handle = tcfg["n_handle_queries"]
    if n_handle:
        idx = rng.choice(np.flatnonzero(handle_mask), size=n_handle)
        queries = [np.concatenate([q, v[idx]]) for q, v in zip(queries, poses)]
    f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)
    return {
        "cloud_source": f32(clouds[0]), "cloud_canonical": f32(clouds[1]), "cloud_target": f32(clouds[2]),
        "cloud_mask": mask,
        "query_source": f32(queries[0]), "query_canonical": f32(queries[1]), "query_target": f32(queries[2]),
        "n_surface": tcfg["n_surface"], "n_handle": n_handle,
    }


def collate(examples, rng):
    """Stacks examples into tensors; clouds are padded to the longest by repeating the example's own points."""
    return to_tensors(collate_arrays(examples, rng))


def collate_arrays(examples, rng):
    """collate's numpy half (what data workers return: they never touch torch)."""
    longest = max(len(e["cloud_mask"]) for e in examples)
    cloud_keys = ["cloud_source", "cloud_canonical", "cloud_target", "cloud_mask"]
    batch = {k: [] for k in cloud_keys}
    for e in examples:
        n = len(e["cloud_mask"])
        idx = np.concatenate([np.arange(n), rng.integers(0, n, size=longest - n)])
        for k in cloud_keys:
            batch[k].append(e[k][idx])
    out = {k: np.stack(v) for k, v in batch.items()}
    for k in ["query_source", "query_canonical", "query_target"]:
        out[k] = np.stack([e[k] for e in examples])
    out["n_surface"] = examples[0]["n_surface"]
    out["n_handle"] = examples[0].get("n_handle", 0)
    return out


def to_tensors(arrays):
    """collate_arrays' output as tensors; the mask becomes float32 [B, N, 1]."""
    out = {k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v for k, v in arrays.items()}
    out["cloud_mask"] = out["cloud_mask"].to(torch.float32).unsqueeze(-1)
    return out


def to_device(batch, device):
    return {k: v.to(device) if torch.is_tensor(v) else v for k, v in batch.items()}


def batch_arrays(dataset, rng, tcfg, n_cloud):
    """One training batch (numpy): batch_size pairs drawn from `rng`, then their examples."""
    pairs = [dataset.sample_pair(rng) for _ in range(tcfg["batch_size"])]
    return collate_arrays([make_example(p, rng, tcfg, n_cloud) for p in pairs], rng)


def batch_arrays_for_step(dataset, tcfg, n_cloud, step):
    """Training batch number `step` when data_workers > 0: a function of (seed, step) alone."""
    return batch_arrays(dataset, np.random.default_rng([tcfg["seed"], 1, step]), tcfg, n_cloud)


_WORKER = None


def _worker_init(dataset, tcfg, n_cloud):
    global _WORKER
    _WORKER = (dataset, tcfg, n_cloud)
    # a fork inherits main's save-and-stop handler; workers just end (SIGTERM) and leave Ctrl-C to main
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _worker_batch(step):
    return batch_arrays_for_step(*_WORKER, step)


class Prefetcher:
    """Batches start, start+1, ... made ahead by forked worker processes (numpy only), handed out in order."""

    def __init__(self, dataset, tcfg, n_cloud, workers, start):
        self.pool = multiprocessing.get_context("fork").Pool(workers, _worker_init, (dataset, tcfg, n_cloud))
        self.ahead, self.next_step, self.pending = 2 * workers, start, collections.deque()
        self._fill()

    def _fill(self):
        while len(self.pending) < self.ahead:
            self.pending.append(self.pool.apply_async(_worker_batch, (self.next_step,)))
            self.next_step += 1

    def get(self):
        arrays = self.pending.popleft().get()
        self._fill()
        return to_tensors(arrays)

    def close(self):
        self.pool.terminate()
        self.pool.join()


def forward_input(cloud_canonical, cloud_target, mask):
    """Encoder input of the forward net: [canonical cloud, target * mask, mask], 7 channels (SPEC 2)."""
    return torch.cat([cloud_canonical, cloud_target * mask, mask], dim=-1)


# ----------------------------------------------------------------------------------------------------------
# model and losses

@torch.no_grad()
def fast_knn(queries, points, k):
    """kNN for training: the reference's neighbours up to float rounding of near-tied distances.

    The reference evaluates (dx*dx + dy*dy) + dz*dz per pair and sorts every row (bit parity with Rust);
    that was ~45 % of a training step (the clouds hold ~2,000 points with the appended handle vertices).
    Here distances come from one batched product, |q|^2 + |p|^2 - 2 q.p, and torch.topk: 2.6x faster on
    [4, 2007] clouds, identical neighbour sets on random points (tools/tests/test_train.py).
    """
    queries, points = queries.detach().float(), points.detach().float()
    p2 = (points * points).sum(-1).unsqueeze(1)
    pt = points.transpose(1, 2)
    chunks = []
    for start in range(0, queries.shape[1], 1024):
        q = queries[:, start:start + 1024]
        d = torch.baddbmm(p2, q, pt, alpha=-2.0).add_((q * q).sum(-1, keepdim=True))
        chunks.append(torch.topk(d, k, dim=-1, largest=False, sorted=True).indices)
    return torch.cat(chunks, dim=1)


def build_model(cfg):
    """The reference end-to-end model (tools/nsdp_ref) in the configuration of `cfg`, with fast_knn."""
    import nsdp_ref.model
    from nsdp_ref import NSDP, Config
    nsdp_ref.model.knn = fast_knn  # the module-level name the encoder and decoder call
    return NSDP(Config.from_dict(net_config(cfg)))


def squared_error(pred, target, n_surface, n_handle=0):
    """(surface, space, handle) mean squared distances: the L2 of the recipe. Rows are the n_surface
    surface samples, then the space samples, then the last n_handle rows (handle vertices)."""
    d = ((pred - target) ** 2).sum(-1)
    mean = lambda part: part.mean() if part.shape[1] else d.new_zeros(())
    end = d.shape[1] - n_handle
    return mean(d[:, :n_surface]), mean(d[:, n_surface:end]), mean(d[:, end:])


def weighted(tcfg, surface, space, handle=0.0):
    return tcfg["w_surface"] * surface + tcfg["w_space"] * space + tcfg["w_handle"] * handle


def stage1_losses(model, batch, tcfg):
    """Backward and forward nets trained separately: GT canonical cloud feeds the forward net."""
    ns, nh = batch["n_surface"], batch["n_handle"]
    enc_b = model.model_canonicalize.encode(batch["cloud_source"])
    canon = model.model_canonicalize.decode(enc_b, batch["query_source"])
    cloud_f = forward_input(batch["cloud_canonical"], batch["cloud_target"], batch["cloud_mask"])
    enc_f = model.model_deform.encode(cloud_f)
    deformed = model.model_deform.decode(enc_f, batch["query_canonical"])
    b_surf, b_space, _ = squared_error(canon, batch["query_canonical"], ns, nh)
    f_surf, f_space, f_handle = squared_error(deformed, batch["query_target"], ns, nh)
    loss = weighted(tcfg, b_surf, b_space) + weighted(tcfg, f_surf, f_space, f_handle)
    terms = {"backward_surface": b_surf, "backward_space": b_space,
             "forward_surface": f_surf, "forward_space": f_space}
    if nh:
        terms["forward_handle"] = f_handle
    return loss, terms


def end_to_end(model, batch):
    """SPEC 2 pipeline: (canonicalised queries, deformed queries) from the source cloud and handles."""
    n_cloud = batch["cloud_source"].shape[1]
    enc_b = model.model_canonicalize.encode(batch["cloud_source"])
    both = model.model_canonicalize.decode(enc_b, torch.cat([batch["cloud_source"], batch["query_source"]], 1))
    cloud_c, query_c = both[:, :n_cloud], both[:, n_cloud:]
    enc_f = model.model_deform.encode(forward_input(cloud_c, batch["cloud_target"], batch["cloud_mask"]))
    return query_c, model.model_deform.decode(enc_f, query_c)


def stage2_losses(model, batch, tcfg):
    """End-to-end fine-tuning, with the canonical pose kept as an auxiliary target."""
    ns, nh = batch["n_surface"], batch["n_handle"]
    query_c, query_t = end_to_end(model, batch)
    e_surf, e_space, e_handle = squared_error(query_t, batch["query_target"], ns, nh)
    c_surf, c_space, _ = squared_error(query_c, batch["query_canonical"], ns, nh)
    loss = weighted(tcfg, e_surf, e_space, e_handle) + tcfg["w_canonical_stage2"] * weighted(tcfg, c_surf, c_space)
    terms = {"e2e_surface": e_surf, "e2e_space": e_space,
             "canonical_surface": c_surf, "canonical_space": c_space}
    if nh:
        terms["e2e_handle"] = e_handle
    return loss, terms


# ----------------------------------------------------------------------------------------------------------
# data

def open_dataset(split, tcfg, log=print):
    """The synthquad split, built/cached on first use; an identity the generator refuses to build is left
    out with a warning (and named in the log) rather than stopping the run."""
    from synthquad import Dataset
    ds = Dataset(split=split, root=str(REPO / tcfg["data_root"]), seed=tcfg["data_seed"], lazy=True,
                 augment=tcfg["articulate"])
    ds.drop_unbuildable(log=log)
    return ds


def calibration_batch(tcfg, n_cloud, dataset):
    """A fixed batch of `calib_pairs` training pairs (training's handle mix), seeded apart from training;
    no handle queries, so the statistics are those of the queries nsdp decodes."""
    tcfg = dict(tcfg, n_handle_queries=0)
    rng = np.random.default_rng([tcfg["calib_seed"], 0])
    return collate([make_example(dataset.sample_pair(rng), rng, tcfg, n_cloud) for _ in range(tcfg["calib_pairs"])], rng)


@torch.no_grad()
def calibrate_batchnorm(model, batch):
    """Sets every BatchNorm's running statistics to those of one large batch, layer after layer.

    Training normalises with the statistics of 4 animals; the running averages of those miss the variance
    between batches, and the eval-mode network (what nsdp runs) drifts far from the trained one (docs/MODEL.md).
    One train-mode pass over a large batch gives each layer the population statistics of its input as the
    layers before it will produce them.
    """
    bns = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    seen = {}

    def record(module, inputs, _output):
        x = inputs[0].transpose(0, 1).reshape(inputs[0].shape[1], -1)  # [C, everything else]
        seen[module] = (x.mean(1), x.var(1, unbiased=False))  # what train mode normalised with

    hooks = [m.register_forward_hook(record) for m in bns]
    model.train()
    try:
        end_to_end(model, batch)
    finally:
        for h in hooks:
            h.remove()
    for m in bns:
        m.running_mean.copy_(seen[m][0])
        m.running_var.copy_(seen[m][1])


def validation_sets(tcfg, n_cloud, datasets):
    """Fixed validation batches (seeded apart from training): S1 and S2 with the release's handles, and S2
    with random patches only ("free handles"). No handle queries, so the sets stay those of earlier runs."""
    tcfg = dict(tcfg, n_handle_queries=0)
    out = {}
    for split in ["s1", "s2"]:
        rng = np.random.default_rng([tcfg["val_seed"], 1 if split == "s1" else 2])
        pairs = [datasets[split].sample_pair(rng) for _ in range(tcfg["val_pairs"])]
        out[split] = collate([make_example(p, rng, tcfg, n_cloud, release_handles(p.regions)) for p in pairs], rng)
        if split == "s2":
            free = dict(tcfg, max_random_regions=0)
            examples = [make_example(p, rng, tcfg, n_cloud, random_handles(p, rng, free)) for p in pairs]
            out["s2_free"] = collate(examples, rng)
    return out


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


# ----------------------------------------------------------------------------------------------------------
# checkpoints

def save_checkpoint(path, model, optimizer, state, rng, cfg, ema=None):
    """Atomic write of everything a resume needs (weights, their moving average, optimiser, step, RNG states,
    config)."""
    path = Path(path)
    blob = {
        "model_state_dict": model.state_dict(),
        **({"ema": ema} if ema is not None else {}),
        "optimizer": optimizer.state_dict(),
        "state": dict(state),
        "numpy_rng": json.dumps(rng.bit_generator.state),
        "torch_rng": torch.get_rng_state(),
        "config": json.dumps(cfg),
    }
    tmp = path.with_suffix(".pt.tmp")
    torch.save(blob, tmp)
    os.replace(tmp, path)


def load_checkpoint(path):
    return torch.load(path, map_location="cpu", weights_only=True)


def load_weights(model, blob):
    """The checkpoint's weights into `model`: the moving average where the run keeps one (what validation,
    export and diagnose evaluate), else the raw weights. Returns "ema" or "raw"."""
    model.load_state_dict(blob["model_state_dict"])
    if "ema" not in blob:
        return "raw"
    assign_parameters(model, blob["ema"])
    return "ema"


def parameter_copy(model):
    """A detached copy of every parameter, by name."""
    return {name: p.detach().clone() for name, p in model.named_parameters()}


def assign_parameters(model, tensors):
    """Copies tensors[name] into every parameter of `model`."""
    with torch.no_grad():
        for name, p in model.named_parameters():
            p.copy_(tensors[name])


def update_ema(ema, model, decay):
    """ema <- decay * ema + (1 - decay) * weights, per parameter."""
    with torch.no_grad():
        for name, p in model.named_parameters():
            ema[name].mul_(decay).add_(p.detach(), alpha=1.0 - decay)


@contextlib.contextmanager
def swapped_in(model, ema):
    """Runs the block with the moving-average weights in `model` (if any), then restores the raw ones."""
    if ema is None:
        yield
        return
    raw = parameter_copy(model)
    assign_parameters(model, ema)
    try:
        yield
    finally:
        assign_parameters(model, raw)


def checkpoint_config(blob):
    """The run's config as saved, with defaults for train keys added since (older checkpoints lack them)."""
    cfg = json.loads(blob["config"])
    cfg["train"] = {**DEFAULT_TRAIN, **cfg["train"]}
    return cfg


def param_groups(model, tcfg):
    """model.parameters() in groups by `lr_mult` factor, in order of first appearance (one group without it)."""
    mult = tcfg["lr_mult"] or {}
    groups = {}
    for name, p in model.named_parameters():
        factor = next((float(f) for suffix, f in mult.items() if name.endswith(suffix)), 1.0)
        groups.setdefault(factor, []).append(p)
    names = [name for name, _ in model.named_parameters()]
    unmatched = [suffix for suffix in mult if not any(name.endswith(suffix) for name in names)]
    if unmatched:
        raise SystemExit(f"train.lr_mult: no parameter name ends with {unmatched}")
    return [{"params": params, "lr_mult": factor} for factor, params in groups.items()]


def make_optimizer(model, tcfg, lr):
    return torch.optim.Adam(param_groups(model, tcfg), lr=lr, betas=tuple(tcfg["adam_betas"]), eps=tcfg["adam_eps"])


def regrouped_optimizer_state(saved, optimizer, model):
    """`saved` (an Adam state_dict) for `optimizer`'s parameter groups. A state saved with one group (without
    `lr_mult`) is renumbered parameter by parameter for the groups of `lr_mult`: Adam numbers parameters group
    after group, so one group numbers them in model.parameters() order."""
    sizes = lambda groups: [len(g["params"]) for g in groups]
    if sizes(saved["param_groups"]) == sizes(optimizer.param_groups):
        return saved
    if len(saved["param_groups"]) != 1:
        raise SystemExit("the checkpoint's optimiser groups parameters by another lr_mult; resume under that one")
    old_index = saved["param_groups"][0]["params"]  # position in model order -> number
    position = {id(p): k for k, p in enumerate(model.parameters())}
    state, groups, number = {}, [], 0
    for group in optimizer.param_groups:
        ids = []
        for p in group["params"]:
            old = old_index[position[id(p)]]
            if old in saved["state"]:
                state[number] = saved["state"][old]
            ids.append(number)
            number += 1
        groups.append({**saved["param_groups"][0], "lr_mult": group["lr_mult"], "params": ids})
    return {"state": state, "param_groups": groups}


def stage_for(step, forced, tcfg):
    if forced in (1, 2):
        return forced
    return 1 if step < tcfg["stage1_steps"] else 2


def learning_rate(step, stage, tcfg):
    """The stage's base lr, halved every `lr_halve_every` steps (counted from the step the stage starts,
    or from `lr_restart`'s step once it is reached)."""
    base = tcfg["lr"] if stage == 1 else tcfg["lr_stage2"]
    start = 0 if stage == 1 else tcfg["stage1_steps"]
    for restart_step, restart_lr in lr_restarts(tcfg):
        if step >= restart_step:
            start, base = restart_step, restart_lr
    if not tcfg["lr_halve_every"]:
        return base
    return base * 0.5 ** (max(0, step - start) // tcfg["lr_halve_every"])


def lr_restarts(tcfg):
    """`lr_restart` as a list of (step, lr) in step order; one [step, lr] pair is a list of one."""
    value = tcfg["lr_restart"] or []
    if len(value) == 2 and not isinstance(value[0], (list, tuple)):
        value = [value]
    return sorted((int(step), float(lr)) for step, lr in value)


def set_train_mode(model, freeze_bn):
    """Training mode; with `freeze_bn` every BatchNorm normalises with its running statistics, as at
    inference (SPEC section 2), so the loss is that of the function nsdp will run."""
    model.train()
    if freeze_bn:
        for m in model.modules():
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                m.eval()


def set_lr(optimizer, lr):
    for g in optimizer.param_groups:
        g["lr"] = lr * g.get("lr_mult", 1.0)


# ----------------------------------------------------------------------------------------------------------
# training loop

class Trainer:
    """One run: model, optimiser, data and the loop; resumable from `run_dir/last.pt`."""

    def __init__(self, cfg, run_dir, datasets, model_factory=build_model, forced_stage=None, log=print,
                 init_from=None, widen=False, device="cpu"):
        self.cfg, self.tcfg = cfg, cfg["train"]
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.datasets = datasets
        self.forced_stage = forced_stage
        self.log = log
        self.n_cloud = cfg["model"]["encoder_kwargs"]["npoints_per_layer"][0]
        torch.manual_seed(self.tcfg["seed"])
        self.device = torch.device(device)
        self.model = model_factory(cfg).to(self.device)
        self.model.train()
        self.prefetch = None
        self.rng = np.random.default_rng(self.tcfg["seed"])
        self.state = {"step": 0, "stage": 1, "elapsed_s": 0.0}
        self.optimizer = make_optimizer(self.model, self.tcfg, self.tcfg["lr"])
        self.ckpt = self.run_dir / "last.pt"
        self.ema = None
        if self.ckpt.exists():
            self._resume(self.ckpt)
        elif init_from:
            self._init_from(Path(init_from), widen)
        if self.tcfg["ema_decay"] and self.ema is None:  # starts at the current weights
            self.ema = parameter_copy(self.model)
        self.val_sets = validation_sets(self.tcfg, self.n_cloud, datasets) if "s1" in datasets else {}
        self.val_sets = {name: to_device(b, self.device) for name, b in self.val_sets.items()}
        self.calib = None
        self.stop = False

    def _resume(self, path, same_model=True, widen=False):
        blob = load_checkpoint(path)
        saved = json.loads(blob["config"])
        if same_model and saved["model"] != self.cfg["model"]:
            raise SystemExit(f"{path}: its model config differs from the one given; use another --run-dir")
        if widen:
            import widen as widening
            try:
                blob = widening.widen_checkpoint(blob, self.model)
            except ValueError as e:
                raise SystemExit(f"--widen {path}: {e}")
        try:
            self.model.load_state_dict(blob["model_state_dict"])
        except RuntimeError as e:  # a tensor the other model lacks or shapes it differently
            raise SystemExit(f"{path}: its weights do not fit this model config: {e}")
        if self.tcfg["ema_decay"] and "ema" in blob:
            self.ema = {name: t.to(self.device, copy=True) for name, t in blob["ema"].items()}
        self.state = dict(blob["state"])
        self.optimizer.load_state_dict(regrouped_optimizer_state(blob["optimizer"], self.optimizer, self.model))
        self.rng.bit_generator.state = json.loads(blob["numpy_rng"])
        torch.set_rng_state(blob["torch_rng"])
        self.log(f"resumed {path} at step {self.state['step']} (stage {self.state['stage']}, "
                 f"{self.state['elapsed_s'] / 3600:.2f} h trained)")
        return saved

    def _init_from(self, path, widen=False):
        """A new run that continues another run's checkpoint under a model config with the same weights (for
        example more anchors: npoints_per_layer sets no tensor shape), or with `widen` under one with more
        channels (tools/widen.py: the same function to start with): weights, optimiser, step, elapsed time
        and RNG carry over, and so does the other run's log up to that step, so the history stays whole."""
        if not path.is_file():
            raise SystemExit(f"--init-from {path}: no such checkpoint")
        saved = self._resume(path, same_model=False, widen=widen)
        log = path.parent / "log.jsonl"
        if log.is_file():
            records = [l for l in log.read_text().splitlines() if l.strip()]
            kept = [l for l in records if json.loads(l)["step"] <= self.state["step"]]
            (self.run_dir / "log.jsonl").write_text("".join(l + "\n" for l in kept))
        self.write_log({"kind": "init", "step": self.state["step"], "from": str(path), "widened": widen,
                        "from_model": saved["model"], "model": self.cfg["model"]})
        if widen:
            self.state["widened_at"] = self.state["step"]
            self.state["widened_from"] = widths(saved["model"])
        self.save()

    def save(self):
        save_checkpoint(self.ckpt, self.model, self.optimizer, self.state, self.rng, self.cfg, self.ema)

    def write_log(self, record):
        with open(self.run_dir / "log.jsonl", "a") as f:
            f.write(json.dumps(record) + "\n")

    def next_batch(self):
        if self.tcfg["data_workers"]:
            if self.prefetch is None:
                self.prefetch = Prefetcher(self.datasets["train"], self.tcfg, self.n_cloud,
                                           self.tcfg["data_workers"], self.state["step"])
            return self.prefetch.get()
        return to_tensors(batch_arrays(self.datasets["train"], self.rng, self.tcfg, self.n_cloud))

    def step(self):
        """One optimiser step; returns the loss terms as floats."""
        stage = stage_for(self.state["step"], self.forced_stage, self.tcfg)
        if stage != self.state["stage"]:
            self.log(f"step {self.state['step']}: entering stage {stage}")
            self.optimizer = make_optimizer(self.model, self.tcfg, self.tcfg["lr"])  # fresh moments per stage
            self.state["stage"] = stage
        set_lr(self.optimizer, learning_rate(self.state["step"], stage, self.tcfg))
        freeze = self.tcfg["freeze_bn_step"] is not None and self.state["step"] >= self.tcfg["freeze_bn_step"]
        if freeze and not self.state.get("bn_frozen"):
            self.log(f"step {self.state['step']}: BatchNorm frozen (running statistics) from here on")
            self.state["bn_frozen"] = True
        set_train_mode(self.model, freeze)
        batch = to_device(self.next_batch(), self.device)
        losses_fn = stage1_losses if stage == 1 else stage2_losses
        loss, terms = losses_fn(self.model, batch, self.tcfg)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.tcfg["grad_clip"]:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.tcfg["grad_clip"])
        self.optimizer.step()
        if self.ema is not None:
            update_ema(self.ema, self.model, self.tcfg["ema_decay"])
        self.state["step"] += 1
        out = {"loss": loss.item()}
        out.update({k: v.item() for k, v in terms.items()})
        return out

    def validate(self):
        if not self.val_sets:
            return
        if self.calib is None:
            self.calib = to_device(calibration_batch(self.tcfg, self.n_cloud, self.datasets["train"]), self.device)
        with swapped_in(self.model, self.ema):
            calibrate_batchnorm(self.model, self.calib)
            metrics = evaluate(self.model, self.val_sets)
        record = {"kind": "val", "step": self.state["step"], "stage": self.state["stage"],
                  "weights": "raw" if self.ema is None else "ema",
                  "elapsed_s": round(self.state["elapsed_s"], 1), **metrics}
        self.write_log(record)
        self.log("val " + " ".join(f"{k}={v:.5f}" for k, v in metrics.items() if not k.endswith("identity_l2")))

    def run(self, max_minutes=None, max_steps=None):
        """Trains until `max_minutes` of wall time, `max_steps` total steps, or a stop signal; then saves."""
        start = time.time()
        last_ckpt = start
        window = []
        if self.state["step"] == 0:
            self.validate()
        while not self.stop:
            if max_steps is not None and self.state["step"] >= max_steps:
                break
            if max_minutes is not None and time.time() - start >= 60.0 * max_minutes:
                break
            t0 = time.time()
            terms = self.step()
            dt = time.time() - t0
            self.state["elapsed_s"] += dt
            if self.device.type != "cpu":
                self.state["gpu_s"] = self.state.get("gpu_s", 0.0) + dt
            window.append((terms, dt))
            step = self.state["step"]
            if step % self.tcfg["log_every"] == 0:
                mean = {k: float(np.mean([t[k] for t, _ in window])) for k in window[0][0]}
                sps = len(window) / sum(d for _, d in window)
                self.write_log({"kind": "train", "step": step, "stage": self.state["stage"],
                                "elapsed_s": round(self.state["elapsed_s"], 1), "steps_per_s": round(sps, 4),
                                "lr": self.optimizer.param_groups[0]["lr"], **mean})
                self.log(f"step {step} stage {self.state['stage']} loss {mean['loss']:.5f} "
                         f"({sps:.3f} steps/s, {self.state['elapsed_s'] / 3600:.2f} h)")
                window = []
            if step % self.tcfg["val_every"] == 0:
                self.validate()
            if time.time() - last_ckpt >= 60.0 * self.tcfg["checkpoint_minutes"]:
                self.save()
                last_ckpt = time.time()
        self.save()
        if self.prefetch is not None:
            self.prefetch.close()
            self.prefetch = None
        self.log(f"saved {self.ckpt} at step {self.state['step']}")


# ----------------------------------------------------------------------------------------------------------
# bench and export

def count_parameters(model):
    """(parameter count, bytes of the exported float32 model: parameters + BatchNorm running stats)."""
    n_params = sum(p.numel() for p in model.parameters())
    n_all = sum(t.numel() for name, t in model.state_dict().items() if not name.endswith("num_batches_tracked"))
    return n_params, 4 * n_all


def bench(cfg, datasets, steps, stage):
    """Times `steps` optimiser steps (after one warm-up step) of the given stage; prints one JSON line."""
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, tmp, {"train": datasets["train"]}, forced_stage=stage, log=lambda *_: None)
        t0 = time.time()
        trainer.next_batch()
        data_s = time.time() - t0
        trainer.step()
        t0 = time.time()
        for _ in range(steps):
            trainer.step()
        dt = (time.time() - t0) / steps
    n_params, n_bytes = count_parameters(trainer.model)
    result = {"config": cfg["name"], "stage": stage, "s_per_step": round(dt, 3), "steps_per_s": round(1 / dt, 4),
              "data_s_per_batch": round(data_s, 3), "parameters": n_params, "model_mb": round(n_bytes / 1e6, 2),
              "batch_size": cfg["train"]["batch_size"], "threads": torch.get_num_threads()}
    print(json.dumps(result), flush=True)
    return result


def widths(model_cfg):
    """The channel widths of a model config, in words (trained_on names the config a run was widened from)."""
    e, d = model_cfg["encoder_kwargs"], model_cfg["decoder_kwargs"]
    return (f"encoder {e['d_reduced']}/{e['d_transformer']}, decoder {d['dim_inp']}/{d['dim']}/"
            f"{d['hidden_dim']}")


def articulation_share(t):
    share = t["articulate"]
    return "one family of the train split's" if share is True else f"{share:g} of the training sequences"


def trained_on(cfg, state, weights="raw"):
    t = cfg["train"]
    return (f"synthquad train split (tools/synthquad, data seed {t['data_seed']}); recipe tools/train.py, "
            f"config {cfg['name']}: stage 1 (separate backward/forward) {min(state['step'], t['stage1_steps'])} "
            f"steps, stage 2 (end to end) {max(0, state['step'] - t['stage1_steps'])} steps, batch "
            f"{t['batch_size']}, {t['n_surface']}+{t['n_space']} queries/pair"
            + (f" + {t['n_handle_queries']} handle vertices (weight {t['w_handle']:g})" if t["n_handle_queries"] else "")
            + f", handles {t['release_handle_prob']:g} release set else random regions+patches"
            + (f", plus random articulation ({articulation_share(t)})" if t["articulate"] else "")
            + "".join(f", {name} at {factor:g}x the lr" for name, factor in (t["lr_mult"] or {}).items())
            + (f"; widened at step {state['widened_at']} from {state['widened_from']} (tools/widen.py)"
               if state.get("widened_at") is not None else "")
            + f"; {state['elapsed_s'] / 3600:.2f} h of training steps"
            + (f" ({state['gpu_s'] / 3600:.2f} h of them on a GPU, the rest on 2 CPU cores); " if state.get("gpu_s")
               else " on 2 CPU cores; ")
            + f"BatchNorm statistics recalibrated on {t['calib_pairs']} training pairs"
            + (f"; weights: moving average (decay {t['ema_decay']:g})" if weights == "ema" else ""))


def export(run_dir, out_path, train_dataset=None, model_factory=build_model):
    """Converts RUN_DIR/last.pt, BatchNorm statistics recalibrated, into an nsdp model file with
    tools/export_weights.py."""
    blob = load_checkpoint(Path(run_dir) / "last.pt")
    cfg = checkpoint_config(blob)
    model = model_factory(cfg)
    weights = load_weights(model, blob)
    if train_dataset is None:
        train_dataset = open_dataset("train", cfg["train"])
    n_cloud = cfg["model"]["encoder_kwargs"]["npoints_per_layer"][0]
    calibrate_batchnorm(model, calibration_batch(cfg["train"], n_cloud, train_dataset))
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = Path(tmp) / "model.pt"
        torch.save({"model_state_dict": model.state_dict()}, ckpt)
        config = Path(tmp) / "config.yaml"
        config.write_text(yaml.safe_dump({"model": cfg["model"]}))
        cmd = [sys.executable, str(TOOLS / "export_weights.py"), str(ckpt), "--config", str(config),
               "-o", str(out_path), "--trained-on", trained_on(cfg, blob["state"], weights)]
        subprocess.run(cmd, check=True)
    print(f"exported step {blob['state']['step']} of {run_dir} to {out_path}")


def summary(run_dir, every=1000):
    """Markdown: training state, the mean train loss near every `every` steps, and each validation's l2."""
    blob = load_checkpoint(Path(run_dir) / "last.pt")
    records = [json.loads(l) for l in (Path(run_dir) / "log.jsonl").read_text().splitlines() if l.strip()]
    records = [r for r in records if r["step"] <= blob["state"]["step"]]  # drop steps redone after a resume
    state = blob["state"]
    lines = [f"checkpoint `{Path(run_dir) / 'last.pt'}`: step {state['step']}, stage {state['stage']}, "
             f"{state['elapsed_s'] / 3600:.2f} h of training steps", ""]
    val_keys = ["s1_l2", "s2_l2", "s2_free_l2", "s1_canonical_l2", "s2_canonical_l2", "s1_handle_l2",
                "s2_handle_l2"]
    lines += ["| step | stage | train loss (mean of last 100 steps) | " + " | ".join(val_keys) + " |",
              "| --- " * (3 + len(val_keys)) + "|"]
    vals = {r["step"]: r for r in records if r["kind"] == "val"}
    trains = [r for r in records if r["kind"] == "train"]
    marks = sorted({s for s in vals if s % every == 0} | {max(vals)} if vals else set())
    for step in marks:
        near = [r["loss"] for r in trains if step - 100 < r["step"] <= step]
        loss = f"{np.mean(near):.5f}" if near else "-"
        lines.append(f"| {step} | {vals[step]['stage']} | {loss} | "
                     + " | ".join(f"{vals[step][k]:.5f}" if k in vals[step] else "-" for k in val_keys) + " |")
    if vals:
        v = vals[max(vals)]
        lines += ["", "no deformation (output = source) on the same pairs: "
                  + ", ".join(f"{k} {v[k.replace('_l2', '_identity_l2')]:.5f}" for k in val_keys[:3])]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------------------

def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", help="YAML/JSON config (tools/train_config/*.yaml); a resume uses the run's own")
    p.add_argument("--run-dir", help="output folder: last.pt, log.jsonl (resumed automatically)")
    p.add_argument("--max-minutes", type=float, help="stop (and checkpoint) after this many minutes")
    p.add_argument("--max-steps", type=int, help="stop (and checkpoint) at this total step count")
    p.add_argument("--stage", choices=["auto", "1", "2"], default="auto",
                   help="auto: stage 1 for train.stage1_steps steps, then stage 2; 1/2: force a stage")
    p.add_argument("--init-from", metavar="CKPT",
                   help="start a new --run-dir from another run's checkpoint (same weights, other config)")
    p.add_argument("--widen", action="store_true",
                   help="with --init-from: the config has more channels; start from the checkpoint's function "
                        "(tools/widen.py)")
    p.add_argument("--device", default="cpu", help="torch device to train on (cpu, cuda); default cpu")
    p.add_argument("--bench", type=int, metavar="STEPS", help="time STEPS steps of --config and exit")
    p.add_argument("--export", metavar="OUT", help="export --run-dir's last.pt to an nsdp model file and exit")
    p.add_argument("--summary", action="store_true", help="print --run-dir's progress as Markdown and exit")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    if args.summary:
        print(summary(args.run_dir))
        return
    if args.export:
        if not args.run_dir:
            raise SystemExit("--export needs --run-dir")
        export(args.run_dir, args.export)
        return
    ckpt = Path(args.run_dir) / "last.pt" if args.run_dir else None
    if args.config:
        cfg = load_config(args.config)
    elif ckpt is not None and ckpt.exists():
        cfg = checkpoint_config(load_checkpoint(ckpt))
    else:
        raise SystemExit("need --config (or a --run-dir holding last.pt)")
    torch.set_num_threads(cfg["train"]["threads"])
    forced = None if args.stage == "auto" else int(args.stage)
    if args.bench:
        bench(cfg, {"train": open_dataset("train", cfg["train"])}, args.bench, forced or 1)
        return
    if not args.run_dir:
        raise SystemExit("need --run-dir")
    if args.widen and not args.init_from:
        raise SystemExit("--widen needs --init-from")
    datasets = {s: open_dataset(s, cfg["train"]) for s in ["train", "s1", "s2"]}
    trainer = Trainer(cfg, args.run_dir, datasets, forced_stage=forced, log=lambda m: print(m, flush=True),
                      init_from=args.init_from, widen=args.widen, device=args.device)
    (Path(args.run_dir) / "config.json").write_text(json.dumps(cfg, indent=1))

    def request_stop(signum, _frame):
        print(f"signal {signum}: saving and stopping", flush=True)
        trainer.stop = True
    signal.signal(signal.SIGTERM, request_stop)
    signal.signal(signal.SIGINT, request_stop)
    trainer.run(max_minutes=args.max_minutes, max_steps=args.max_steps)


if __name__ == "__main__":
    main()
