"""Each block of SPEC section 2 against a hand-written float64 loop over points and neighbours."""

import math

import pytest

torch = pytest.importorskip("torch")
np = pytest.importorskip("numpy")

from export_weights import random_state  # noqa: E402
from nsdp_ref import NSDP, SMALL, TDNet  # noqa: E402
from nsdp_ref.layers import (  # noqa: E402
    CrossTransformerBlock, ElementwiseMLP, ResnetBlockFC, TransformerBlock, TransformerSetAbstraction,
)

TOL = 1e-5


def randomise(module, seed):
    """Weights and non-trivial BatchNorm statistics (eval mode)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in list(module.named_parameters()) + list(module.named_buffers()):
            if name.endswith("num_batches_tracked"):
                continue
            r = torch.rand(p.shape, generator=g)
            if name.endswith("running_var"):
                p.copy_(0.5 + r)
            elif name.endswith("running_mean"):
                p.copy_(0.4 * r - 0.2)
            else:
                p.copy_(2 * r - 1)
    return module.eval()


def P(module, name):
    return module.get_parameter(name).detach().double().numpy() if "running" not in name else \
        module.get_buffer(name).detach().double().numpy()


def lin(m, prefix, x, bias=True):
    w = P(m, f"{prefix}.weight")
    w = w[..., 0] if w.ndim == 3 else w
    return x @ w.T + (P(m, f"{prefix}.bias") if bias else 0.0)


def mlp2(m, prefix, x):
    return lin(m, f"{prefix}.2", np.maximum(lin(m, f"{prefix}.0", x), 0.0))


def bn(m, prefix, x):
    mean, var = P(m, f"{prefix}.running_mean"), P(m, f"{prefix}.running_var")
    return (x - mean) / np.sqrt(var + 1e-5) * P(m, f"{prefix}.weight") + P(m, f"{prefix}.bias")


def softmax_cols(a):
    """softmax over rows (the neighbour axis), separately per column (channel)."""
    e = np.exp(a - a.max(axis=0))
    return e / e.sum(axis=0)


def relu(x):
    return np.maximum(x, 0.0)


def close(got, want):
    err = np.abs(got.detach().double().numpy() - want).max()
    assert err < TOL, err


def data(seed, n, d):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(1, n, 3, generator=g) - 0.5, torch.randn(1, n, d, generator=g)


NEIGHBOURS = torch.tensor([[[0, 1, 2], [1, 0, 3], [2, 4, 0], [3, 1, 4], [4, 2, 3]]])


def test_ptb_matches_hand_computation():
    m = randomise(TransformerBlock(4), 1)
    xyz, f = data(2, 5, 4)
    x, fe = xyz[0].double().numpy(), f[0].double().numpy()
    want = []
    for i, nbrs in enumerate(NEIGHBOURS[0].tolist()):
        q = lin(m, "w_qs", fe[i], bias=False)
        a, v = [], []
        for j in nbrs:
            delta = mlp2(m, "fc_delta", x[i] - x[j])
            a.append(mlp2(m, "fc_gamma", q - lin(m, "w_ks", fe[j], bias=False) + delta))
            v.append(lin(m, "w_vs", fe[j], bias=False) + delta)
        want.append(fe[i] + (softmax_cols(np.array(a)) * np.array(v)).sum(0))
    close(m(xyz, f, NEIGHBOURS)[0], bn(m, "bn", np.array(want)))


def test_pos_only_ptb_attends_over_relative_positions_without_residual():
    m = randomise(TransformerBlock(4, pos_only=True), 3)
    xyz, _ = data(4, 5, 4)
    x = xyz[0].double().numpy()
    want = []
    for i, nbrs in enumerate(NEIGHBOURS[0].tolist()):
        deltas = np.array([mlp2(m, "fc_delta", x[i] - x[j]) for j in nbrs])
        a = np.array([mlp2(m, "fc_gamma", d) for d in deltas])
        want.append((softmax_cols(a) * deltas).sum(0))
    close(m(xyz, None, NEIGHBOURS)[0], bn(m, "bn", np.array(want)))


def test_elementwise_mlp_matches_hand_computation():
    m = randomise(ElementwiseMLP(4), 5)
    _, f = data(6, 5, 4)
    x = f[0].double().numpy()
    h = relu(bn(m, "bn2", lin(m, "conv2", relu(bn(m, "bn1", lin(m, "conv1", x))))))
    close(m(f)[0], bn(m, "bn3", x + h))


def test_pab_matches_hand_computation():
    m = randomise(TransformerSetAbstraction(4), 7)
    xyz, f = data(8, 5, 4)
    x, fe = xyz[0].double().numpy(), f[0].double().numpy()
    centres = torch.tensor([[0, 3]])
    neighbours = torch.tensor([[[0, 1, 2, 4], [3, 4, 1, 0]]])
    want_xyz, want = [], []
    for c, nbrs in zip(centres[0].tolist(), neighbours[0].tolist()):
        deltas = [mlp2(m, "fc_delta1", x[j] - x[c]) for j in nbrs]  # neighbour minus centre
        q = lin(m, "w_qs", fe[c], bias=False)
        a = np.array([mlp2(m, "fc_gamma1", q - lin(m, "w_ks", fe[j], bias=False) + d) for j, d in zip(nbrs, deltas)])
        v = np.array([lin(m, "w_vs", fe[j], bias=False) + d for j, d in zip(nbrs, deltas)])
        r1 = (softmax_cols(a) * v).sum(0)
        r1 = bn(m, "bnorm0", r1 + lin(m, "conv2", relu(bn(m, "bn1", lin(m, "conv1", r1)))))
        q2 = lin(m, "w_qs2", r1, bias=False)
        a2 = np.array([mlp2(m, "fc_gamma2", q2 - lin(m, "w_ks2", fe[j], bias=False) + d)
                       for j, d in zip(nbrs, deltas)])
        v2 = np.array([lin(m, "w_vs2", fe[j], bias=False) + d for j, d in zip(nbrs, deltas)])
        r2 = (softmax_cols(a2) * v2).sum(0)
        want.append(bn(m, "bnorm2", bn(m, "bnorm1", r1 + r2) + fe[c]))
        want_xyz.append(x[c])
    got_xyz, got = m(xyz, f, centres, neighbours)
    close(got_xyz[0], np.array(want_xyz))
    close(got[0], np.array(want))


def test_cross_attention_uses_global_query_and_a_global_token_with_zero_delta():
    m = randomise(CrossTransformerBlock(5, 4), 9)
    g = torch.Generator().manual_seed(10)
    anchors, local = torch.rand(1, 6, 3, generator=g), torch.randn(1, 6, 5, generator=g)
    glob, queries = torch.randn(1, 5, generator=g), torch.rand(1, 2, 3, generator=g)
    neighbours = torch.tensor([[[0, 2, 5], [4, 1, 3]]])
    c, z, zg, qs = (t[0].double().numpy() for t in (anchors, local, glob, queries))
    zg = glob[0].double().numpy()
    query = lin(m, "w_qs", zg, bias=False)
    want = []
    for qi, nbrs in enumerate(neighbours[0].tolist()):
        a, v = [], []
        for j in nbrs:
            d = mlp2(m, "fc_delta", qs[qi] - c[j])
            a.append(mlp2(m, "fc_gamma", query - lin(m, "w_ks", z[j], bias=False) + d))
            v.append(lin(m, "w_vs", z[j], bias=False) + d)
        a.append(mlp2(m, "fc_gamma", query - lin(m, "w_k_global", zg, bias=False)))
        v.append(lin(m, "w_v_global", zg, bias=False))
        want.append((softmax_cols(np.array(a)) * np.array(v)).sum(0))
    close(m(queries, anchors, local, glob, neighbours)[0], np.array(want))


def test_resnet_block_fc_matches_hand_computation():
    m = randomise(ResnetBlockFC(4), 11)
    x = torch.randn(1, 3, 4, generator=torch.Generator().manual_seed(12))
    xn = x[0].double().numpy()
    close(m(x)[0], xn + lin(m, "fc_1", relu(lin(m, "fc_0", relu(xn)))))


def test_softmax_is_unscaled():
    # Guard for a fact settled against release-small: no 1/sqrt(d) inside the softmax.
    m = randomise(TransformerBlock(4, pos_only=True), 13)
    xyz, _ = data(14, 5, 4)
    with torch.no_grad():
        delta = m.fc_delta(xyz[:, :, None, :] - xyz[0][NEIGHBOURS[0]][None])
        manual = torch.sum(torch.softmax(m.fc_gamma(delta), dim=-2) * delta, dim=-2)
        scaled = torch.sum(torch.softmax(m.fc_gamma(delta) / math.sqrt(4), dim=-2) * delta, dim=-2)
        out = m(xyz, None, NEIGHBOURS)
    ref = m.bn(manual.transpose(1, 2)).transpose(1, 2)
    assert torch.allclose(out, ref, atol=1e-6)
    assert not torch.allclose(out, m.bn(scaled.transpose(1, 2)).transpose(1, 2), atol=1e-4)


def small_model(seed):
    model = NSDP(SMALL)
    model.load_state_dict(random_state(SMALL, seed, portable=False))
    return model.eval()


def small_inputs(batch, seed=0):
    g = torch.Generator().manual_seed(seed)
    cloud = torch.randn(batch, 600, 3, generator=g) * 0.3
    mask = (cloud[..., 1] < -0.3).float()
    target = (cloud + 0.05) * mask[..., None]
    queries = torch.randn(batch, 50, 3, generator=g) * 0.3
    return cloud, target, mask, queries


def test_nsdp_batch_equals_per_sample():
    model = small_model(15)
    cloud, target, mask, queries = small_inputs(2)
    with torch.no_grad():
        both = model(cloud, target, mask, queries)
        for b in range(2):
            one = model(cloud[b:b + 1], target[b:b + 1], mask[b:b + 1], queries[b:b + 1])
            assert torch.allclose(both[b], one[0], atol=1e-5)


def test_nsdp_is_differentiable_in_weights_and_queries():
    model = small_model(16).train()
    cloud, target, mask, queries = small_inputs(2, seed=1)
    queries.requires_grad_(True)
    model(cloud, target, mask, queries).square().mean().backward()
    assert queries.grad is not None and queries.grad.abs().sum() > 0
    for name in ["model_canonicalize.encoder.transformer_begin.fc_delta.0.weight",
                 "model_deform.encoder.enc_sdf.weight", "model_deform.decoder.fc_out.bias",
                 "model_canonicalize.encoder.transition_downs.1.sa.w_qs2.weight"]:
        grad = model.get_parameter(name).grad
        assert grad is not None and grad.abs().sum() > 0, name


def test_tdnet_encoding_shapes_and_channel_check():
    net = randomise(TDNet(SMALL, deform=True), 17)
    cloud = torch.randn(1, 300, 7)
    enc = net.encode(cloud)
    assert enc.anchors.shape == (1, 32, 3) and enc.local.shape == (1, 32, 64) and enc.global_.shape == (1, 64)
    assert net.decode(enc, torch.randn(1, 9, 3)).shape == (1, 9, 3)
    with pytest.raises(ValueError):
        net.encode(torch.randn(1, 300, 3))


def test_equal_widths_have_no_fc1_and_still_run():
    from nsdp_ref import Config, DecoderConfig, EncoderConfig
    config = Config(EncoderConfig((200, 50, 12), 8, 6, 1, 16, 16, False), DecoderConfig(16, 12, 4, 8, 2, 3))
    model = NSDP(config).eval()
    assert not hasattr(model.model_deform.encoder, "fc1")
    assert not any(".fc1." in k for k in model.state_dict())
    cloud, target, mask, queries = small_inputs(1, seed=2)
    trace = {}
    with torch.no_grad():
        out = model(cloud[:, :200], target[:, :200], mask[:, :200], queries, trace)
    assert out.shape == (1, 50, 3) and "backward.stage.fc1" not in trace
    assert trace["forward.knn.final_transformers.0"].shape == (1, 12, 12)
    assert trace["backward.knn.transition_downs.1"].shape == (1, 12, 8)


def test_full_attention_without_neighbour_lists_is_attention_to_every_point():
    """neighbours None (full self-attention) broadcasts the points instead of gathering N² rows: the same
    outputs, bit for bit, as neighbours = arange(N) for every point, and the same gradients up to rounding."""
    m = randomise(TransformerBlock(4), 21)
    xyz, f = data(2, 6, 4)
    everyone = torch.arange(6).expand(1, 6, -1)
    f1, f2 = f.clone().requires_grad_(), f.clone().requires_grad_()
    gathered, broadcast = m(xyz, f1, everyone), m(xyz, f2, None)
    assert torch.equal(gathered, broadcast)
    gathered.square().sum().backward()
    broadcast.square().sum().backward()
    assert torch.allclose(f1.grad, f2.grad, rtol=1e-5, atol=1e-6)
    p = randomise(TransformerBlock(4, pos_only=True), 22)
    assert torch.equal(p(xyz, None, everyone), p(xyz, None, None))
