"""The blocks of SPEC section 2: PTB, PAB, ElementwiseMLP, the cross-attention block and Res-FC.

Features are channels-last, [B, N, C]; neighbourhoods [B, N, k, C]. Blocks receive their neighbour indices
(computed by the caller with `geometry`), so each block is only the equation of the SPEC. Attribute names are
the release's state_dict names.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from .geometry import gather_points


def mlp2(d_in: int, d_out: int) -> nn.Sequential:
    """`Sequential(Linear, ReLU, Linear)`: mlp2(x) = L2(relu(L1(x)))."""
    return nn.Sequential(nn.Linear(d_in, d_out), nn.ReLU(), nn.Linear(d_out, d_out))


def batch_norm(bn: nn.BatchNorm1d, x: torch.Tensor) -> torch.Tensor:
    """BatchNorm1d over the channels of channels-last x [B, N, C]."""
    return bn(x.transpose(1, 2)).transpose(1, 2)


def pointwise_conv(conv: nn.Conv1d, x: torch.Tensor) -> torch.Tensor:
    """A kernel-size-1 Conv1d is a linear layer on channels-last x."""
    return F.linear(x, conv.weight[..., 0], conv.bias)


def attend(logits: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """Vector attention: Σ_j softmax_j(logits) ⊙ values, softmax over the neighbour axis per channel."""
    return torch.sum(torch.softmax(logits, dim=-2) * values, dim=-2)


class TransformerBlock(nn.Module):
    """PTB: vector self-attention over the k nearest points, residual, BatchNorm.

    pos_only (the backward network's first block, which has no input features) attends with fc_gamma(δ) over
    the values δ and has no residual; w_qs/w_ks/w_vs exist (the release creates them) but are unused.
    """

    def __init__(self, d: int, pos_only: bool = False):
        super().__init__()
        self.pos_only = pos_only
        self.bn = nn.BatchNorm1d(d)
        self.fc_delta = mlp2(3, d)
        self.fc_gamma = mlp2(d, d)
        self.w_qs = nn.Linear(d, d, bias=False)
        self.w_ks = nn.Linear(d, d, bias=False)
        self.w_vs = nn.Linear(d, d, bias=False)

    def forward(
        self, xyz: torch.Tensor, features: torch.Tensor | None, neighbours: torch.Tensor | None
    ) -> torch.Tensor:
        """xyz [B, N, 3], features [B, N, d] (None when pos_only), neighbours [B, N, k] -> [B, N, d].

        neighbours None is full self-attention (every point, in index order, is every point's neighbour): the
        same values as neighbours = arange(N) for every point, by broadcasting instead of gathering N² rows,
        which under autocast trains a 256-point block in ~60 % of the time (the gradients then sum in another
        order: equal up to rounding)."""

        def neighbourhood(t: torch.Tensor) -> torch.Tensor:
            return t[:, None, :, :] if neighbours is None else gather_points(t, neighbours)

        delta = self.fc_delta(xyz[:, :, None, :] - neighbourhood(xyz))
        if self.pos_only:
            return batch_norm(self.bn, attend(self.fc_gamma(delta), delta))
        q = self.w_qs(features)
        k = neighbourhood(self.w_ks(features))
        v = neighbourhood(self.w_vs(features))
        attention = self.fc_gamma(q[:, :, None, :] - k + delta)
        return batch_norm(self.bn, features + attend(attention, v + delta))


class ElementwiseMLP(nn.Module):
    """ElementwiseMLP(x) = bn3(x + relu(bn2(conv2(relu(bn1(conv1(x)))))))."""

    def __init__(self, d: int):
        super().__init__()
        self.conv1 = nn.Conv1d(d, d, 1)
        self.bn1 = nn.BatchNorm1d(d)
        self.conv2 = nn.Conv1d(d, d, 1)
        self.bn2 = nn.BatchNorm1d(d)
        self.bn3 = nn.BatchNorm1d(d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = torch.relu(batch_norm(self.bn1, pointwise_conv(self.conv1, x)))
        h = torch.relu(batch_norm(self.bn2, pointwise_conv(self.conv2, h)))
        return batch_norm(self.bn3, x + h)


class TransformerSetAbstraction(nn.Module):
    """PAB: two rounds of vector attention from FPS centres to their k nearest points (SPEC section 2)."""

    def __init__(self, d: int):
        super().__init__()
        self.bnorm0 = nn.BatchNorm1d(d)
        self.bnorm1 = nn.BatchNorm1d(d)
        self.bnorm2 = nn.BatchNorm1d(d)
        self.bn1 = nn.BatchNorm1d(d)
        self.conv1 = nn.Conv1d(d, d, 1)
        self.conv2 = nn.Conv1d(d, d, 1)
        self.fc_delta1 = mlp2(3, d)
        self.fc_gamma1 = mlp2(d, d)
        self.fc_gamma2 = mlp2(d, d)
        self.w_qs = nn.Linear(d, d, bias=False)
        self.w_ks = nn.Linear(d, d, bias=False)
        self.w_vs = nn.Linear(d, d, bias=False)
        self.w_qs2 = nn.Linear(d, d, bias=False)
        self.w_ks2 = nn.Linear(d, d, bias=False)
        self.w_vs2 = nn.Linear(d, d, bias=False)

    def forward(
        self, xyz: torch.Tensor, features: torch.Tensor, centres: torch.Tensor, neighbours: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """xyz [B, N, 3], features [B, N, d], centres [B, M], neighbours [B, M, k] -> (xyz_c, features [B, M, d])."""
        centre_xyz = gather_points(xyz, centres)
        centre_features = gather_points(features, centres)
        neighbour_features = gather_points(features, neighbours)
        # Neighbour minus centre: the opposite sign of the PTB.
        delta = self.fc_delta1(gather_points(xyz, neighbours) - centre_xyz[:, :, None, :])

        q = self.w_qs(centre_features)[:, :, None, :]
        attention = self.fc_gamma1(q - self.w_ks(neighbour_features) + delta)
        r1 = attend(attention, self.w_vs(neighbour_features) + delta)
        h = torch.relu(batch_norm(self.bn1, pointwise_conv(self.conv1, r1)))
        r1 = batch_norm(self.bnorm0, r1 + pointwise_conv(self.conv2, h))

        q2 = self.w_qs2(r1)[:, :, None, :]
        attention2 = self.fc_gamma2(q2 - self.w_ks2(neighbour_features) + delta)
        r2 = attend(attention2, self.w_vs2(neighbour_features) + delta)
        out = batch_norm(self.bnorm2, batch_norm(self.bnorm1, r1 + r2) + centre_features)
        return centre_xyz, out


class TransitionDown(nn.Module):
    """`transition_downs.t`: the release wraps the PAB as `.sa`."""

    def __init__(self, d: int):
        super().__init__()
        self.sa = TransformerSetAbstraction(d)

    def forward(self, xyz, features, centres, neighbours):
        return self.sa(xyz, features, centres, neighbours)


class CrossTransformerBlock(nn.Module):
    """`decoder.ct1`: a query point attends to its nneigh nearest anchors plus one global token.

    The attention query is w_qs of the global code (not a per-query code); the global token has δ = 0.
    """

    def __init__(self, dim_inp: int, dim: int):
        super().__init__()
        self.fc_delta = mlp2(3, dim)
        self.fc_gamma = mlp2(dim, dim)
        self.w_k_global = nn.Linear(dim_inp, dim, bias=False)
        self.w_v_global = nn.Linear(dim_inp, dim, bias=False)
        self.w_qs = nn.Linear(dim_inp, dim, bias=False)
        self.w_ks = nn.Linear(dim_inp, dim, bias=False)
        self.w_vs = nn.Linear(dim_inp, dim, bias=False)

    def forward(
        self,
        queries: torch.Tensor,
        anchors: torch.Tensor,
        local: torch.Tensor,
        global_: torch.Tensor,
        neighbours: torch.Tensor,
    ) -> torch.Tensor:
        """queries [B, Q, 3], anchors [B, A, 3], local [B, A, d], global_ [B, d], neighbours [B, Q, k] -> [B, Q, dim]."""
        batch, nq, k = neighbours.shape
        delta = self.fc_delta(queries[:, :, None, :] - gather_points(anchors, neighbours))
        keys = gather_points(self.w_ks(local), neighbours)
        values = gather_points(self.w_vs(local), neighbours)
        global_key = self.w_k_global(global_)[:, None, None, :].expand(batch, nq, 1, -1)
        global_value = self.w_v_global(global_)[:, None, None, :].expand(batch, nq, 1, -1)
        query = self.w_qs(global_)[:, None, None, :]

        delta = torch.cat([delta, torch.zeros_like(global_key)], dim=2)
        keys = torch.cat([keys, global_key], dim=2)
        values = torch.cat([values, global_value], dim=2)
        return attend(self.fc_gamma(query - keys + delta), values + delta)


class ResnetBlockFC(nn.Module):
    """ResnetBlockFC(x) = x + fc_1(relu(fc_0(relu(x))))."""

    def __init__(self, d: int):
        super().__init__()
        self.fc_0 = nn.Linear(d, d)
        self.fc_1 = nn.Linear(d, d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.fc_1(torch.relu(self.fc_0(torch.relu(x))))
