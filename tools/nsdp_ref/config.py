"""TD-Net configuration: the `nsdp.config` JSON of SPEC section 3, and the release's YAML files read into it.

Needs no torch: `export_weights.py`'s configuration handling is tested without it.
"""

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


RELEASE_DEFAULTS = {
    "encoder": {"full_SA": False},
    "decoder": {"nneigh": 7, "hidden_dim": 64, "n_blocks": 5, "out_dim": 1},
}
"""Keyword defaults of the release's constructors, `PointTransformerEncoder(npoints_per_layer, nneighbor,
nneighbor_reduced, nfinal_transformers, d_transformer, d_reduced, full_SA=False, ...)` and
`CrossTransformerDecoder(dim_inp, dim, nneigh=7, hidden_dim=64, n_blocks=5, out_dim=1)`, which the release
calls with `**model.encoder_kwargs` / `**model.decoder_kwargs` of its YAML. A YAML that omits one of these keys
built its networks with this value (every shipped config omits `n_blocks`: its checkpoints have 5 blocks), so
the conversion takes it too. These are the release's values, not nsdp's dataclass defaults above (which are
the released configuration's); the other keys have no default there and are required here."""

RELEASE_MODEL_CHOICES = {
    "type": ("arbitrary", "forward", "backward"),
    "encoder": ("pointransformer",),
    "decoder": ("crossatten",),
    "use_normals": (False,),
}
"""The release YAML's `model` keys besides the kwargs, and the values nsdp's networks implement (the release's
`use_normals: true` adds normal channels to both encoders; `pointnet++` and `interp` are other networks)."""


def config_from_document(doc, source: str) -> tuple[Config, list[str]]:
    """A configuration from a parsed config file: the release's YAML as shipped (`model.encoder_kwargs`,
    `model.decoder_kwargs`) or an `nsdp.config` JSON. Returns it with notes for the user (defaults taken, keys
    ignored); raises ValueError naming `source` for what cannot be converted."""
    if isinstance(doc, dict) and "model" in doc:
        return from_release_model(doc["model"], source)
    if isinstance(doc, dict) and "encoder" in doc:
        try:
            return Config.from_dict(doc), []
        except (TypeError, ValueError) as e:
            raise ValueError(f"{source}: {e}") from None
    raise ValueError(f"{source}: neither a release YAML (model.encoder_kwargs) nor an nsdp config JSON")


def from_release_model(model, source: str) -> tuple[Config, list[str]]:
    """The release YAML's `model` section -> (Config, notes); keys it omits take RELEASE_DEFAULTS, keys nsdp
    does not know are reported in the notes and ignored."""
    if not isinstance(model, dict):
        raise ValueError(f"{source}: model must be a mapping, found {type(model).__name__}")
    notes = []
    for key, value in model.items():
        if key in ("encoder_kwargs", "decoder_kwargs"):
            continue
        if key not in RELEASE_MODEL_CHOICES:
            notes.append(f"{source}: ignoring model.{key} (not a key nsdp knows)")
        elif value not in RELEASE_MODEL_CHOICES[key]:
            allowed = ", ".join(repr(v) for v in RELEASE_MODEL_CHOICES[key])
            raise ValueError(f"{source}: model.{key} is {value!r}; nsdp's networks implement only {allowed}")
    fields = {"encoder": EncoderConfig.__dataclass_fields__, "decoder": DecoderConfig.__dataclass_fields__}
    sections = {}
    for name, known in fields.items():
        kwargs = model.get(f"{name}_kwargs")
        if not isinstance(kwargs, dict):
            raise ValueError(f"{source}: lacks model.{name}_kwargs")
        ignored = sorted(set(kwargs) - set(known))
        if ignored:
            notes.append(f"{source}: ignoring model.{name}_kwargs keys {ignored} (not keys nsdp knows)")
        defaulted = {k: v for k, v in RELEASE_DEFAULTS[name].items() if k not in kwargs}
        if defaulted:
            taken = ", ".join(f"{k} = {v}" for k, v in defaulted.items())
            notes.append(f"{source}: model.{name}_kwargs omits {sorted(defaulted)}: the release's default {taken}")
        sections[name] = {**defaulted, **{k: v for k, v in kwargs.items() if k in known}}
        missing = sorted(set(known) - set(sections[name]))
        if missing:
            raise ValueError(f"{source}: model.{name}_kwargs: missing keys {missing} (the release has no default)")
    try:
        return Config.from_dict(sections), notes
    except (TypeError, ValueError) as e:
        raise ValueError(f"{source}: model: {e}") from None
