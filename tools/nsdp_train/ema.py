"""The moving average of the weights (`train.ema_decay`): what validation, selection and export evaluate."""

import contextlib

import torch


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
