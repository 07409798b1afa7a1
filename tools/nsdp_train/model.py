"""The model trained (the reference TD-Nets of tools/nsdp_ref with the training kNN), the end-to-end pass of
SPEC 2, and the recipe's losses (stage 1: the nets apart; stage 2: end to end)."""

import torch

from .config import net_config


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
    # In float32 under train.autocast too: autocast would run the product in bfloat16, whose 8 bits change
    # 40 % of the neighbour sets of a 1,616-point cloud (3 % of the neighbours) from those nsdp uses.
    with torch.autocast(queries.device.type, enabled=False):
        for start in range(0, queries.shape[1], 1024):
            q = queries[:, start:start + 1024]
            d = torch.baddbmm(p2, q, pt, alpha=-2.0).add_((q * q).sum(-1, keepdim=True))
            chunks.append(torch.topk(d, k, dim=-1, largest=False, sorted=True).indices)
    return torch.cat(chunks, dim=1)


@torch.no_grad()
def exact_topk_knn(queries, points, k):
    """The reference's distances ((dx*dx + dy*dy) + dz*dz) and torch.topk: the training kNN of steps
    0-5,924 of the default model (train.knn "exact"), kept so the recipe reproduces those steps."""
    from nsdp_ref.geometry import squared_distance
    queries, points = queries.detach().float(), points.detach().float()
    chunks = []
    for start in range(0, queries.shape[1], 1024):
        d = squared_distance(queries[:, start:start + 1024], points)
        chunks.append(torch.topk(d, k, dim=-1, largest=False, sorted=True).indices)
    return torch.cat(chunks, dim=1)


KNN = {"product": fast_knn, "exact": exact_topk_knn}


def knn_for(tcfg):
    """The training kNN that `train.knn` names."""
    try:
        return KNN[tcfg.get("knn", "product")]
    except KeyError:
        raise ValueError(f"train.knn must be one of {sorted(KNN)}, got {tcfg['knn']!r}") from None


def build_model(cfg):
    """The reference end-to-end model (tools/nsdp_ref) in the configuration of `cfg`, with the training kNN
    of `cfg` in this model only (nsdp_ref's own kNN stays the reference's for everything else)."""
    from nsdp_ref import NSDP, Config
    return NSDP(Config.from_dict(net_config(cfg)), knn=knn_for(cfg["train"]))


def forward_input(cloud_canonical, cloud_target, mask):
    """Encoder input of the forward net: [canonical cloud, target * mask, mask], 7 channels (SPEC 2)."""
    return torch.cat([cloud_canonical, cloud_target * mask, mask], dim=-1)


def end_to_end(model, batch):
    """SPEC 2 pipeline: (canonicalised queries, deformed queries) from the source cloud and handles."""
    n_cloud = batch["cloud_source"].shape[1]
    enc_b = model.model_canonicalize.encode(batch["cloud_source"])
    both = model.model_canonicalize.decode(enc_b, torch.cat([batch["cloud_source"], batch["query_source"]], 1))
    cloud_c, query_c = both[:, :n_cloud], both[:, n_cloud:]
    enc_f = model.model_deform.encode(forward_input(cloud_c, batch["cloud_target"], batch["cloud_mask"]))
    return query_c, model.model_deform.decode(enc_f, query_c)


def squared_error(pred, target, n_surface, n_handle=0, n_edge=0):
    """(surface, space, handle) mean squared distances: the L2 of the recipe. Rows are the n_surface
    surface samples, then the space samples, then n_edge rows of triangle corners (edge_error; not counted
    here), then the last n_handle rows (handle vertices)."""
    d = ((pred - target) ** 2).sum(-1)
    mean = lambda part: part.mean() if part.shape[1] else d.new_zeros(())
    end = d.shape[1] - n_handle
    return mean(d[:, :n_surface]), mean(d[:, n_surface:end - n_edge]), mean(d[:, end:])


def triangles(x, n_edge, n_handle=0):
    """The queried triangles' corners [B, T, 3, 3]: the n_edge rows before the last n_handle."""
    end = x.shape[1] - n_handle
    return x[:, end - n_edge:end].reshape(x.shape[0], -1, 3, 3)


def edge_error(pred, target, n_edge, n_handle=0):
    """Mean over the edges of the queried triangles of |(x_b - x_a) - (t_b - t_a)|^2: a smoothness term on
    the predicted surface (issue 25, item 3), zero for any rigid translation of a triangle's error."""
    if not n_edge:
        return pred.new_zeros(())
    p, t = triangles(pred, n_edge, n_handle), triangles(target, n_edge, n_handle)
    dp, dt = p - p.roll(1, dims=2), t - t.roll(1, dims=2)
    return ((dp - dt) ** 2).sum(-1).mean()


def normal_error(pred, target, n_edge, n_handle=0):
    """Mean over the queried triangles of 1 - n . n', their unit normals predicted and true: the roughness
    that FNC (SPEC 9: the mean |n . n'|) sees, as a training term (issue 25, item 3). Zero for a translated or
    uniformly scaled triangle; a degenerate one (zero area) counts as 1."""
    if not n_edge:
        return pred.new_zeros(())

    def unit_normals(x):
        x = triangles(x, n_edge, n_handle)
        n = torch.linalg.cross(x[:, :, 1] - x[:, :, 0], x[:, :, 2] - x[:, :, 0])
        return n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return (1.0 - (unit_normals(pred) * unit_normals(target)).sum(-1)).mean()


def smoothness(tcfg, pred, target, n_edge, n_handle):
    """The weighted edge and normal terms of the queried triangles: (loss, {name: term}) for those weighted."""
    loss, terms = pred.new_zeros(()), {}
    for name, fn in (("edge", edge_error), ("normal", normal_error)):
        w = tcfg.get(f"w_{name}", 0.0)
        if n_edge and w:
            terms[name] = fn(pred, target, n_edge, n_handle)
            loss = loss + w * terms[name]
    return loss, terms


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
    ne = batch.get("n_edge", 0)
    b_surf, b_space, _ = squared_error(canon, batch["query_canonical"], ns, nh, ne)
    f_surf, f_space, f_handle = squared_error(deformed, batch["query_target"], ns, nh, ne)
    smooth, smooth_terms = smoothness(tcfg, deformed, batch["query_target"], ne, nh)
    loss = weighted(tcfg, b_surf, b_space) + weighted(tcfg, f_surf, f_space, f_handle) + smooth
    terms = {"backward_surface": b_surf, "backward_space": b_space,
             "forward_surface": f_surf, "forward_space": f_space}
    if nh:
        terms["forward_handle"] = f_handle
    terms.update({f"forward_{name}": t for name, t in smooth_terms.items()})
    return loss, terms


def stage2_losses(model, batch, tcfg):
    """End-to-end fine-tuning, with the canonical pose kept as an auxiliary target."""
    ns, nh = batch["n_surface"], batch["n_handle"]
    ne = batch.get("n_edge", 0)
    query_c, query_t = end_to_end(model, batch)
    e_surf, e_space, e_handle = squared_error(query_t, batch["query_target"], ns, nh, ne)
    c_surf, c_space, _ = squared_error(query_c, batch["query_canonical"], ns, nh, ne)
    smooth, smooth_terms = smoothness(tcfg, query_t, batch["query_target"], ne, nh)
    loss = weighted(tcfg, e_surf, e_space, e_handle) + tcfg["w_canonical_stage2"] * weighted(tcfg, c_surf, c_space)
    loss = loss + smooth
    terms = {"e2e_surface": e_surf, "e2e_space": e_space,
             "canonical_surface": c_surf, "canonical_space": c_space}
    if nh:
        terms["e2e_handle"] = e_handle
    terms.update({f"e2e_{name}": t for name, t in smooth_terms.items()})
    return loss, terms


def losses(stage):
    """The loss function of a stage (1 or 2)."""
    return stage1_losses if stage == 1 else stage2_losses


def count_parameters(model):
    """(parameter count, bytes of the exported float32 model: parameters + BatchNorm running stats)."""
    n_params = sum(p.numel() for p in model.parameters())
    n_all = sum(t.numel() for name, t in model.state_dict().items() if not name.endswith("num_batches_tracked"))
    return n_params, 4 * n_all
