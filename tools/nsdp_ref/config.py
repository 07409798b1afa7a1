"""TD-Net configuration: the `nsdp.config` JSON of SPEC section 3."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field


@dataclass(frozen=True)
class EncoderConfig:
    """`model.encoder_kwargs` of the release (point-transformer encoder)."""

    npoints_per_layer: tuple[int, ...] = (5000, 500, 100)
    nneighbor: int = 16
    nneighbor_reduced: int = 10
    nfinal_transformers: int = 3
    d_transformer: int = 256
    d_reduced: int = 120
    full_SA: bool = True

    def __post_init__(self):
        object.__setattr__(self, "npoints_per_layer", tuple(int(n) for n in self.npoints_per_layer))
        if len(self.npoints_per_layer) < 2:
            raise ValueError("encoder.npoints_per_layer needs at least two entries (one transition down)")

    @property
    def nstages(self) -> int:
        """Number of transition-down stages."""
        return len(self.npoints_per_layer) - 1

    @property
    def has_fc1(self) -> bool:
        """The release only creates `fc1` when the widths differ."""
        return self.d_reduced != self.d_transformer

    def stage_width(self, t: int) -> int:
        """Feature width entering stage t (d_reduced until fc1, d_transformer after)."""
        return self.d_reduced if t == 0 else self.d_transformer


@dataclass(frozen=True)
class DecoderConfig:
    """`model.decoder_kwargs` of the release (cross-attention decoder)."""

    dim_inp: int = 256
    dim: int = 200
    nneigh: int = 7
    hidden_dim: int = 128
    n_blocks: int = 5
    out_dim: int = 3


@dataclass(frozen=True)
class Config:
    """Both TD-Nets of NSDP share one configuration."""

    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["encoder"]["npoints_per_layer"] = list(self.encoder.npoints_per_layer)
        return d

    def to_json(self) -> str:
        """The `nsdp.config` metadata value."""
        return json.dumps(self.to_dict())

    @staticmethod
    def from_dict(d: dict) -> "Config":
        enc_keys = set(EncoderConfig.__dataclass_fields__)
        dec_keys = set(DecoderConfig.__dataclass_fields__)
        for section, keys in (("encoder", enc_keys), ("decoder", dec_keys)):
            if section not in d:
                raise ValueError(f"config lacks the '{section}' section")
            unknown = set(d[section]) - keys
            missing = keys - set(d[section])
            if unknown or missing:
                raise ValueError(
                    f"config.{section}: unknown keys {sorted(unknown)}, missing keys {sorted(missing)}"
                )
        return Config(EncoderConfig(**d["encoder"]), DecoderConfig(**d["decoder"]))

    @staticmethod
    def from_json(s: str) -> "Config":
        return Config.from_dict(json.loads(s))


RELEASED = Config()
"""The configuration of the paper's released checkpoints (SPEC section 2)."""

SMALL = Config(
    EncoderConfig((512, 128, 32), 16, 10, 2, 64, 32, False),
    DecoderConfig(64, 48, 7, 32, 3, 3),
)
"""Small golden-test configuration: differs from release-small in full_SA and n_blocks."""
