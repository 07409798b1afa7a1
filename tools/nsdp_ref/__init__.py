"""PyTorch reference of NSDP's two TD-Nets (SPEC.md section 2); see README.md for the API."""

import importlib

from .config import RELEASED, SMALL, Config, DecoderConfig, EncoderConfig

__all__ = [
    "Config", "EncoderConfig", "DecoderConfig", "RELEASED", "SMALL",
    "NSDP", "TDNet", "Encoding",
    "farthest_point_sampling", "knn", "squared_distance",
]

_NEEDS_TORCH = {
    "NSDP": "model", "TDNet": "model", "Encoding": "model",
    "farthest_point_sampling": "geometry", "knn": "geometry", "squared_distance": "geometry",
}


def __getattr__(name: str):
    # The torch-dependent names import on first use, so that `nsdp_ref.config` (configurations and the
    # release's YAML) works where torch is not installed.
    if name not in _NEEDS_TORCH:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_NEEDS_TORCH[name]}", __name__), name)
    globals()[name] = value
    return value
