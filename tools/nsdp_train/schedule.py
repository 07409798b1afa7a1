"""Where a step is in the recipe: its stage, its learning rate, and the optimiser that applies it."""

import torch


def stage_for(step, forced, tcfg):
    """1 (the nets apart) before `stage1_steps`, then 2 (end to end); `forced` (1 or 2) overrides."""
    if forced in (1, 2):
        return forced
    return 1 if step < tcfg["stage1_steps"] else 2


def lr_restarts(tcfg):
    """`lr_restart` as a list of (step, lr) in step order; one [step, lr] pair is a list of one."""
    value = tcfg["lr_restart"] or []
    if len(value) == 2 and not isinstance(value[0], (list, tuple)):
        value = [value]
    return sorted((int(step), float(lr)) for step, lr in value)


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


def set_lr(optimizer, lr):
    for g in optimizer.param_groups:
        g["lr"] = lr * g.get("lr_mult", 1.0)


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
