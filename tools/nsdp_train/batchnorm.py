"""BatchNorm between training (batch statistics of 4 animals) and nsdp (running statistics; SPEC 2)."""

import numpy as np
import torch

from .batching import collate
from .data import calibration_dataset
from .examples import make_example
from .model import end_to_end


def is_batchnorm(module):
    return isinstance(module, torch.nn.modules.batchnorm._BatchNorm)


def calibration_batch(tcfg, n_cloud, dataset):
    """A fixed batch of `calib_pairs` training pairs (training's handle mix; drawn from
    `data.calibration_dataset`), seeded apart from training; no handle queries, so the statistics are those of
    the queries nsdp decodes."""
    dataset = calibration_dataset(dataset, tcfg)
    tcfg = dict(tcfg, n_handle_queries=0, n_edge_faces=0)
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
    bns = [m for m in model.modules() if is_batchnorm(m)]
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


def set_train_mode(model, freeze_bn):
    """Training mode; with `freeze_bn` every BatchNorm normalises with its running statistics, as at
    inference (SPEC section 2), so the loss is that of the function nsdp will run."""
    model.train()
    if freeze_bn:
        for m in model.modules():
            if is_batchnorm(m):
                m.eval()
