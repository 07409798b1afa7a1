#!/usr/bin/env python3
"""Set a model file's refinement (SPEC 8): the `nsdp.refine` metadata that `nsdp deform --refine arap` uses.

  python3 tools/set_refine.py models/default.safetensors --lambda 0.001 --iterations 10
  python3 tools/set_refine.py model.safetensors --lambda 0.0001 --iterations 50 --energy spokes-and-rims
  python3 tools/set_refine.py model.safetensors --none          # the model's output is its field, unrefined

Only the safetensors header changes (its `__metadata__`); the tensor bytes are copied as they are, so no
framework is needed. The file is replaced atomically. Choose the values on the validation split
(tools/tune_refine.py), never on S1/S2.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import struct
import sys
from pathlib import Path

KEY = "nsdp.refine"


def read_header(data: bytes) -> tuple[dict, int]:
    """(header dict, offset of the tensor bytes) of a safetensors file."""
    if len(data) < 8:
        raise ValueError("not a safetensors file (shorter than its 8-byte header length)")
    (size,) = struct.unpack("<Q", data[:8])
    if size > len(data) - 8:
        raise ValueError("not a safetensors file (header length past the end)")
    header = json.loads(data[8:8 + size])
    if not isinstance(header, dict):
        raise ValueError("not a safetensors file (header is not a JSON object)")
    return header, 8 + size


ENERGIES = ("spokes", "spokes-and-rims")


def refine_value(lam: float | None, iterations: int | None, none: bool, energy: str = "spokes") -> str:
    """The metadata value, as nsdp's Refine::to_metadata writes it (spokes, the default energy, without an
    "energy" key)."""
    if energy not in ENERGIES:
        raise ValueError(f"energy {energy!r}: one of {', '.join(ENERGIES)}")
    if none:
        if energy != "spokes":
            raise ValueError("--energy goes with --lambda and --iterations, not --none")
        return json.dumps({"method": "none"}, separators=(",", ":"))
    if lam is None or iterations is None:
        raise ValueError("give --lambda and --iterations, or --none")
    if not (math.isfinite(lam) and lam >= 0):
        raise ValueError(f"lambda {lam}: must be a finite number >= 0")
    if not 0 <= iterations <= 10_000:
        raise ValueError(f"iterations {iterations}: must be in 0..10000")
    value = {"method": "arap", "lambda": lam, "iterations": iterations}
    if energy != "spokes":
        value["energy"] = energy
    return json.dumps(value, separators=(",", ":"))


def with_metadata(data: bytes, key: str, value: str) -> bytes:
    """`data` with `__metadata__[key] = value`; tensor offsets are relative to the data start, so the tensor
    bytes are copied unchanged. The header is padded with spaces to a multiple of 8 bytes (as safetensors
    writes it)."""
    header, start = read_header(data)
    metadata = dict(header.get("__metadata__") or {})
    metadata[key] = value
    header["__metadata__"] = metadata
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    return struct.pack("<Q", len(text)) + text + data[start:]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("model", help="safetensors model file, rewritten in place")
    p.add_argument("--lambda", dest="lam", type=float, help="data-term weight λ (SPEC 8)")
    p.add_argument("--iterations", type=int, help="local/global iterations")
    p.add_argument("--energy", default="spokes", help="ARAP energy kind: spokes (default) or spokes-and-rims (SPEC 8)")
    p.add_argument("--none", action="store_true", help="no refinement by default")
    args = p.parse_args(argv)
    try:
        value = refine_value(args.lam, args.iterations, args.none, args.energy)
        path = Path(args.model)
        out = with_metadata(path.read_bytes(), KEY, value)
    except (OSError, ValueError) as err:
        print(f"set_refine.py: {args.model}: {err}", file=sys.stderr)
        return 2
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(out)
    os.replace(tmp, path)
    print(f"{path}: {KEY} = {value}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
