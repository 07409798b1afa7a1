"""tools/set_refine.py: nsdp.refine metadata written into a safetensors header, tensor bytes untouched."""

import json
import struct

import pytest

import set_refine


def tiny_file(metadata=None):
    header = {"w": {"dtype": "F32", "shape": [2], "data_offsets": [0, 8]}}
    if metadata is not None:
        header["__metadata__"] = metadata
    text = json.dumps(header).encode()
    return struct.pack("<Q", len(text)) + text + struct.pack("<2f", 1.5, -2.0)


def test_metadata_is_added_and_tensor_bytes_are_kept():
    data = tiny_file({"nsdp.format": "1"})
    out = set_refine.with_metadata(data, "nsdp.refine", set_refine.refine_value(0.001, 10, False))
    header, start = set_refine.read_header(out)
    assert header["__metadata__"] == {"nsdp.format": "1", "nsdp.refine": '{"method":"arap","lambda":0.001,"iterations":10}'}
    assert out[start:] == struct.pack("<2f", 1.5, -2.0)
    assert start % 8 == 0
    # Setting it again replaces the value.
    again = set_refine.with_metadata(out, "nsdp.refine", set_refine.refine_value(None, None, True))
    assert set_refine.read_header(again)[0]["__metadata__"]["nsdp.refine"] == '{"method":"none"}'


@pytest.mark.parametrize("lam,iterations", [(-1.0, 3), (float("nan"), 3), (0.1, -1), (0.1, None), (None, 3)])
def test_bad_values_are_refused(lam, iterations):
    with pytest.raises(ValueError):
        set_refine.refine_value(lam, iterations, False)


def test_the_energy_is_written_as_nsdp_writes_it():
    # Refine::to_metadata: spokes (the default) without the key, spokes-and-rims with it.
    assert set_refine.refine_value(0.0, 20, False, "spokes") == '{"method":"arap","lambda":0.0,"iterations":20}'
    assert set_refine.refine_value(0.0001, 50, False, "spokes-and-rims") == \
        '{"method":"arap","lambda":0.0001,"iterations":50,"energy":"spokes-and-rims"}'
    for bad in [("rims", False), ("spokes-and-rims", True)]:
        with pytest.raises(ValueError):
            set_refine.refine_value(0.0, 20, bad[1], bad[0])


def test_not_safetensors_is_refused(tmp_path):
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\xff" * 16)
    assert set_refine.main([str(bad), "--none"]) == 2
    assert bad.read_bytes() == b"\xff" * 16
