"""FPS and kNN follow the tie and near-origin rules of SPEC section 2 (checked against plain loops)."""

import pytest

torch = pytest.importorskip("torch")
np = pytest.importorskip("numpy")

from nsdp_ref.geometry import farthest_point_sampling, gather_points, knn, squared_distance  # noqa: E402


def sq(a, b):
    """(dx*dx + dy*dy) + dz*dz in float32 scalars."""
    d = np.float32(a) - np.float32(b)
    return (d[0] * d[0] + d[1] * d[1]) + d[2] * d[2]


def fps_loop(points, npoint):
    """The release's CUDA kernel, one thread: skip near-origin points, strict > keeps the lowest index."""
    points = np.asarray(points, dtype=np.float32)
    temp = [np.float32(1e10)] * len(points)
    chosen, last = [0], 0
    for _ in range(1, npoint):
        best, best_i = -1.0, 0
        for k, p in enumerate(points):
            if (p[0] * p[0] + p[1] * p[1]) + p[2] * p[2] <= np.float32(1e-3):
                continue
            temp[k] = min(temp[k], sq(p, points[last]))
            if temp[k] > best:
                best, best_i = temp[k], k
        chosen.append(best_i)
        last = best_i
    return chosen


def knn_loop(queries, points, k):
    out = []
    for q in np.asarray(queries, dtype=np.float32):
        d = [(sq(q, p), j) for j, p in enumerate(np.asarray(points, dtype=np.float32))]
        out.append([j for _, j in sorted(d)[:k]])
    return out


def t(a):
    return torch.tensor(np.asarray(a, dtype=np.float32))[None]


def test_squared_distance_is_the_fixed_float32_expression():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(7, 3)).astype(np.float32), rng.normal(size=(5, 3)).astype(np.float32)
    got = squared_distance(t(a), t(b))[0].numpy()
    want = np.array([[sq(x, y) for y in b] for x in a], dtype=np.float32)
    assert np.array_equal(got, want)


def test_fps_starts_at_index_zero_and_takes_the_farthest():
    pts = [[1, 0, 0], [2, 0, 0], [5, 0, 0], [3, 0, 0]]
    assert farthest_point_sampling(t(pts), 3)[0].tolist() == [0, 2, 3]


def test_fps_skips_points_near_origin():
    # The origin and a point at norm² = 1e-3 (exactly at the threshold) are farthest from the cluster but
    # never chosen; a point just above the threshold is.
    pts = [[1, 1, 1], [1.1, 1, 1], [0, 0, 0], [0.0316, 0, 0], [0, 0.0317, 0], [1, 1.2, 1]]
    got = farthest_point_sampling(t(pts), 4)[0].tolist()
    assert got == fps_loop(pts, 4)
    assert 2 not in got and 3 not in got and got[1] == 4


def test_fps_breaks_ties_by_lowest_index():
    pts = [[0, 0, 1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]]
    got = farthest_point_sampling(t(pts), 5)[0].tolist()
    assert got == fps_loop(pts, 5) == [0, 1, 2, 3, 4]


def test_fps_without_eligible_points_picks_index_zero():
    pts = [[0, 0, 0], [0.01, 0, 0], [0, 0.02, 0]]
    assert farthest_point_sampling(t(pts), 3)[0].tolist() == [0, 0, 0]


def test_fps_repeats_eligible_points_once_all_are_taken():
    pts = [[0, 0, 0], [1, 0, 0], [0, 2, 0]]
    assert farthest_point_sampling(t(pts), 5)[0].tolist() == fps_loop(pts, 5)


def test_fps_matches_loop_on_lattice_with_ties_and_noise():
    rng = np.random.default_rng(3)
    lattice = np.stack(np.meshgrid(*[np.arange(-2, 3) * 0.25] * 3, indexing="ij"), -1).reshape(-1, 3)
    pts = np.concatenate([lattice, rng.normal(0, 0.5, (30, 3))]).astype(np.float32)
    assert farthest_point_sampling(t(pts), 40)[0].tolist() == fps_loop(pts, 40)


def test_knn_ascending_with_lowest_index_first_on_ties():
    rng = np.random.default_rng(4)
    lattice = np.stack(np.meshgrid(*[np.arange(-1, 2) * 0.5] * 3, indexing="ij"), -1).reshape(-1, 3)
    pts = np.concatenate([lattice, rng.normal(0, 0.5, (10, 3))]).astype(np.float32)
    got = knn(t(pts), t(pts), 9)[0].tolist()
    assert got == knn_loop(pts, pts, 9)
    assert all(row[0] == i for i, row in enumerate(got[:27]))  # a point is its own nearest neighbour


def test_knn_refuses_k_larger_than_the_set():
    with pytest.raises(ValueError):
        knn(t([[0, 0, 0]]), t([[1, 0, 0]]), 2)


def test_batched_selection_equals_per_sample():
    rng = np.random.default_rng(5)
    pts = torch.from_numpy(rng.normal(size=(3, 50, 3)).astype(np.float32))
    fps = farthest_point_sampling(pts, 10)
    nn = knn(pts[:, :7], pts, 4)
    for b in range(3):
        assert torch.equal(fps[b], farthest_point_sampling(pts[b:b + 1], 10)[0])
        assert torch.equal(nn[b], knn(pts[b:b + 1, :7], pts[b:b + 1], 4)[0])


def test_gather_points_is_differentiable():
    values = torch.randn(2, 5, 3, requires_grad=True)
    idx = torch.tensor([[[0, 1], [4, 4]], [[2, 3], [1, 0]]])
    out = gather_points(values, idx)
    assert out.shape == (2, 2, 2, 3)
    assert torch.equal(out[1, 0, 1], values[1, 3])
    out.sum().backward()
    assert values.grad[0, 4].tolist() == [2.0, 2.0, 2.0]
