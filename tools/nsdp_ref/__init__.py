"""PyTorch reference of NSDP's two TD-Nets (SPEC.md section 2); see README.md for the API."""

from .config import RELEASED, SMALL, Config, DecoderConfig, EncoderConfig
from .geometry import farthest_point_sampling, knn, squared_distance
from .model import NSDP, Encoding, TDNet

__all__ = [
    "Config", "EncoderConfig", "DecoderConfig", "RELEASED", "SMALL",
    "NSDP", "TDNet", "Encoding",
    "farthest_point_sampling", "knn", "squared_distance",
]
