"""Function-preserving widening of a trained checkpoint: its weights in a model config with more channels.

A wider model starts from the trained one and computes the same function until training moves it. Every
tensor of the wider model takes the trained tensor in its leading corner; new channels keep the wider model's
fresh initialisation, except in one block per weight: the columns of new input channels are zero in the rows
of old output channels. So an old channel depends on old channels only, in every layer. That holds through the
whole TD-Net because everything between two linear layers acts per channel (ReLU, BatchNorm, the residual
sums, the per-channel softmax and sum of vector attention, the max over points), and the tensors joined along
the token axis (the decoder's global token) do not mix channels either. The output (3 channels) is unchanged.

New channels are not zero (their producing rows are random), so the zero block gets a gradient from the first
step and the new channels start to contribute (as in Net2Net's wider-net construction, with zero outgoing
weights in place of split copies). Used by `tools/train.py --init-from CKPT --widen`.
"""

import torch


def corner(tensor):
    """The index of `tensor`'s extent in the leading corner of a tensor at least as large."""
    return tuple(slice(0, s) for s in tensor.shape)


def widen_tensor(old, fresh):
    """`old` in the leading corner of `fresh` (same rank, no smaller along any axis); for a weight ([out, in]
    or a Conv1d's [out, in, 1]) the new input columns of the old output rows become zero."""
    if old.dim() != fresh.dim() or any(o > n for o, n in zip(old.shape, fresh.shape)):
        raise ValueError(f"cannot widen shape {list(old.shape)} to {list(fresh.shape)}")
    out = fresh.detach().clone()
    out[corner(old)] = old
    if old.dim() >= 2:
        out[:old.shape[0], old.shape[1]:] = 0
    return out


def widen_state(old, fresh):
    """widen_tensor over two state dicts with the same names; a name in only one of them is an error."""
    missing, extra = sorted(set(fresh) - set(old)), sorted(set(old) - set(fresh))
    if missing or extra:
        raise ValueError(f"the two models differ in more than widths: only the wider has {missing[:3]}, "
                         f"only the trained has {extra[:3]}")
    widened = {}
    for name, tensor in fresh.items():
        try:
            widened[name] = widen_tensor(old[name], tensor)
        except ValueError as e:
            raise ValueError(f"{name}: {e}") from None
    return widened


def pad_to(tensor, shape, fill):
    out = torch.full(shape, fill, dtype=tensor.dtype)
    out[corner(tensor)] = tensor
    return out


def widen_adam_state(old_state, params):
    """An Adam state_dict of the trained model, re-shaped for the wider model's parameters (in
    model.parameters() order, the order Adam numbers them): the first moment of a new entry is zero; its
    second moment is the mean of the old entries' of that tensor, so that the first updates of the new
    weights are about the size of the old ones' instead of the lr-sized steps of an empty second moment.
    Adam numbers parameters group after group, so only a state of one group (no `lr_mult`) is in that order."""
    if len(old_state["param_groups"]) != 1:
        raise ValueError("its optimiser groups parameters by lr_mult; widen a checkpoint saved without lr_mult")
    state = {}
    for index, moments in old_state["state"].items():
        shape = params[int(index)].shape
        state[index] = {
            **moments,
            "exp_avg": pad_to(moments["exp_avg"], shape, 0.0),
            "exp_avg_sq": pad_to(moments["exp_avg_sq"], shape, moments["exp_avg_sq"].mean().item()),
        }
    return {"state": state, "param_groups": old_state["param_groups"]}


def widen_checkpoint(blob, model):
    """A checkpoint (tools/train.py's dict) of a narrower model, re-shaped for `model`: weights and buffers
    by widen_state, the moving average the same way (its new entries start at the widened weights), and the
    optimiser moments by widen_adam_state. Raises ValueError where the configs differ in more than widths."""
    weights = widen_state(blob["model_state_dict"], model.state_dict())
    out = dict(blob, model_state_dict=weights)
    if "ema" in blob:
        out["ema"] = widen_state(blob["ema"], {name: weights[name] for name in blob["ema"]})
    out["optimizer"] = widen_adam_state(blob["optimizer"], list(model.parameters()))
    return out
