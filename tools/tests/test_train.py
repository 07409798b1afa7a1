"""Tests of the training recipe (tools/train.py) on a tiny fake data set and a tiny fake model; one test runs
the real reference model when tools/nsdp_ref is importable."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

TOOLS = Path(__file__).resolve().parents[1]
from nsdp_mesh.sampling import sample_surface
from nsdp_train import batching, batchnorm, checkpoint, config, ema, examples, export, loop, model, schedule, workers


# ---------------------------------------------------------------- fakes

def uv_sphere(n_lat=8, n_lon=12):
    """A closed triangle mesh (poles + rings), outward-facing."""
    verts = [[0.0, 0.0, 1.0]]
    for i in range(1, n_lat):
        th = np.pi * i / n_lat
        for j in range(n_lon):
            ph = 2 * np.pi * j / n_lon
            verts.append([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
    verts.append([0.0, 0.0, -1.0])
    verts = np.array(verts) * 0.4
    ring = lambda i, j: 1 + (i - 1) * n_lon + (j % n_lon)
    faces = []
    for j in range(n_lon):
        faces.append([0, ring(1, j), ring(1, j + 1)])
    for i in range(1, n_lat - 1):
        for j in range(n_lon):
            a, b, c, d = ring(i, j), ring(i, j + 1), ring(i + 1, j), ring(i + 1, j + 1)
            faces += [[a, c, b], [b, c, d]]
    last = len(verts) - 1
    for j in range(n_lon):
        faces.append([last, ring(n_lat - 1, j + 1), ring(n_lat - 1, j)])
    return verts.astype(np.float32), np.array(faces, dtype=np.int64)


def regions_of(v, r=0.1):
    lo, hi = v.min(0), v.max(0)
    feet = v[:, 2] < lo[2] + r
    out = {"head": v[:, 1] < lo[1] + r, "tail": v[:, 1] > hi[1] - r, "feet": feet}
    for fb, front in [("front", True), ("back", False)]:
        for lr, left in [("left", True), ("right", False)]:
            out[f"{fb}-{lr}-foot"] = feet & ((v[:, 0] > 0) == left) & ((v[:, 1] < 0) == front)
    return out


def rotation(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)


class FakePair:
    def __init__(self, rng):
        self.canonical, self.faces = uv_sphere()
        scale = np.array([1.0, 1.5, 0.8])
        self.source = (self.canonical * scale @ rotation(rng.uniform(-0.3, 0.3)).T).astype(np.float32)
        self.target = (self.canonical * scale @ rotation(rng.uniform(-0.3, 0.3)).T + [0, 0, 0.05]).astype(np.float32)
        self.regions = regions_of(self.source)

    def random_patch(self, rng, radius):
        centre = self.source[rng.integers(len(self.source))]
        return np.linalg.norm(self.source - centre, axis=1) <= radius


class FakeDataset:
    def sample_pair(self, rng):
        return FakePair(rng)


class FakeNet(torch.nn.Module):
    """encode/decode with the reference's call shapes: a pooled code shifts a per-point linear map."""

    def __init__(self, channels):
        super().__init__()
        self.enc = torch.nn.Linear(channels, 8)
        self.dec = torch.nn.Linear(3 + 8, 3)

    def encode(self, cloud):
        return self.enc(cloud).max(dim=1).values

    def decode(self, code, queries):
        code = code[:, None, :].expand(-1, queries.shape[1], -1)
        return queries + self.dec(torch.cat([queries, code], -1))


class FakeNSDP(torch.nn.Module):
    def __init__(self, cfg=None):
        super().__init__()
        self.model_canonicalize = FakeNet(3)
        self.model_deform = FakeNet(7)


def tiny_config(**train_overrides):
    raw = {"name": "tiny",
           "model": {"encoder_kwargs": {"npoints_per_layer": [64, 16, 8], "nneighbor": 8, "nneighbor_reduced": 4,
                                        "nfinal_transformers": 1, "d_transformer": 16, "d_reduced": 8,
                                        "full_SA": True},
                     "decoder_kwargs": {"dim_inp": 16, "dim": 16, "nneigh": 4, "hidden_dim": 16, "n_blocks": 2,
                                        "out_dim": 3}},
           "train": {"batch_size": 2, "n_surface": 32, "n_space": 32, "val_pairs": 2, "log_every": 1,
                     "val_every": 2, "stage1_steps": 3,
                     "resume_precision": "float32",  # exact resumes; the compact state has its own test
                     **train_overrides}}
    return config.complete_config(raw)


def fake_datasets():
    return {"train": FakeDataset(), "val": FakeDataset()}


# ---------------------------------------------------------------- sampling

def test_samples_share_barycentrics_across_poses():
    """A rigidly moved pose carries every surface and space sample with it (same face, weights and eps)."""
    rng = np.random.default_rng(0)
    verts, faces = uv_sphere()
    R, t = rotation(0.7), np.array([0.1, -0.2, 0.3])
    moved = verts.astype(np.float64) @ R.T + t
    q = examples.sample_queries([verts.astype(np.float64), moved], faces, 50, 60, [0.02, 0.1], rng)
    np.testing.assert_allclose(q[0] @ R.T + t, q[1], atol=1e-9)


def test_space_samples_split_over_sigmas_along_normals():
    """On a flat square the displacement is the normal coordinate: half std 0.02, half std 0.1."""
    verts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float64)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    rng = np.random.default_rng(1)
    (q,) = examples.sample_queries([verts], faces, 100, 20000, [0.02, 0.1], rng)
    assert np.all(q[:100, 2] == 0)
    assert np.std(q[100:10100, 2]) == pytest.approx(0.02, rel=0.05)
    assert np.std(q[10100:, 2]) == pytest.approx(0.1, rel=0.05)
    assert np.all((q[:, :2] >= 0) & (q[:, :2] <= 1))


def test_surface_sampling_is_area_weighted():
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 0], [3, 0, 0], [0, 3, 0]], dtype=np.float64)
    faces = np.array([[0, 1, 2], [3, 4, 5]])  # areas 0.5 and 4.5
    fidx, bary = sample_surface(verts, faces, 20000, np.random.default_rng(2))
    assert np.mean(fidx == 1) == pytest.approx(0.9, abs=0.01)
    assert np.allclose(bary.sum(1), 1) and bary.min() >= 0


def test_cloud_sample_is_handle_iff_all_three_vertices_are():
    faces = np.array([[0, 1, 2], [1, 2, 3], [2, 3, 4]])
    vmask = np.array([True, True, True, True, False])
    assert examples.cloud_handle_mask(faces, np.array([0, 1, 2, 0]), vmask).tolist() == [True, True, False, True]


def test_release_handles_are_head_tail_feet():
    regions = regions_of(uv_sphere()[0])
    expected = regions["head"] | regions["tail"] | regions["feet"]
    assert np.array_equal(examples.release_handles(regions), expected)


def test_at_least_half_of_pairs_use_release_handles_and_the_rest_vary():
    cfg = tiny_config()["train"]
    rng = np.random.default_rng(3)
    pair = FakePair(rng)
    kinds, masks = [], set()
    for _ in range(400):
        mask, kind = examples.choose_handles(pair, rng, cfg)
        assert mask.any()
        kinds.append(kind)
        if kind == "random":
            masks.add(mask.tobytes())
    assert 0.44 < np.mean(np.array(kinds) == "release") < 0.56
    assert len(masks) > 50


def test_a_config_with_a_base_keeps_its_model_and_overrides_train_keys(tmp_path):
    for cpu_name, gpu_name in [("small", "small-gpu"), ("small-a192", "small-a192-gpu"),
                               ("small-a256", "small-a256-gpu")]:
        cpu = config.load_config(TOOLS / "train_config" / f"{cpu_name}.yaml")
        gpu = config.load_config(TOOLS / "train_config" / f"{gpu_name}.yaml")
        assert gpu["model"] == cpu["model"] and gpu["name"] == cpu["name"]
        assert gpu["train"]["data_workers"] > 0 and gpu["train"]["lr_restart"] == cpu["train"]["lr_restart"]
        assert gpu["train"]["batch_size"] > cpu["train"]["batch_size"]
    (tmp_path / "bad.yaml").write_text("base: ../x.yaml\nmodel: {}\n")
    with pytest.raises(ValueError, match="may set only name, model_overrides and train"):
        config.load_config(tmp_path / "bad.yaml")


def test_config_refuses_less_than_half_release_handles_and_unknown_keys():
    with pytest.raises(ValueError):
        tiny_config(release_handle_prob=0.3)
    with pytest.raises(ValueError):
        tiny_config(lr_stage_two=1e-4)


def test_example_appends_handle_vertices_with_their_targets():
    cfg = tiny_config()["train"]
    rng = np.random.default_rng(4)
    pair = FakePair(rng)
    vmask = examples.release_handles(pair.regions)
    ex = examples.make_example(pair, rng, cfg, 64, vmask)
    n_handles = int(vmask.sum())
    assert len(ex["cloud_source"]) == 64 + n_handles
    np.testing.assert_allclose(ex["cloud_target"][64:], pair.target[vmask], atol=1e-6)
    np.testing.assert_allclose(ex["cloud_canonical"][64:], pair.canonical[vmask], atol=1e-6)
    assert ex["cloud_mask"][64:].all()
    assert ex["query_source"].shape == (64, 3)


def test_handle_queries_are_handle_vertices_in_all_three_poses_and_have_their_own_loss_term():
    cfg = tiny_config(n_handle_queries=10, w_handle=3.0)["train"]
    rng = np.random.default_rng(5)
    pair = FakePair(rng)
    vmask = examples.release_handles(pair.regions)
    ex = examples.make_example(pair, rng, cfg, 64, vmask)
    assert ex["query_source"].shape == (64 + 10, 3) and ex["n_handle"] == 10
    handles = {name: getattr(pair, name)[vmask] for name in ["source", "canonical", "target"]}
    for name in handles:  # each handle query is a handle vertex, the same vertex in every pose
        d = np.linalg.norm(ex[f"query_{name}"][-10:, None] - handles[name][None], axis=-1)
        assert d.min(axis=1).max() < 1e-6
        assert (d.argmin(axis=1) == np.linalg.norm(ex["query_source"][-10:, None] - handles["source"][None],
                                                  axis=-1).argmin(axis=1)).all()
    batch = batching.collate([ex, examples.make_example(pair, rng, cfg, 64, vmask)], rng)
    pred = batch["query_target"].clone()
    pred[:, -10:] += 0.1  # a miss on the handle rows only
    surface, space, handle = model.squared_error(pred, batch["query_target"], 32, 10)
    assert surface == 0 and space == 0 and abs(handle.item() - 0.03) < 1e-6
    assert abs(model.weighted(cfg, surface, space, handle).item() - 0.09) < 1e-6
    _, terms = model.stage2_losses(FakeNSDP(), batch, cfg)
    assert "e2e_handle" in terms


def test_collate_pads_with_own_points_and_builds_seven_channel_input():
    cfg = tiny_config()["train"]
    rng = np.random.default_rng(5)
    exs = [examples.make_example(FakePair(rng), rng, cfg, 64) for _ in range(3)]
    batch = batching.collate(exs, rng)
    longest = max(len(e["cloud_mask"]) for e in exs)
    assert batch["cloud_source"].shape == (3, longest, 3)
    for b, e in enumerate(exs):
        own = {tuple(p) for p in e["cloud_source"].tolist()}
        assert {tuple(p) for p in batch["cloud_source"][b].tolist()} <= own
    x = model.forward_input(batch["cloud_canonical"], batch["cloud_target"], batch["cloud_mask"])
    assert x.shape == (3, longest, 7)
    m = batch["cloud_mask"][..., 0] > 0
    assert torch.all(x[..., 3:6][~m] == 0) and torch.equal(x[..., 3:6][m], batch["cloud_target"][m])


# ---------------------------------------------------------------- training loop

def run_trainer(tmp_path, name, steps, cfg=None, forced=None):
    cfg = cfg or tiny_config()
    trainer = loop.Trainer(cfg, tmp_path / name, fake_datasets(), model_factory=FakeNSDP,
                            forced_stage=forced, log=lambda *_: None)
    trainer.run(max_steps=steps)
    return trainer


def train_losses(run_dir):
    lines = [json.loads(l) for l in (run_dir / "log.jsonl").read_text().splitlines()]
    return [(r["step"], r["loss"]) for r in lines if r["kind"] == "train"]


def test_resume_continues_exactly_where_it_stopped(tmp_path):
    """Two runs of 3 + 3 steps (an exact float32 checkpoint between) log the same losses as one run of 6."""
    cfg = tiny_config(resume_precision="float32")
    run_trainer(tmp_path, "whole", 6, cfg)
    run_trainer(tmp_path, "split", 3, cfg)
    resumed = run_trainer(tmp_path, "split", 6, cfg)
    assert resumed.state["step"] == 6 and resumed.state["stage"] == 2
    whole, split = train_losses(tmp_path / "whole"), train_losses(tmp_path / "split")
    assert [s for s, _ in split] == [1, 2, 3, 4, 5, 6]
    np.testing.assert_allclose([l for _, l in split], [l for _, l in whole], rtol=1e-6)


def test_init_from_continues_another_run_under_a_new_config(tmp_path):
    pytest.importorskip("nsdp_ref")
    old = tiny_config()
    first = loop.Trainer(old, tmp_path / "old", fake_datasets(), log=lambda *_: None)
    first.run(max_steps=2)
    blob = checkpoint.load_checkpoint(tmp_path / "old" / "last.pt")  # the old run's best score, as if validated
    blob["state"] = {**blob["state"], "best": {"step": 2, "score": 1e-9, "split": "val"}}
    checkpoint.atomic_save(blob, tmp_path / "old" / "last.pt")
    new = tiny_config()
    new["model"]["encoder_kwargs"]["npoints_per_layer"] = [64, 16, 12]  # more anchors, same tensors
    with pytest.raises(SystemExit, match="model config differs"):
        loop.Trainer(new, tmp_path / "old", fake_datasets(), log=lambda *_: None)
    second = loop.Trainer(new, tmp_path / "new", fake_datasets(), log=lambda *_: None,
                           init_from=tmp_path / "old" / "last.pt")
    assert second.state["step"] == 2 and "best" not in second.state  # its best.pt will be its own
    for a, b in zip(first.model.state_dict().values(), second.model.state_dict().values()):
        assert torch.equal(a, b)
    records = [json.loads(l) for l in (tmp_path / "new" / "log.jsonl").read_text().splitlines()]
    assert [r["kind"] for r in records].count("train") == 2 and records[-1]["kind"] == "init"
    second.run(max_steps=3)
    again = loop.Trainer(new, tmp_path / "new", fake_datasets(), log=lambda *_: None,
                          init_from=tmp_path / "old" / "last.pt")  # its own last.pt wins
    assert again.state["step"] == 3
    wider = tiny_config()
    wider["model"]["decoder_kwargs"]["hidden_dim"] = 24
    with pytest.raises(SystemExit, match="do not fit"):
        loop.Trainer(wider, tmp_path / "wider", fake_datasets(), log=lambda *_: None,
                      init_from=tmp_path / "old" / "last.pt")


def wider_tiny_config():
    cfg = tiny_config()
    cfg["model"]["encoder_kwargs"].update(d_transformer=24, d_reduced=12)
    cfg["model"]["decoder_kwargs"].update(dim_inp=24, dim=20, hidden_dim=28)
    return cfg


def test_widen_starts_from_the_same_function_and_then_trains(tmp_path):
    """--init-from with --widen: more channels everywhere, the same outputs (BatchNorm on batch statistics
    and on running ones), Adam moments of the new shapes, and training goes on from the same step."""
    pytest.importorskip("nsdp_ref")
    first = loop.Trainer(tiny_config(), tmp_path / "old", fake_datasets(), log=lambda *_: None)
    first.run(max_steps=4)  # into stage 2, so BatchNorm statistics and Adam moments are not the initial ones
    wide = loop.Trainer(wider_tiny_config(), tmp_path / "wide", fake_datasets(), log=lambda *_: None,
                         init_from=tmp_path / "old" / "last.pt", widen=True)
    assert wide.state["step"] == 4 and wide.state["widened_at"] == 4
    assert "encoder 8/16, decoder 16/16/16" in export.trained_on(wide.cfg, wide.state)
    old_shape = first.model.state_dict()["model_deform.decoder.fc_out.weight"].shape
    assert wide.model.state_dict()["model_deform.decoder.fc_out.weight"].shape[1] > old_shape[1]
    batch = batching.to_tensors(batching.batch_arrays(FakeDataset(), np.random.default_rng(3), wide.tcfg, 64))
    for mode in ["eval", "train"]:
        for m in (first.model, wide.model):
            getattr(m, mode)()
        for a, b in zip(model.end_to_end(first.model, batch), model.end_to_end(wide.model, batch)):
            assert a.abs().max() > 0.01
            torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-5)
    with ema.swapped_in(first.model, first.ema), ema.swapped_in(wide.model, wide.ema):
        first.model.eval(), wide.model.eval()
        torch.testing.assert_close(model.end_to_end(wide.model, batch)[1], model.end_to_end(first.model, batch)[1],
                                   rtol=1e-5, atol=1e-5)
    with_moments = [p for p in wide.model.parameters() if "exp_avg_sq" in wide.optimizer.state[p]]
    assert len(with_moments) > 50
    assert all(wide.optimizer.state[p]["exp_avg_sq"].shape == p.shape for p in with_moments)
    wide.run(max_steps=6)
    assert wide.state["step"] == 6
    assert np.isfinite([r["loss"] for r in map(json.loads, (tmp_path / "wide" / "log.jsonl").read_text().splitlines())
                        if r["kind"] == "train"]).all()
    # the zero block has moved: new channels now feed old ones
    w = wide.model.state_dict()["model_deform.decoder.fc_out.weight"]
    assert w[:, old_shape[1]:].abs().max() > 0
    with pytest.raises(SystemExit, match="cannot widen"):
        loop.Trainer(tiny_config(), tmp_path / "narrow", fake_datasets(), log=lambda *_: None,
                      init_from=tmp_path / "wide" / "last.pt", widen=True)
    grouped = loop.Trainer(tiny_config(lr_mult={"decoder.ct1.fc_delta.0.weight": 10.0}), tmp_path / "grouped",
                            fake_datasets(), log=lambda *_: None)
    grouped.run(max_steps=4)
    with pytest.raises(SystemExit, match="widen a checkpoint saved without lr_mult"):
        loop.Trainer(wider_tiny_config(), tmp_path / "wide2", fake_datasets(), log=lambda *_: None,
                      init_from=tmp_path / "grouped" / "last.pt", widen=True)


def test_lr_mult_trains_named_parameters_faster_and_takes_over_a_one_group_checkpoint(tmp_path):
    pytest.importorskip("nsdp_ref")
    first = loop.Trainer(tiny_config(), tmp_path / "old", fake_datasets(), log=lambda *_: None)
    first.run(max_steps=4)
    suffix = "decoder.ct1.fc_delta.0.weight"
    boosted = tiny_config(lr_mult={suffix: 10.0})
    second = loop.Trainer(boosted, tmp_path / "new", fake_datasets(), log=lambda *_: None,
                           init_from=tmp_path / "old" / "last.pt")
    assert [len(g["params"]) for g in second.optimizer.param_groups][1] == 2  # one per network
    old_params, new_params = dict(first.model.named_parameters()), dict(second.model.named_parameters())
    for name, p in new_params.items():
        old = first.optimizer.state[old_params[name]]
        if "exp_avg" in old:
            assert torch.equal(second.optimizer.state[p]["exp_avg"], old["exp_avg"]), name
    second.step()
    normal, fast = second.optimizer.param_groups
    assert fast["lr"] == pytest.approx(10.0 * normal["lr"]) and normal["lr"] > 0
    assert "decoder.ct1.fc_delta.0.weight at 10x the lr" in export.trained_on(second.cfg, second.state)
    second.save()
    again = loop.Trainer(boosted, tmp_path / "new", fake_datasets(), log=lambda *_: None)  # its own groups
    assert again.state["step"] == 5
    with pytest.raises(SystemExit, match="no parameter name ends with"):
        loop.Trainer(tiny_config(lr_mult={"nonesuch.weight": 2.0}), tmp_path / "bad", fake_datasets(),
                      log=lambda *_: None)


def test_data_workers_hand_out_the_batches_of_their_steps_in_order():
    tcfg = tiny_config(data_workers=2)["train"]
    prefetch = workers.Prefetcher(FakeDataset(), tcfg, 64, 2, start=5)
    try:
        got = [prefetch.get() for _ in range(3)]
    finally:
        prefetch.close()
    for step, batch in zip([5, 6, 7], got):
        want = batching.to_tensors(batching.batch_arrays_for_step(FakeDataset(), tcfg, 64, step))
        assert batch.keys() == want.keys()
        for k, v in want.items():
            assert torch.equal(batch[k], v) if torch.is_tensor(v) else batch[k] == v, (step, k)
    a, b = (batching.batch_arrays_for_step(FakeDataset(), tcfg, 64, k)["cloud_source"] for k in (5, 6))
    assert not np.array_equal(a, b)


def test_a_run_with_data_workers_resumes_on_the_batch_of_its_step(tmp_path):
    cfg = tiny_config(data_workers=2, val_every=1000)
    straight = run_trainer(tmp_path, "straight", 4, cfg)
    run_trainer(tmp_path, "split", 2, cfg)
    resumed = run_trainer(tmp_path, "split", 4, cfg)
    assert train_losses(tmp_path / "straight") == train_losses(tmp_path / "split")
    assert resumed.prefetch is None  # the pool is closed when the run stops


def test_checkpoint_holds_model_optimizer_step_rng_and_config(tmp_path):
    run_trainer(tmp_path, "r", 2)
    blob = checkpoint.load_checkpoint(tmp_path / "r" / "last.pt")
    assert set(blob) >= {"model_state_dict", "optimizer", "state", "numpy_rng", "torch_rng", "config"}
    assert blob["state"]["step"] == 2
    assert json.loads(blob["config"])["name"] == "tiny"
    vals = [json.loads(l) for l in (tmp_path / "r" / "log.jsonl").read_text().splitlines()]
    val = [v for v in vals if v["kind"] == "val"]
    assert val and {"val_l2", "val_free_l2", "score"} <= set(val[0])
    assert not any(k.startswith(("s1", "s2")) for k in val[0])  # S1/S2 are never read in training
    text = export.summary(tmp_path / "r")
    assert "step 2, stage 1" in text and "| 2 | 1 |" in text and "no deformation" in text


def test_stage_schedule_and_forced_stage():
    t = tiny_config()["train"]
    assert [schedule.stage_for(s, None, t) for s in [0, 2, 3, 10]] == [1, 1, 2, 2]
    assert schedule.stage_for(0, 2, t) == 2 and schedule.stage_for(100, 1, t) == 1


def test_learning_rate_is_constant_by_default_and_halves_when_asked():
    t = tiny_config(stage1_steps=100)["train"]
    assert schedule.learning_rate(0, 1, t) == schedule.learning_rate(99, 1, t) == t["lr"]
    assert schedule.learning_rate(150, 2, t) == t["lr_stage2"]
    t = tiny_config(stage1_steps=100, lr_halve_every=40)["train"]
    assert [schedule.learning_rate(s, 1, t) / t["lr"] for s in [0, 39, 40, 80]] == [1, 1, 0.5, 0.25]
    assert schedule.learning_rate(100, 2, t) == t["lr_stage2"] and schedule.learning_rate(140, 2, t) == t["lr_stage2"] / 2
    t = tiny_config(stage1_steps=100, lr_halve_every=40, lr_restart=[200, 1e-3])["train"]
    assert schedule.learning_rate(199, 2, t) == t["lr_stage2"] / 4
    assert [schedule.learning_rate(s, 2, t) for s in [200, 239, 240]] == [1e-3, 1e-3, 5e-4]
    t = tiny_config(stage1_steps=100, lr_halve_every=40, lr_restart=[[300, 2e-3], [200, 1e-3]])["train"]
    assert [schedule.learning_rate(s, 2, t) for s in [199, 200, 240, 299, 300, 340]] == \
        [t["lr_stage2"] / 4, 1e-3, 5e-4, 2.5e-4, 2e-3, 1e-3]


def test_frozen_batchnorm_trains_the_inference_function(tmp_path):
    """From freeze_bn_step on, BatchNorm layers run in eval mode (running stats unchanged) while training."""
    pytest.importorskip("nsdp_ref")
    cfg = tiny_config(stage1_steps=10, freeze_bn_step=1)
    trainer = loop.Trainer(cfg, tmp_path / "bn", fake_datasets(), log=lambda *_: None)
    trainer.step()
    bns = [m for m in trainer.model.modules() if isinstance(m, torch.nn.BatchNorm1d)]
    assert bns and all(m.training for m in bns)
    before = [m.running_mean.clone() for m in bns]
    trainer.step()
    assert trainer.state["bn_frozen"] and not any(m.training for m in bns)
    assert all(torch.equal(b, m.running_mean) for b, m in zip(before, bns))
    assert trainer.model.model_deform.decoder.training


def test_stage1_trains_networks_separately():
    """Stage 1's backward loss does not reach the forward net and vice versa (GT canonical feeds it)."""
    cfg = tiny_config()
    rng = np.random.default_rng(6)
    batch = batching.collate([examples.make_example(FakePair(rng), rng, cfg["train"], 64) for _ in range(2)], rng)
    net = FakeNSDP()
    _, terms = model.stage1_losses(net, batch, cfg["train"])
    (terms["backward_surface"] + terms["backward_space"]).backward()
    assert all(p.grad is None for p in net.model_deform.parameters())
    net.zero_grad(set_to_none=True)
    _, terms = model.stage2_losses(net, batch, cfg["train"])
    terms["e2e_surface"].backward()
    assert all(p.grad is not None for p in net.model_canonicalize.parameters())


def test_training_reduces_the_loss(tmp_path):
    cfg = tiny_config(stage1_steps=1000, lr=1e-2, val_every=1000)
    run_trainer(tmp_path, "fit", 60, cfg)
    losses = [l for _, l in train_losses(tmp_path / "fit")]
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:5])


def test_help_runs():
    out = subprocess.run([sys.executable, str(TOOLS / "train.py"), "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "--max-minutes" in out.stdout and "--stage" in out.stdout


def test_reference_model_trains_a_step(tmp_path):
    """The real TD-Nets under the recipe: one step of each stage runs and gives finite losses."""
    pytest.importorskip("nsdp_ref")
    cfg = tiny_config(stage1_steps=1)
    trainer = loop.Trainer(cfg, tmp_path / "ref", fake_datasets(), log=lambda *_: None)
    for _ in range(2):
        terms = trainer.step()
        assert all(np.isfinite(v) for v in terms.values())
    assert trainer.state["stage"] == 2


def test_autocast_auto_uses_bfloat16_only_where_the_cpu_multiplies_it(tmp_path, monkeypatch):
    """train.autocast auto: bfloat16 on a CPU with AVX512-BF16 or AMX-BF16, float32 on one without (where torch
    emulates it, 3.3x slower a step on a Zen 3); the Trainer says which it picked."""
    cpu = torch.device("cpu")
    assert loop.native_bfloat16(cpu, ["avx2", "avx512f", "avx512_bf16"])
    assert loop.native_bfloat16(cpu, ["amx_bf16"])
    assert not loop.native_bfloat16(cpu, ["sse2", "avx", "avx2", "fma"])
    assert not loop.native_bfloat16(torch.device("meta"))
    cfg = tiny_config(stage1_steps=1, autocast="auto")
    for native in (False, True):
        monkeypatch.setattr(loop, "native_bfloat16", lambda device, flags=None: native)
        assert loop.autocast_enabled(cfg["train"], cpu) is native
        with loop.autocast(cfg["train"], cpu):
            assert torch.is_autocast_enabled("cpu") is native
        said = []
        loop.Trainer(cfg, tmp_path / f"auto{native}", fake_datasets(), log=said.append)
        assert f"train.autocast auto: {'bfloat16' if native else 'float32'} on this cpu" in said
    assert loop.autocast_enabled(tiny_config(autocast="bfloat16")["train"], cpu)
    assert not loop.autocast_enabled(tiny_config()["train"], cpu)


def test_bfloat16_autocast_trains_the_real_networks_in_float32_state_close_to_float32(tmp_path):
    """train.autocast: the losses' forward passes in bfloat16 (their matmuls), everything kept in float32; on
    one batch the loss is within a few per cent of the float32 one, and steps train; other values refused."""
    pytest.importorskip("nsdp_ref")
    with pytest.raises(ValueError, match="autocast"):
        tiny_config(autocast="float16")
    cfg = tiny_config(stage1_steps=1, autocast="bfloat16")
    rng = np.random.default_rng(8)
    batch = batching.collate([examples.make_example(FakePair(rng), rng, cfg["train"], 64) for _ in range(2)], rng)
    trainer = loop.Trainer(cfg, tmp_path / "bf16", fake_datasets(), log=lambda *_: None)
    net = trainer.model
    net.eval()  # BatchNorm on its running statistics: the two passes see the same function
    full, _ = model.stage2_losses(net, batch, cfg["train"])
    with loop.autocast(cfg["train"], torch.device("cpu")):
        low, terms = model.stage2_losses(net, batch, cfg["train"])
    assert low.dtype == torch.float32 and all(t.dtype == torch.float32 for t in terms.values())
    assert low.item() != full.item() and abs(low.item() - full.item()) < 0.05 * full.item()
    for _ in range(2):
        assert all(np.isfinite(v) for v in trainer.step().values())
    assert all(p.dtype == torch.float32 for p in net.parameters())
    # The positional MLPs and the per-query MLP stay float32 inside the autocast region, the rest does not.
    kept = {n.rsplit(".", 1)[-1] for n, _ in net.named_modules()} & set(loop.FLOAT32_MODULES)
    assert {"fc_delta", "decoder", "fc_out", "fc_0", "init_enc"} <= kept
    # The whole decoder (cross-attention included) is the float32 function inside the autocast region.
    net_model = net.model_canonicalize
    cloud = torch.randn(1, 64, 3)
    encoding = net_model.encode(cloud)
    queries = torch.randn(1, 9, 3)
    with loop.autocast(cfg["train"], torch.device("cpu")):
        low_encoding = type(encoding)(*[t.bfloat16() for t in encoding])
        inside = net_model.decode(low_encoding, queries.bfloat16())
    assert inside.dtype == torch.float32
    assert torch.equal(inside, net_model.decode(type(encoding)(*[t.bfloat16().float() for t in encoding]),
                                                queries.bfloat16().float()))
    fc_delta = next(m for n, m in net.named_modules() if n.endswith("fc_delta"))
    fc_gamma = next(m for n, m in net.named_modules() if n.endswith("fc_gamma"))
    x = torch.randn(5, 3)
    with loop.autocast(cfg["train"], torch.device("cpu")):
        assert fc_delta(x.bfloat16()).dtype == torch.float32
        assert fc_gamma(fc_delta(x)).dtype == torch.bfloat16
    # The full self-attention's positional MLPs compute in float32 and hand back their output rounded once.
    final = [m for n, m in net.named_modules() if loop.ROUNDED_OUTPUT.search(n)]
    assert final and all(n.endswith("fc_delta") for n, m in net.named_modules() if m in final)
    with loop.autocast(cfg["train"], torch.device("cpu")):
        rounded = final[0](x)
    assert rounded.dtype == torch.bfloat16 and torch.equal(rounded, final[0](x).bfloat16())
    assert final[0](x).dtype == torch.float32  # outside autocast: float32 as always
    assert all(p.grad is None or p.grad.dtype == torch.float32 for p in net.parameters())


def test_fast_knn_is_float32_under_autocast():
    """The training kNN picks the same neighbours inside train.autocast's region as outside it (autocast would
    otherwise run its distance product in bfloat16: 40 % of a cloud's neighbour sets change)."""
    g = torch.Generator().manual_seed(0)
    points = (torch.rand(2, 1616, 3, generator=g) - 0.5) * 0.8
    outside = model.fast_knn(points, points, 16)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        inside = model.fast_knn(points, points, 16)
    assert torch.equal(inside, outside)


def test_fast_knn_finds_the_reference_neighbours():
    geometry = pytest.importorskip("nsdp_ref.geometry")
    g = torch.Generator().manual_seed(7)
    queries, points = torch.randn(2, 1500, 3, generator=g), torch.randn(2, 700, 3, generator=g)
    fast, ref = model.fast_knn(queries, points, 10), geometry.knn(queries, points, 10)
    same_set = (fast.sort(-1).values == ref.sort(-1).values).all(-1)
    assert same_set.float().mean() >= 0.999  # rounding may swap a near-tie at the k-th place
    # self-neighbours of a cloud come first, as the encoder's blocks expect
    assert torch.equal(model.fast_knn(points, points, 1)[..., 0], torch.arange(700).expand(2, 700))


def test_export_writes_a_model_file_naming_data_recipe_and_steps(tmp_path):
    modelfile = pytest.importorskip("nsdp_ref.modelfile")
    cfg = tiny_config(stage1_steps=1)
    trainer = loop.Trainer(cfg, tmp_path / "run", fake_datasets(), log=lambda *_: None)
    trainer.run(max_steps=2)
    out = tmp_path / "m.safetensors"
    export.export(tmp_path / "run", out, train_dataset=FakeDataset(), which="last")
    loaded, meta = modelfile.load_model(str(out))
    assert "synthquad" in meta["nsdp.trained_on"] and "stage 2 (end to end) 1 steps" in meta["nsdp.trained_on"]
    assert "recalibrated" in meta["nsdp.trained_on"]
    state = trainer.model.state_dict()
    exported = loaded.state_dict()
    for name, p in trainer.model.named_parameters():
        assert torch.equal(exported[name], p.detach()), name
    resumed = loop.Trainer(cfg, tmp_path / "run", fake_datasets(), log=lambda *_: None)
    assert resumed.state["step"] == 2 and resumed.state["stage"] == 2
    for name, tensor in resumed.model.state_dict().items():
        assert torch.equal(tensor, state[name]), name


def test_moving_average_of_the_weights_is_kept_resumed_validated_and_exported(tmp_path):
    modelfile = pytest.importorskip("nsdp_ref.modelfile")
    cfg = tiny_config(stage1_steps=1, ema_decay=0.5, val_every=1000)
    trainer = loop.Trainer(cfg, tmp_path / "run", fake_datasets(), log=lambda *_: None)
    start = {n: p.detach().clone() for n, p in trainer.model.named_parameters()}
    trainer.step()
    after_one = {n: p.detach().clone() for n, p in trainer.model.named_parameters()}
    for n in start:  # ema = 0.5 * initial weights + 0.5 * weights after the step
        assert torch.allclose(trainer.ema[n], 0.5 * start[n] + 0.5 * after_one[n]), n
    trainer.step()
    raw = {n: p.detach().clone() for n, p in trainer.model.named_parameters()}
    trainer.validate()  # evaluates the average, then puts the raw weights back
    assert all(torch.equal(p, raw[n]) for n, p in trainer.model.named_parameters())
    assert json.loads((tmp_path / "run" / "log.jsonl").read_text().splitlines()[-1])["weights"] == "ema"
    trainer.save()
    resumed = loop.Trainer(cfg, tmp_path / "run", fake_datasets(), log=lambda *_: None)
    assert all(torch.equal(resumed.ema[n], trainer.ema[n]) for n in raw)
    out = tmp_path / "m.safetensors"
    export.export(tmp_path / "run", out, train_dataset=FakeDataset())
    model, meta = modelfile.load_model(str(out))
    assert "moving average (decay 0.5)" in meta["nsdp.trained_on"]
    exported = model.state_dict()
    assert all(torch.equal(exported[n], trainer.ema[n]) for n in raw)
    assert any(not torch.equal(trainer.ema[n], raw[n]) for n in raw)


def test_calibrated_batchnorm_makes_eval_mode_match_train_mode_on_the_calibration_batch():
    pytest.importorskip("nsdp_ref")
    cfg = tiny_config(calib_pairs=6)
    net = model.build_model(cfg)
    batch = batchnorm.calibration_batch(cfg["train"], 64, FakeDataset())
    net.train()
    with torch.no_grad():
        _, trained = model.end_to_end(net, batch)
    batchnorm.calibrate_batchnorm(net, batch)
    net.eval()
    with torch.no_grad():
        _, inferred = model.end_to_end(net, batch)
    torch.testing.assert_close(inferred, trained, rtol=1e-4, atol=1e-4)


# ---------------------------------------------------------------- issue 19: recipe, selection, resume state

RECIPE = TOOLS / "train_config" / "default-recipe.yaml"


def test_the_default_recipe_ends_in_the_default_runs_config_at_the_documented_stage_steps():
    """The recipe's last stage is runs/real-a256's config (the default model's run), the one before it
    runs/small-a256's (the previous default's), and its stage boundaries are the steps docs/MODEL.md names (and
    the runs' logs show: init records at 11,267 and 27,604; real-a256 began from small-a256's step 29,017)."""
    from nsdp_train.recipe import load_recipe, stage_index
    stages = load_recipe(RECIPE)
    assert [s["start"] for s in stages] == [0, 1853, 4537, 5925, 11000, 11267, 11387, 12201, 15765, 18755,
                                            23352, 27604, 29017]
    # Added since a run began: a resume writes them into its config.json (with the values the recipe has).
    new_keys = {"frame_scale", "knn", "val_split", "resume_precision"}
    new_keys |= {"data", "dt4d_root", "dt4d_splits", "dt4d_interval", "dt4d_pairs", "dt4d_val_sequences"}
    new_keys |= {"real_share", "real_root", "real_augment", "val_real", "val_real_pairs", "cap_handle_vertices",
                 "n_edge_faces", "w_edge", "w_normal", "autocast", "selection_val_max", "edge_faces_by",
                 "calib_real_share"}
    for run_name, step in (("real-a256", 10 ** 9), ("small-a256", 29016)):
        run = json.loads((TOOLS.parent / "runs" / run_name / "config.json").read_text())
        cfg = stages[stage_index(stages, step)]["cfg"]
        assert cfg["model"] == run["model"], run_name
        assert {k: v for k, v in cfg["train"].items() if k not in new_keys} == \
            {k: v for k, v in run["train"].items() if k not in new_keys}, run_name
        assert all(run["train"][k] == cfg["train"][k] for k in new_keys & run["train"].keys()), run_name
    last = stages[-1]["cfg"]
    assert last["train"]["frame_scale"] == "source" and last["train"]["knn"] == "product"
    assert last["train"]["real_share"] == 0.5 and stages[-2]["cfg"]["train"].get("real_share", 0) == 0
    a192 = json.loads((TOOLS.parent / "runs" / "small-a192" / "config.json").read_text())
    assert stages[stage_index(stages, 27603)]["cfg"]["model"] == a192["model"]
    small = json.loads((TOOLS.parent / "runs" / "small" / "config.json").read_text())
    assert stages[stage_index(stages, 18754)]["cfg"]["model"] == small["model"]
    assert stages[0]["cfg"]["model"]["encoder_kwargs"]["npoints_per_layer"] == [1024, 192, 64]
    assert stage_index(stages, 10 ** 9) == len(stages) - 1  # the last stage trains on


def test_recipe_stages_name_only_their_changes(tmp_path):
    from nsdp_train.recipe import load_recipe
    (tmp_path / "r.yaml").write_text("stages:\n  - {until: 2, model: {encoder_kwargs: {a: 1}, decoder_kwargs: {}}}\n"
                                     "  - {until: 4, model: {encoder_kwargs: {a: 2}, decoder_kwargs: {}}}\n")
    with pytest.raises(ValueError, match="model_overrides"):
        load_recipe(tmp_path / "r.yaml")
    (tmp_path / "r.yaml").write_text("stages:\n  - {until: 2, model: {encoder_kwargs: {a: 1, b: 1}, decoder_kwargs: {}},"
                                     " train: {lr: 0.1}}\n"
                                     "  - {model_overrides: {encoder_kwargs: {a: 2}}, train: {seed: 3}}\n")
    first, second = load_recipe(tmp_path / "r.yaml")
    assert second["cfg"]["model"]["encoder_kwargs"] == {"a": 2, "b": 1}
    assert second["cfg"]["train"]["lr"] == 0.1 and second["cfg"]["train"]["seed"] == 3
    assert second["start"] == 2 and second["until"] is None


def test_a_recipe_run_hands_over_between_stages_and_resumes(tmp_path):
    """Stage 2 changes the anchors (no tensor shape) and a train key; the run resumes where it stopped."""
    from nsdp_train.recipe import RecipeRun, load_recipe
    cfg = tiny_config(resume_precision="float32")
    recipe = {"name": "tiny", "stages": [
        {"name": "a", "until": 2, "model": cfg["model"], "train": {k: cfg["train"][k] for k in
                                                                   ("batch_size", "n_surface", "n_space", "val_pairs",
                                                                    "log_every", "val_every", "stage1_steps",
                                                                    "resume_precision")}},
        {"name": "b", "model_overrides": {"encoder_kwargs": {"npoints_per_layer": [64, 16, 12]}},
         "train": {"lr": 1e-4}}]}
    import yaml
    (tmp_path / "r.yaml").write_text(yaml.safe_dump(recipe))
    stages = load_recipe(tmp_path / "r.yaml")
    run = RecipeRun(stages, tmp_path / "run", log=lambda *_: None, open_datasets=lambda _t: fake_datasets())
    assert run.run(max_steps=3) == 3
    assert RecipeRun(stages, tmp_path / "run", log=lambda *_: None,
                     open_datasets=lambda _t: fake_datasets()).run(max_steps=4) == 4
    records = [json.loads(l) for l in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert [(r["step"], r["name"]) for r in records if r["kind"] == "stage"] == [(0, "a"), (2, "b")]
    assert [r["step"] for r in records if r["kind"] == "train"] == [1, 2, 3, 4]
    assert [r["lr"] for r in records if r["kind"] == "train"] == [cfg["train"]["lr"]] * 2 + [1e-4] * 2
    blob = checkpoint.load_checkpoint(tmp_path / "run" / "last.pt")
    assert json.loads(blob["config"])["model"]["encoder_kwargs"]["npoints_per_layer"] == [64, 16, 12]


def test_training_never_reads_s1_or_s2():
    with pytest.raises(ValueError, match="not S1/S2"):
        tiny_config(val_split="s1")
    trainer = loop.Trainer(tiny_config(), "/tmp/nsdp-unused", {"train": FakeDataset()}, model_factory=FakeNSDP,
                           log=lambda *_: None)
    assert trainer.val_sets == {}  # no val split given: no validation, and nothing else is read


def test_export_writes_the_checkpoint_chosen_on_validation(tmp_path):
    cfg = tiny_config(stage1_steps=1, val_every=1)
    trainer = loop.Trainer(cfg, tmp_path / "run", fake_datasets(), model_factory=FakeNSDP, log=lambda *_: None)
    trainer.run(max_steps=4)
    vals = [json.loads(l) for l in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    scores = {r["step"]: r["score"] for r in vals if r["kind"] == "val"}
    best = min(scores, key=scores.get)
    assert trainer.state["best"]["step"] == best
    blob = checkpoint.load_checkpoint(tmp_path / "run" / "best.pt")
    assert blob["state"]["step"] == best and blob["selection"]["split"] == "val"
    assert export.export_source(tmp_path / "run") == tmp_path / "run" / "best.pt"
    assert export.export_source(tmp_path / "run", "last") == tmp_path / "run" / "last.pt"
    assert "chosen on synthquad val" in export.trained_on(cfg, blob["state"], "raw", blob["selection"])


def test_selection_val_max_keeps_best_pt_among_validations_whose_synthquad_l2_stays_under_it(tmp_path):
    """train.selection_val_max: a validation whose val l2 + val_free l2 is above it never becomes best.pt,
    whatever its score; none eligible leaves no best.pt (and the log says so) rather than failing."""
    from nsdp_train import validation
    metrics = {"val_l2": 0.001, "val_free_l2": 0.009, "val-real_l2": 0.01, "val-real_free_l2": 0.04}
    assert validation.selectable(metrics, tiny_config()["train"])
    assert validation.selectable(metrics, tiny_config(selection_val_max=0.0101)["train"])
    assert not validation.selectable(metrics, tiny_config(selection_val_max=0.0099)["train"])
    free = loop.Trainer(tiny_config(stage1_steps=1, val_every=1), tmp_path / "free", fake_datasets(),
                        model_factory=FakeNSDP, log=lambda *_: None)
    free.run(max_steps=4)
    vals = [json.loads(l) for l in (tmp_path / "free" / "log.jsonl").read_text().splitlines() if '"val"' in l]
    sums = sorted(r["val_l2"] + r["val_free_l2"] for r in vals)
    limit = sums[len(sums) // 2]  # about half of the same run's validations qualify
    cfg = tiny_config(stage1_steps=1, val_every=1, selection_val_max=limit)
    trainer = loop.Trainer(cfg, tmp_path / "run", fake_datasets(), model_factory=FakeNSDP, log=lambda *_: None)
    trainer.run(max_steps=4)
    vals = [json.loads(l) for l in (tmp_path / "run" / "log.jsonl").read_text().splitlines() if '"val"' in l]
    eligible = {r["step"]: r["score"] for r in vals if r["selectable"]}
    assert eligible and len(eligible) < len(vals)
    assert all(r["selectable"] == (r["val_l2"] + r["val_free_l2"] <= limit) for r in vals)
    assert trainer.state["best"]["step"] == min(eligible, key=eligible.get)
    none = loop.Trainer(tiny_config(stage1_steps=1, val_every=1, selection_val_max=0.0), tmp_path / "none",
                        fake_datasets(), model_factory=FakeNSDP, log=lambda *_: None)
    none.run(max_steps=2)
    assert "best" not in none.state and not (tmp_path / "none" / "best.pt").exists()


def test_compact_resume_state_is_smaller_loads_like_the_old_format_and_resumes_close(tmp_path):
    cfg = tiny_config(ema_decay=0.9, val_every=1000, resume_precision="bfloat16")
    exact = tiny_config(ema_decay=0.9, val_every=1000, resume_precision="float32")
    run_trainer(tmp_path, "compact", 3, cfg)
    run_trainer(tmp_path, "exact", 3, exact)
    small, big = (tmp_path / "compact" / "last.pt").stat().st_size, (tmp_path / "exact" / "last.pt").stat().st_size
    assert small < big
    a = checkpoint.load_checkpoint(tmp_path / "compact" / "last.pt")
    b = checkpoint.load_checkpoint(tmp_path / "exact" / "last.pt")
    assert "format" not in b and a["format"] == 2 and set(a) - {"format"} == set(b)
    for name, t in b["model_state_dict"].items():
        assert torch.equal(a["model_state_dict"][name], t)
    for name, t in b["ema"].items():
        torch.testing.assert_close(a["ema"][name], t, rtol=0, atol=1e-6)
    for k, s in b["optimizer"]["state"].items():
        for m in ("exp_avg", "exp_avg_sq"):
            assert a["optimizer"]["state"][k][m].dtype == torch.float32
            torch.testing.assert_close(a["optimizer"]["state"][k][m], s[m], rtol=1e-2, atol=1e-12)
    run_trainer(tmp_path, "compact", 6, cfg)
    run_trainer(tmp_path, "exact", 6, exact)
    np.testing.assert_allclose([l for _, l in train_losses(tmp_path / "compact")],
                               [l for _, l in train_losses(tmp_path / "exact")], rtol=1e-3)


def test_a_resume_drops_the_log_records_it_redoes(tmp_path):
    cfg = tiny_config(resume_precision="float32", val_every=1000)
    run_trainer(tmp_path, "r", 2, cfg)
    with open(tmp_path / "r" / "log.jsonl", "a") as f:  # logged after the last checkpoint, then killed
        f.write(json.dumps({"kind": "train", "step": 3, "loss": 1.0}) + "\n")
    run_trainer(tmp_path, "r", 4, cfg)
    assert [s for s, _ in train_losses(tmp_path / "r")] == [1, 2, 3, 4]


def test_the_training_knn_is_the_models_own_not_the_references():
    pytest.importorskip("nsdp_ref")
    from nsdp_ref import NSDP, Config, geometry
    trained = model.build_model(tiny_config())
    assert trained.model_canonicalize.encoder.knn is model.fast_knn
    assert model.build_model(tiny_config(knn="exact")).model_deform.decoder.knn is model.exact_topk_knn
    plain = NSDP(Config.from_dict(config.net_config(tiny_config())))
    assert plain.model_canonicalize.encoder.knn is geometry.knn and plain.model_deform.decoder.knn is geometry.knn
    import nsdp_ref.model
    assert not hasattr(nsdp_ref.model, "knn")  # no module-level name left for anyone to replace


# ---------------------------------------------------------------- issue 25: real animals, cap, edge term

def test_appended_handle_vertices_are_capped_at_the_cloud_size_in_farthest_point_order():
    rng = np.random.default_rng(8)
    pts = rng.normal(size=(50, 3))
    mask = np.ones(50, bool)
    idx = examples.appended_handles(mask, pts, 10, cap=True)
    assert len(idx) == 10 and idx[0] == 0 and len(set(idx.tolist())) == 10
    # each pick is the point farthest from those before it
    for i in range(1, 10):
        d = np.min(((pts[:, None] - pts[idx[:i]][None]) ** 2).sum(-1), axis=1)
        assert d[idx[i]] == pytest.approx(d.max())
    assert len(examples.appended_handles(mask, pts, 10, cap=False)) == 50
    assert len(examples.appended_handles(mask, pts, 64, cap=True)) == 50


def test_edge_queries_are_triangle_corners_and_the_edge_term_ignores_a_translation():
    cfg = tiny_config(n_edge_faces=6, w_edge=2.0, n_handle_queries=4)["train"]
    rng = np.random.default_rng(9)
    pair = FakePair(rng)
    ex = examples.make_example(pair, rng, cfg, 64, examples.release_handles(pair.regions))
    assert ex["query_source"].shape == (64 + 18 + 4, 3) and ex["n_edge"] == 18
    corners = ex["query_target"][64:82].reshape(6, 3, 3)
    for tri in corners:  # three vertices of one face of the target pose
        hit = [np.flatnonzero(np.linalg.norm(pair.target - p, axis=1) < 1e-6) for p in tri]
        assert all(len(h) for h in hit)
        assert any(set(f) == {h[0] for h in hit} for f in pair.faces.tolist())
    batch = batching.collate([ex], rng)
    target = batch["query_target"]
    pred = target.clone()
    pred[:, 64:82] += torch.tensor([0.3, -0.2, 0.1])  # every corner moved alike: no edge changes
    assert model.edge_error(pred, target, 18, 4).item() == pytest.approx(0.0, abs=1e-10)
    surface, space, handle = model.squared_error(pred, target, 32, 4, 18)
    assert surface == 0 and space == 0 and handle == 0  # the corner rows count in no other term
    pred[:, 64] += torch.tensor([0.1, 0.0, 0.0])  # one corner off: two of its triangle's edges change by 0.1
    assert model.edge_error(pred, target, 18, 4).item() == pytest.approx(2 * 0.01 / 18, rel=1e-5)
    _, terms = model.stage2_losses(FakeNSDP(), batch, cfg)
    assert "e2e_edge" in terms


def test_edge_faces_by_count_draws_every_face_alike_and_by_area_follows_the_area():
    # one big triangle and 99 tiny ones: by area nearly every draw is the big one, by count about 1 %
    tiny = [[0.0, 0, 0], [1e-3, 0, 0], [0, 1e-3, 0]]
    verts = np.array([[0.0, 0, 0], [10, 0, 0], [0, 10, 0]] + [[x + i, y + 20, z] for i in range(99) for x, y, z in tiny])
    faces = np.arange(len(verts)).reshape(-1, 3)
    poses = [verts, verts * 2, verts * 3]
    big = lambda rows: np.mean([np.abs(rows[3 * i:3 * i + 3] - verts[:3]).max() == 0 for i in range(len(rows) // 3)])
    by_area = examples.edge_queries(poses, faces, 2000, np.random.default_rng(1))
    by_count = examples.edge_queries(poses, faces, 2000, np.random.default_rng(1), by="count")
    assert big(by_area[0]) > 0.99 and big(by_count[0]) < 0.03
    assert np.array_equal(by_count[1], 2 * by_count[0]) and np.array_equal(by_count[2], 3 * by_count[0])
    with pytest.raises(ValueError, match="edge_faces_by"):
        examples.edge_queries(poses, faces, 4, np.random.default_rng(1), by="volume")


def test_the_normal_term_sees_a_tilted_triangle_not_a_moved_one_and_weights_select_the_terms():
    target = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]] * 2 + [[5.0, 5, 5]]).reshape(1, 7, 3)
    pred = target.clone()
    pred[:, :6] = pred[:, :6] * 0.5 + torch.tensor([0.2, 0.1, -0.3])  # scaled and moved: normals unchanged
    assert model.normal_error(pred, target, 6, 1).item() == pytest.approx(0.0, abs=1e-7)
    theta = 0.3  # the first triangle turned by theta about the x axis: 1 - cos(theta) over two triangles
    c, s = np.cos(theta), np.sin(theta)
    pred[:, 2] = pred[:, 0] + 0.5 * torch.tensor([0.0, c, s], dtype=torch.float32)
    assert model.normal_error(pred, target, 6, 1).item() == pytest.approx((1 - c) / 2, rel=1e-5)
    pred[:, 3:6] = pred[:, 3:4]  # a collapsed triangle counts as 1, with a finite gradient
    pred.requires_grad_(True)
    err = model.normal_error(pred, target, 6, 1)
    err.backward()
    assert err.item() == pytest.approx((1 - c + 1) / 2, rel=1e-5) and torch.isfinite(pred.grad).all()
    assert pred.grad[0, 6].abs().max() == 0  # the handle row takes no part
    cfg = tiny_config(n_edge_faces=2, w_edge=2.0, w_normal=0.5)["train"]
    loss, terms = model.smoothness(cfg, pred.detach(), target, 6, 1)
    assert set(terms) == {"edge", "normal"}
    assert loss.item() == pytest.approx(2.0 * terms["edge"].item() + 0.5 * terms["normal"].item(), rel=1e-6)
    assert set(model.smoothness({**cfg, "w_normal": 0.0}, pred.detach(), target, 6, 1)[1]) == {"edge"}


def test_the_mixed_training_data_draws_real_pairs_at_their_share():
    from nsdp_train.data import Mixed

    class Tagged:
        def __init__(self, tag):
            self.tag, self.identities = tag, [tag]

        def sample_pair(self, rng):
            return self.tag
    mixed = Mixed(Tagged("synthetic"), Tagged("real"), 0.3)
    rng = np.random.default_rng(0)
    draws = [mixed.sample_pair(rng) for _ in range(4000)]
    assert abs(draws.count("real") / 4000 - 0.3) < 0.03
    assert mixed.identities == ["synthetic", "real"]


def test_calibration_pairs_keep_their_real_share_when_training_draws_none():
    from nsdp_train.data import Mixed, calibration_dataset

    class Tagged:
        def __init__(self, tag):
            self.tag, self.identities = tag, [tag]

        def sample_pair(self, rng):
            return self.tag + str(rng.integers(1000))
    synthetic, real = Tagged("synthetic"), Tagged("real")
    mixed = Mixed(synthetic, real, 0.5)
    assert calibration_dataset(mixed, {"calib_real_share": None}) is mixed
    assert calibration_dataset(synthetic, {"calib_real_share": None}) is synthetic
    assert calibration_dataset(mixed, {"calib_real_share": 0.0}) is synthetic
    # A synthquad-only phase calibrated as its mixed run was: the same pairs, drawn the same way.
    for train in (synthetic, Mixed(synthetic, real, 0.2)):
        calib = calibration_dataset(train, {"calib_real_share": 0.5}, real=real)
        rng_a, rng_b = np.random.default_rng(7), np.random.default_rng(7)
        assert [calib.sample_pair(rng_a) for _ in range(50)] == [mixed.sample_pair(rng_b) for _ in range(50)]
    with pytest.raises(ValueError, match="calib_real_share"):
        tiny_config(calib_real_share=1.0)


def test_selection_adds_val_real_when_the_run_validates_on_it():
    from nsdp_train.validation import selection_label, selection_score
    metrics = {"val_l2": 1.0, "val_free_l2": 2.0}
    assert selection_score(metrics) == 3.0
    assert selection_score({**metrics, "val-real_l2": 4.0, "val-real_free_l2": 8.0}) == 15.0
    assert selection_label(tiny_config()["train"]) == "val"
    assert selection_label(tiny_config(val_real=True)["train"]) == "val+val-real"


def test_an_exported_model_names_the_real_animals_and_both_selection_splits():
    cfg = tiny_config(real_share=0.5, val_real=True)
    said = export.trained_on(cfg, {"step": 3, "elapsed_s": 0.0}, "raw", {"split": "val+val-real", "score": 0.25})
    assert "for 0.5 of the training pairs, the train species of the rigged real animals (Quaternius, CC0" in said
    assert "the val-real species held out" in said
    assert "chosen on val+val-real (synthquad's val split and the held-out real animals)" in said
    plain = export.trained_on(tiny_config(), {"step": 3, "elapsed_s": 0.0}, "raw", {"split": "val", "score": 0.25})
    assert "real animals" not in plain and "chosen on synthquad val: the lowest sum" in plain
