"""portable_init: values pinned from pure-Python integer arithmetic, so the Rust side can pin the same."""

import math

import pytest

np = pytest.importorskip("numpy")
pytest.importorskip("torch")

from nsdp_ref.portable_init import (  # noqa: E402
    fnv1a64, portable_state_dict, portable_values, uniforms, value_kind,
)

M = 2**64


def splitmix64_int(x: int) -> int:
    x = (x + 0x9E3779B97F4A7C15) % M
    z = x
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) % M
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) % M
    return z ^ (z >> 31)


def u_int(name: str, seed: int, i: int) -> float:
    h = 0xCBF29CE484222325
    for b in name.encode():
        h = ((h ^ b) * 0x100000001B3) % M
    return (splitmix64_int(((h ^ ((seed * 0x9E3779B97F4A7C15) % M)) + i) % M) >> 40) / 2**24


# u("a.weight", 1, i) * 2^24 for i = 0..3 (the Rust tests pin the same numbers).
PINNED_A_WEIGHT_SEED1 = [12560029, 16756289, 5492158, 6649020]


def test_fnv1a64_of_known_strings():
    assert fnv1a64("") == 0xCBF29CE484222325
    assert fnv1a64("a") == 0xAF63DC4C8601EC8C  # the published FNV-1a 64 test vector


def test_splitmix64_matches_reference_sequence():
    # First output of splitmix64 seeded with 0 (Vigna's reference implementation): 0xE220A8397B1DCDAF.
    assert splitmix64_int(0) == 0xE220A8397B1DCDAF


def test_vectorised_uniforms_equal_integer_formula():
    got = uniforms("a.weight", 1, 4)
    assert list(got) == [u_int("a.weight", 1, i) for i in range(4)]
    name = "model_deform.encoder.transition_downs.1.sa.w_qs2.weight"
    got = uniforms(name, 7, 1000)
    assert all(got[i] == u_int(name, 7, i) for i in (0, 1, 2, 500, 999))
    assert np.all((got >= 0) & (got < 1))


def test_pinned_values_are_stable():
    # Hard numbers, so a change of the formula on both sides at once is still caught.
    assert [u_int("a.weight", 1, i) * 2**24 for i in range(4)] == PINNED_A_WEIGHT_SEED1
    assert list(uniforms("a.weight", 1, 4) * 2**24) == PINNED_A_WEIGHT_SEED1


def test_values_follow_the_tensor_kind():
    shapes = {"l.weight": (4, 3, 1), "l.bias": (4,), "bn.weight": (4,), "bn.bias": (4,),
              "bn.running_mean": (4,), "bn.running_var": (4,)}
    kinds = {n: value_kind(n, shapes) for n in shapes}
    assert kinds == {"l.weight": "linear_weight", "l.bias": "linear_bias", "bn.weight": "bn_weight",
                     "bn.bias": "bn_bias", "bn.running_mean": "running_mean", "bn.running_var": "running_var"}
    state = portable_state_dict(shapes, 3)
    u = [u_int("l.weight", 3, i) for i in range(12)]
    expected = np.array([(2 * x - 1) / math.sqrt(3) for x in u], dtype=np.float32).reshape(4, 3, 1)
    assert np.array_equal(state["l.weight"].numpy(), expected)
    assert np.array_equal(state["bn.running_var"].numpy(),
                          np.array([0.5 + u_int("bn.running_var", 3, i) for i in range(4)], dtype=np.float32))
    assert (state["bn.weight"] >= 0.75).all() and (state["bn.weight"] < 1.25).all()
    assert state["l.bias"].abs().max() < 0.1


def test_seed_changes_values():
    a = portable_values("x.weight", (8, 8), "linear_weight", 1)
    b = portable_values("x.weight", (8, 8), "linear_weight", 2)
    assert not np.array_equal(a, b)
