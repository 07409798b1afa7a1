"""TD-Net (encoder + decoder) and the end-to-end NSDP model of SPEC section 2.

`trace`, where a method takes one, is an optional dict that receives every intermediate tensor under the
golden-file names of tests/golden/README.md (without the `backward.`/`forward.` prefix).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import torch
from torch import nn

from .config import Config, DecoderConfig, EncoderConfig
from . import geometry
from .geometry import farthest_point_sampling, gather_points
from .layers import CrossTransformerBlock, ElementwiseMLP, ResnetBlockFC, TransformerBlock, TransitionDown, mlp2

Knn = Callable[[torch.Tensor, torch.Tensor, int], torch.Tensor]
"""(queries [B, Q, 3], points [B, N, 3], k) -> indices [B, Q, k] of the k nearest points, nearest first."""

HANDLE_CHANNELS = 4
"""The forward network's extra input channels per point: handle target xyz (masked) and the 0/1 mask."""


class Encoding(NamedTuple):
    """What a TD-Net encoder produces: anchors [B, A, 3], local codes [B, A, d], global code [B, d]."""

    anchors: torch.Tensor
    local: torch.Tensor
    global_: torch.Tensor


def _record(trace: dict | None, name: str, value: torch.Tensor) -> None:
    if trace is not None:
        trace[name] = value.detach().clone()


class PointTransformerEncoder(nn.Module):
    """`encoder`: PTB, then per stage PAB / ElementwiseMLP / PTB (/ fc1) / ElementwiseMLP, then final PTBs."""

    def __init__(self, cfg: EncoderConfig, deform: bool, knn: Knn | None = None):
        super().__init__()
        self.cfg = cfg
        self.deform = deform
        self.knn = knn or geometry.knn
        d, r = cfg.d_transformer, cfg.d_reduced
        self.fc_middle = mlp2(d, d)
        if deform:
            self.enc_sdf = nn.Linear(HANDLE_CHANNELS, r)
        self.transformer_begin = TransformerBlock(r, pos_only=not deform)
        widths = [cfg.stage_width(t) for t in range(cfg.nstages)]
        self.transition_downs = nn.ModuleList(TransitionDown(w) for w in widths)
        self.transformer_downs = nn.ModuleList(TransformerBlock(w) for w in widths)
        self.elementwise = nn.ModuleList(ElementwiseMLP(d) for _ in widths)
        self.elementwise_extras = nn.ModuleList(ElementwiseMLP(w) for w in widths)
        if cfg.has_fc1:
            self.fc1 = nn.Linear(r, d)
        self.final_transformers = nn.ModuleList(TransformerBlock(d) for _ in range(cfg.nfinal_transformers))
        self.final_elementwise = nn.ModuleList(ElementwiseMLP(d) for _ in range(cfg.nfinal_transformers))

    @property
    def in_channels(self) -> int:
        return 3 + HANDLE_CHANNELS if self.deform else 3

    def forward(self, cloud: torch.Tensor, trace: dict | None = None) -> Encoding:
        """cloud [B, N, 3] (backward) or [B, N, 7] = xyz, target·mask, mask (forward) -> Encoding."""
        cfg = self.cfg
        if cloud.shape[-1] != self.in_channels:
            raise ValueError(f"encoder expects {self.in_channels} channels per point, got {cloud.shape[-1]}")
        _record(trace, "input", cloud)
        xyz = cloud[..., :3]
        # Both networks' first block uses nneighbor_reduced (the pos-only one too: matched against release-small).
        neighbours = self.knn(xyz, xyz, cfg.nneighbor_reduced)
        features = self.enc_sdf(cloud[..., 3:]) if self.deform else None
        f = self.transformer_begin(xyz, features, neighbours)
        _record(trace, "knn.transformer_begin", neighbours)
        _record(trace, "stage.transformer_begin", f)

        for t in range(cfg.nstages):
            centres = farthest_point_sampling(xyz, cfg.npoints_per_layer[t + 1])
            neighbours = self.knn(gather_points(xyz, centres), xyz, min(cfg.nneighbor, xyz.shape[1]))
            xyz, f = self.transition_downs[t](xyz, f, centres, neighbours)
            _record(trace, f"fps.{t}", centres)
            _record(trace, f"knn.transition_downs.{t}", neighbours)
            _record(trace, f"stage.transition_downs.{t}", f)

            f = self.elementwise_extras[t](f)
            _record(trace, f"stage.elementwise_extras.{t}", f)

            neighbours = self.knn(xyz, xyz, min(cfg.nneighbor, xyz.shape[1]))
            f = self.transformer_downs[t](xyz, f, neighbours)
            _record(trace, f"knn.transformer_downs.{t}", neighbours)
            _record(trace, f"stage.transformer_downs.{t}", f)

            if t == 0 and cfg.has_fc1:
                f = self.fc1(f)
                _record(trace, "stage.fc1", f)
            f = self.elementwise[t](f)
            _record(trace, f"stage.elementwise.{t}", f)

        for i in range(cfg.nfinal_transformers):
            if cfg.full_SA:
                neighbours = None  # every point attends to all (TransformerBlock broadcasts them)
            else:
                neighbours = self.knn(xyz, xyz, min(2 * cfg.nneighbor, xyz.shape[1]))
                _record(trace, f"knn.final_transformers.{i}", neighbours)
            f = self.final_transformers[i](xyz, f, neighbours)
            _record(trace, f"stage.final_transformers.{i}", f)
            f = self.final_elementwise[i](f)
            _record(trace, f"stage.final_elementwise.{i}", f)

        encoding = Encoding(xyz, f, self.fc_middle(torch.max(f, dim=1).values))
        _record(trace, "anchors", encoding.anchors)
        _record(trace, "local", encoding.local)
        _record(trace, "global", encoding.global_)
        return encoding


class CrossTransformerDecoder(nn.Module):
    """`decoder`: cross attention to the anchors, then Res-FC blocks conditioned on it; outputs a position."""

    def __init__(self, cfg: DecoderConfig, knn: Knn | None = None):
        super().__init__()
        self.cfg = cfg
        self.knn = knn or geometry.knn
        self.ct1 = CrossTransformerBlock(cfg.dim_inp, cfg.dim)
        self.init_enc = nn.Linear(cfg.dim, cfg.hidden_dim)
        self.blocks = nn.ModuleList(ResnetBlockFC(cfg.hidden_dim) for _ in range(cfg.n_blocks))
        self.fc_c = nn.ModuleList(nn.Linear(cfg.dim, cfg.hidden_dim) for _ in range(cfg.n_blocks))
        self.fc_out = nn.Linear(cfg.hidden_dim, cfg.out_dim)

    def forward(self, encoding: Encoding, queries: torch.Tensor, trace: dict | None = None) -> torch.Tensor:
        """queries [B, Q, 3] -> positions [B, Q, out_dim] in the network's target space."""
        neighbours = self.knn(queries, encoding.anchors, self.cfg.nneigh)
        h = self.ct1(queries, encoding.anchors, encoding.local, encoding.global_, neighbours)
        net = self.init_enc(h)
        for block, fc_c in zip(self.blocks, self.fc_c):
            net = block(net + fc_c(h))
        out = self.fc_out(torch.relu(net))
        _record(trace, "decoder.queries", queries)
        _record(trace, "decoder.knn", neighbours)
        _record(trace, "decoder.output", out)
        return out


class TDNet(nn.Module):
    """One TD-Net: `TDNet(config, deform=False)` is Ω_b (xyz input), `deform=True` is Ω_f (7 channels).
    `knn` replaces the reference kNN (geometry.knn, bit parity with Rust) in this network only."""

    def __init__(self, config: Config, deform: bool, knn: Knn | None = None):
        super().__init__()
        self.config = config
        self.encoder = PointTransformerEncoder(config.encoder, deform, knn)
        self.decoder = CrossTransformerDecoder(config.decoder, knn)

    def encode(self, cloud: torch.Tensor, trace: dict | None = None) -> Encoding:
        """cloud [B, N, 3|7] -> Encoding; depends only on the cloud, so compute it once per shape."""
        return self.encoder(cloud, trace)

    def decode(self, encoding: Encoding, queries: torch.Tensor, trace: dict | None = None) -> torch.Tensor:
        """queries [B, Q, 3] -> positions [B, Q, 3]; every query is independent of the others."""
        return self.decoder(encoding, queries, trace)

    def forward(self, cloud: torch.Tensor, queries: torch.Tensor) -> torch.Tensor:
        return self.decode(self.encode(cloud), queries)


class NSDP(nn.Module):
    """The end-to-end model: `model_canonicalize` (Ω_b) then `model_deform` (Ω_f), SPEC section 2 "Pipeline".
    `knn`: as for TDNet (training passes a faster one); every other model keeps the reference's."""

    def __init__(self, config: Config, knn: Knn | None = None):
        super().__init__()
        self.config = config
        self.model_canonicalize = TDNet(config, deform=False, knn=knn)
        self.model_deform = TDNet(config, deform=True, knn=knn)

    def forward(
        self,
        cloud: torch.Tensor,
        handle_target: torch.Tensor,
        handle_mask: torch.Tensor,
        queries: torch.Tensor,
        trace: dict | None = None,
    ) -> torch.Tensor:
        """cloud [B, N, 3], handle_target [B, N, 3], handle_mask [B, N] (0/1), queries [B, Q, 3] -> [B, Q, 3].

        The release's FlowArbitrary.forward(space_samples_src=queries, surface_samples_src=cloud,
        surface_samples_tgt=handle_target, cano_handle_sample_mask=handle_mask).
        """
        backward_trace = {} if trace is not None else None
        forward_trace = {} if trace is not None else None
        source = self.model_canonicalize.encode(cloud, backward_trace)
        canonical_cloud = self.model_canonicalize.decode(source, cloud)
        canonical_queries = self.model_canonicalize.decode(source, queries, backward_trace)

        mask = handle_mask[..., None].to(cloud.dtype)
        conditioned = torch.cat([canonical_cloud, handle_target * mask, mask], dim=-1)
        target = self.model_deform.encode(conditioned, forward_trace)
        out = self.model_deform.decode(target, canonical_queries, forward_trace)

        if trace is not None:
            trace.update({f"backward.{k}": v for k, v in backward_trace.items()})
            trace.update({f"forward.{k}": v for k, v in forward_trace.items()})
            _record(trace, "canonical.cloud", canonical_cloud)
            _record(trace, "canonical.queries", canonical_queries)
            _record(trace, "output.queries", out)
        return out
