"""Training on several processes through `torchrun` (DistributedDataParallel; docs/MODEL.md "The paper's data
path"): which process this is, its share of each batch, and the few things the processes must agree on.

`torchrun --nproc_per_node N tools/train.py ...` starts N copies; each sees WORLD_SIZE, RANK and LOCAL_RANK.
Every rank holds the same weights (DDP broadcasts rank 0's at the start, averages the gradients of every step
and broadcasts rank 0's BatchNorm buffers before each forward pass). Batch k of the run is `batch_size`
examples, example i drawn from the seed [seed, 2, k, i] alone, and rank r makes examples r*b .. (r+1)*b - 1
(b = batch_size / N): the ranks share out one global batch, whatever N is, and a resume redraws exactly the
batches it would have drawn. Only rank 0 writes last.pt, best.pt, log.jsonl and config.json and validates.
"""

import hashlib
import os

import numpy as np
import torch

from .batching import collate_arrays
from .examples import make_example


def world_from_env():
    """(rank, local rank, world size) that torchrun set, or None for a plain single-process run."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return None
    return int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0")), world


class Distributed:
    """This process's place in a torchrun job; `init` joins the process group (NCCL on CUDA, gloo on CPU)."""

    def __init__(self, rank, local_rank, world, device):
        self.rank, self.local_rank, self.world = rank, local_rank, world
        self.device = device
        self.is_main = rank == 0

    @classmethod
    def init(cls, device="cpu"):
        """Joins the job torchrun started, or returns None outside one. `device` "cuda" becomes this rank's
        GPU (cuda:LOCAL_RANK)."""
        found = world_from_env()
        if found is None:
            return None
        rank, local_rank, world = found
        import torch.distributed as dist
        if torch.device(device).type == "cuda":
            torch.cuda.set_device(local_rank)
            device = f"cuda:{local_rank}"
            backend = "nccl"
        else:
            backend = "gloo"
        if not dist.is_initialized():
            dist.init_process_group(backend)
        return cls(rank, local_rank, world, device)

    def share(self, batch_size):
        """This rank's examples of a global batch of `batch_size`: (first index, count)."""
        if batch_size % self.world:
            raise SystemExit(f"train.batch_size {batch_size} does not split evenly over {self.world} processes")
        per = batch_size // self.world
        return self.rank * per, per

    def agree(self, flag):
        """True on every rank when `flag` is True on any (stop signals, time limits): the ranks stop together."""
        import torch.distributed as dist
        t = torch.tensor([1.0 if flag else 0.0], device=self.device)
        dist.all_reduce(t, op=dist.ReduceOp.MAX)
        return bool(t.item() > 0)

    def mean(self, terms):
        """The mean over ranks of a dict of floats (the loss terms a step logs)."""
        import torch.distributed as dist
        keys = sorted(terms)
        t = torch.tensor([terms[k] for k in keys], dtype=torch.float64, device=self.device)
        dist.all_reduce(t)
        return {k: float(v) / self.world for k, v in zip(keys, t.tolist())}

    def barrier(self):
        import torch.distributed as dist
        dist.barrier()

    def digests(self, tensors):
        """Every rank's SHA-256 of `tensors` ({name: tensor}), gathered in rank order: equal when the ranks agree.
        (BatchNorm's running statistics are left out by the caller: each rank updates them with its own share
        of the batch, and rank 0's replace them before every step.)"""
        import torch.distributed as dist
        h = hashlib.sha256()
        for name, t in sorted(tensors.items()):
            h.update(name.encode())
            h.update(t.detach().cpu().contiguous().numpy().tobytes())
        mine = torch.tensor(list(h.digest()), dtype=torch.uint8, device=self.device)
        gathered = [torch.empty_like(mine) for _ in range(self.world)]
        dist.all_gather(gathered, mine)
        return [bytes(g.cpu().tolist()).hex() for g in gathered]

    def close(self):
        import torch.distributed as dist
        if dist.is_initialized():
            dist.destroy_process_group()


def shard_arrays_for_step(dataset, tcfg, n_cloud, step, first, count):
    """Examples first .. first + count - 1 of global batch `step` (module docstring), collated (numpy)."""
    examples = []
    for i in range(first, first + count):
        rng = np.random.default_rng([tcfg["seed"], 2, step, i])
        examples.append(make_example(dataset.sample_pair(rng), rng, tcfg, n_cloud))
    return collate_arrays(examples, np.random.default_rng([tcfg["seed"], 3, step, first]))


class StepLoss(torch.nn.Module):
    """The loss of a step as a module's forward pass, so DistributedDataParallel sees (and syncs) it."""

    def __init__(self, model):
        super().__init__()
        self.model = model

    def forward(self, loss_fn, batch, tcfg):
        return loss_fn(self.model, batch, tcfg)


def wrap(model, dist_info):
    """`model` inside DistributedDataParallel (for this rank's device), called through StepLoss. Some weights
    get no gradient in either stage (the backward encoder's first block, pos_only, never calls the q/k/v
    projections the release creates for it; nsdp_ref.layers.TransformerBlock), so DDP looks for unused
    parameters each step."""
    from torch.nn.parallel import DistributedDataParallel
    ids = [dist_info.local_rank] if torch.device(dist_info.device).type == "cuda" else None
    return DistributedDataParallel(StepLoss(model), device_ids=ids, find_unused_parameters=True)
