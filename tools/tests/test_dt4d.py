"""The DeformingThings4D data path (tools/nsdp_train/dt4d.py) on small generated `.anime` files and split lists,
and a 2-process DDP run of tools/train.py on them (gloo on CPU; needs torch, skipped without it)."""

import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from nsdp_train import dt4d
from nsdp_train.examples import REGION_NAMES, make_example

TOOLS = Path(__file__).resolve().parents[1]

# ---------------------------------------------------------------- a generated DeformingThings4D-like folder

SEEN = {"bearAAA": (8, 12, (0.35, 1.0, 0.5)), "foxBB": (6, 10, (0.25, 0.9, 0.4))}  # n_lat, n_lon, radii
UNSEEN = {"wolfCC": (7, 11, (0.3, 1.1, 0.45))}
MOTIONS = {  # sequence -> frames
    "bearAAA_Idle": 7, "bearAAA_Walk": 10, "bearAAA_Run": 4, "bearAAA_Swim": 7, "bearAAA_Jump": 5,
    "foxBB_Idle": 6, "foxBB_Walk": 9, "foxBB_Trot": 7, "foxBB_Swim": 4, "foxBB_Sit": 3,
    "wolfCC_Idle": 5, "wolfCC_Walk": 8,
}
LISTS = {
    "identity_seen": ["bearAAA_Idle", "foxBB_Idle"],
    "identity_unseen": ["wolfCC_Idle"],
    # bearAAA_Swim is also an S1 sequence: training must leave it out
    "train_seen": ["bearAAA_Walk", "bearAAA_Run", "bearAAA_Jump", "bearAAA_Idle", "bearAAA_Swim", "foxBB_Walk",
                   "foxBB_Trot", "foxBB_Idle", "foxBB_Sit"],
    "test_unseen_motions": ["bearAAA_Swim", "foxBB_Swim"],
    "test_unseen_identities": ["wolfCC_Walk", "wolfCC_Idle"],
}


def ellipsoid(n_lat, n_lon, radii):
    """A closed uv-sphere mesh scaled to `radii`, outward-facing."""
    verts = [[0.0, 0.0, 1.0]]
    for i in range(1, n_lat):
        th = np.pi * i / n_lat
        verts += [[np.sin(th) * np.cos(2 * np.pi * j / n_lon), np.sin(th) * np.sin(2 * np.pi * j / n_lon),
                   np.cos(th)] for j in range(n_lon)]
    verts.append([0.0, 0.0, -1.0])
    ring = lambda i, j: 1 + (i - 1) * n_lon + (j % n_lon)  # noqa: E731
    faces = [[0, ring(1, j), ring(1, j + 1)] for j in range(n_lon)]
    for i in range(1, n_lat - 1):
        for j in range(n_lon):
            a, b, c, d = ring(i, j), ring(i, j + 1), ring(i + 1, j), ring(i + 1, j + 1)
            faces += [[a, c, b], [b, c, d]]
    last = len(verts) - 1
    faces += [[last, ring(n_lat - 1, j + 1), ring(n_lat - 1, j)] for j in range(n_lon)]
    return np.array(verts) * radii, np.array(faces)


def animation(rest, n_frames, phase):
    """Frames of a bending, drifting body (metres-like units, far from model space)."""
    frames = []
    for k in range(n_frames):
        t = k / max(1, n_frames - 1)
        v = rest.copy()
        v[:, 2] += 0.2 * np.sin(2.0 * v[:, 1] + 3.0 * t + phase)
        v[:, 0] += 0.1 * t * v[:, 1]
        frames.append(40.0 * v + [1.0, 2.0 * t, 3.0])
    return np.array(frames)


def make_dt4d(root):
    """root/animals/SEQ/SEQ.anime and root/splits/*.lst; returns (animals, splits)."""
    animals, splits = Path(root) / "animals", Path(root) / "splits"
    splits.mkdir(parents=True)
    for seq, n_frames in MOTIONS.items():
        ident = dt4d.identity_of(seq)
        rest, faces = ellipsoid(*{**SEEN, **UNSEEN}[ident])
        (animals / seq).mkdir(parents=True)
        dt4d.write_anime(animals / seq / f"{seq}.anime", animation(rest, n_frames, len(seq)), faces)
    for name, names in LISTS.items():
        (splits / f"{name}.lst").write_text("\n".join(names) + "\n")
    return animals, splits


# a model small enough for a few CPU steps
TINY_MODEL = {"encoder_kwargs": {"npoints_per_layer": [64, 16, 8], "nneighbor": 8, "nneighbor_reduced": 4,
                                 "nfinal_transformers": 1, "d_transformer": 16, "d_reduced": 8, "full_SA": True},
              "decoder_kwargs": {"dim_inp": 16, "dim": 16, "nneigh": 4, "hidden_dim": 16, "n_blocks": 2,
                                 "out_dim": 3}}


@pytest.fixture
def dt4d_dir(tmp_path):
    return make_dt4d(tmp_path)


def dataset(dirs, split, **kw):
    return dt4d.Dataset(split, dirs[0], dirs[1], **{"val_sequences": 2, "log": lambda m: None, **kw})


# ---------------------------------------------------------------- .anime

def test_anime_layout_is_the_documented_one(tmp_path):
    """A file packed by hand as DeformingThings4D's README lays it out reads back: frame k = frame 0 + offset k-1."""
    v0 = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float32)
    faces = [[0, 1, 2], [0, 2, 3], [0, 3, 1]]
    offsets = np.arange(2 * 4 * 3, dtype=np.float32).reshape(2, 4, 3) / 8
    blob = struct.pack("<3i", 3, 4, 3) + v0.tobytes() + struct.pack("<9i", *sum(faces, [])) + offsets.tobytes()
    path = tmp_path / "x.anime"
    path.write_bytes(blob)
    anime = dt4d.read_anime(path)
    assert anime.n_frames == 3 and anime.faces.tolist() == faces
    np.testing.assert_array_equal(anime.frame(0), v0)
    np.testing.assert_array_equal(anime.frame(2), v0 + offsets[1])  # from frame 0, not from frame 1


def test_anime_round_trips(tmp_path):
    rest, faces = ellipsoid(5, 7, (0.3, 1.0, 0.5))
    frames = animation(rest, 6, 0.3).astype(np.float32)
    dt4d.write_anime(tmp_path / "a.anime", frames, faces)
    anime = dt4d.read_anime(tmp_path / "a.anime")
    assert anime.n_frames == 6 and np.array_equal(anime.faces, faces)
    for k in range(6):
        np.testing.assert_allclose(anime.frame(k), frames[k], atol=1e-5)
    np.testing.assert_array_equal(anime.frame(0), frames[0])
    one = tmp_path / "one.anime"  # a single frame: no offsets at all
    dt4d.write_anime(one, frames[:1], faces)
    assert dt4d.read_anime(one).n_frames == 1 and one.stat().st_size == 12 + 4 * 3 * (len(rest) + len(faces))


def test_malformed_anime_files_are_refused_with_the_reason(tmp_path):
    rest, faces = ellipsoid(4, 6, (1, 1, 1))
    good = tmp_path / "good.anime"
    dt4d.write_anime(good, animation(rest, 3, 0.0), faces)
    cut = tmp_path / "cut.anime"
    cut.write_bytes(good.read_bytes()[:-4])
    with pytest.raises(dt4d.AnimeError, match="bytes, but nf=3"):
        dt4d.read_anime(cut)
    bad = tmp_path / "bad.anime"
    dt4d.write_anime(bad, animation(rest, 3, 0.0), np.where(faces == 0, len(rest), faces))
    with pytest.raises(dt4d.AnimeError, match="outside 0.."):
        dt4d.read_anime(bad)
    tiny = tmp_path / "tiny.anime"
    tiny.write_bytes(b"\x01\x00")
    with pytest.raises(dt4d.AnimeError, match="header"):
        dt4d.read_anime(tiny)
    with pytest.raises(IndexError):
        dt4d.read_anime(good).frame(3)


# ---------------------------------------------------------------- splits and pairs

def test_splits_follow_the_release_lists(dt4d_dir):
    train, val = dataset(dt4d_dir, "train"), dataset(dt4d_dir, "val")
    s1, s2 = dataset(dt4d_dir, "s1"), dataset(dt4d_dir, "s2")
    listed = [s for s in LISTS["train_seen"] if s not in LISTS["test_unseen_motions"]]
    assert len(val.sequences) == 2 and sorted(train.sequences + val.sequences) == sorted(listed)
    assert not set(train.sequences) & set(val.sequences)
    assert "bearAAA_Swim" not in train.sequences + val.sequences  # an S1 sequence is never trained on
    assert sorted(s1.sequences) == sorted(LISTS["test_unseen_motions"])
    assert sorted(s2.sequences) == sorted(LISTS["test_unseen_identities"]) and s2.identities == ["wolfCC"]
    assert set(train.identities) <= set(SEEN)
    # the held-out choice depends on the names and the seed only, not on the list's order
    assert dt4d.held_out_for_val(listed, 2, 0) == dt4d.held_out_for_val(listed[::-1], 2, 0)
    assert dt4d.held_out_for_val(listed, 2, 0) != dt4d.held_out_for_val(listed, 2, 1) or len(listed) < 3


def test_test_protocol_pairs_frame_zero_with_each_kept_frame(dt4d_dir):
    s1 = dataset(dt4d_dir, "s1", interval=3)
    assert s1.kept_frames("bearAAA_Swim") == [0, 3, 6]
    assert s1.pairs_list() == [(s, 0, k) for s in s1.sequences for k in s1.kept_frames(s)[1:]]
    assert ("foxBB_Swim", 0, 3) in s1.pairs_list() and len(s1.pairs_list()) == 2 + 1
    rng = np.random.default_rng(0)
    drawn = {(p.identity, p.motion, p.times) for p in (s1.sample_pair(rng) for _ in range(60))}
    assert drawn == {("bearAAA", "Swim", (0, 3)), ("bearAAA", "Swim", (0, 6)), ("foxBB", "Swim", (0, 3))}


def test_training_pairs_are_two_kept_frames_or_the_canonical_pose_and_one(dt4d_dir):
    rng = np.random.default_rng(1)
    train = dataset(dt4d_dir, "train", interval=3)
    times = [train.sample_pair(rng).times for _ in range(200)]
    assert all(i % 3 == 0 and j % 3 == 0 for i, j in times)
    assert any(i != j for i, j in times) and any(i == j for i, j in times) and any(i > j for i, j in times)
    stage1 = dataset(dt4d_dir, "train", interval=3, pairs="canonical")
    assert all(p.times[0] == p.times[1] for p in (stage1.sample_pair(rng) for _ in range(50)))
    with pytest.raises(ValueError, match="dt4d_pairs"):
        dataset(dt4d_dir, "train", pairs="other")


def test_a_pair_is_in_model_space_with_the_canonical_pose_of_its_identity(dt4d_dir):
    from synthquad.space import model_scale, surface_centroid
    train = dataset(dt4d_dir, "train")
    pair = train.pair("bearAAA_Walk", 3, 9)
    anime = dt4d.read_anime(dt4d_dir[0] / "bearAAA_Walk" / "bearAAA_Walk.anime")
    src, tgt = anime.frame(3).astype(np.float64), anime.frame(9).astype(np.float64)
    scale = model_scale(src, anime.faces)
    np.testing.assert_allclose(pair.source, (src - surface_centroid(src, anime.faces)) * scale, atol=1e-5)
    np.testing.assert_allclose(pair.target, (tgt - surface_centroid(tgt, anime.faces)) * scale, atol=1e-5)
    assert model_scale(pair.source.astype(np.float64), pair.faces) == pytest.approx(1.0, rel=1e-4)
    rest = dt4d.read_anime(dt4d_dir[0] / "bearAAA_Idle" / "bearAAA_Idle.anime").frame(0).astype(np.float64)
    np.testing.assert_allclose(pair.canonical, (rest - surface_centroid(rest, anime.faces))
                               * model_scale(rest, anime.faces), atol=1e-5)
    assert pair.identity == "bearAAA" and pair.body_type == "bear" and pair.motion == "Walk"
    assert set(REGION_NAMES) | {"feet"} <= set(pair.regions) and pair.regions["head"].any()
    # the examples machinery of synthquad training takes it as it is
    tcfg = {"release_handle_prob": 0.5, "max_random_regions": 3, "max_random_patches": 3,
            "patch_radius": [0.04, 0.15], "append_handle_vertices": True, "n_surface": 16, "n_space": 16,
            "space_sigmas": [0.02, 0.1], "n_handle_queries": 4}
    ex = make_example(pair, np.random.default_rng(2), tcfg, 32)
    assert ex["cloud_source"].shape[1] == 3 and ex["query_target"].shape == (16 + 16 + 4, 3)


def test_a_sequence_that_does_not_fit_its_canonical_mesh_is_left_out_with_a_warning(dt4d_dir):
    animals, _ = dt4d_dir
    rest, faces = ellipsoid(5, 5, (1, 1, 1))
    dt4d.write_anime(animals / "foxBB_Trot" / "foxBB_Trot.anime", animation(rest, 4, 0.0), faces)
    os.remove(animals / "foxBB_Sit" / "foxBB_Sit.anime")
    said = []
    train = dt4d.Dataset("train", *dt4d_dir, val_sequences=0, log=said.append)
    assert "foxBB_Trot" not in train.sequences and "foxBB_Sit" not in train.sequences
    assert any("foxBB_Trot" in m and "triangles differ" in m for m in said) and any("foxBB_Sit" in m for m in said)


def test_missing_split_lists_name_the_folder_to_give(tmp_path):
    with pytest.raises(SystemExit, match="data/splits/deform4d"):
        dt4d.Dataset("train", tmp_path, tmp_path / "nowhere")


def test_the_config_switch_opens_dt4d(dt4d_dir):
    from nsdp_train import config, data, recipe
    stages = recipe.load_recipe(TOOLS / "train_config" / "dt4d-release-recipe.yaml")
    cfg = stages[0]["cfg"]
    assert [s["cfg"]["train"]["dt4d_pairs"] for s in stages] == ["canonical", "arbitrary"]
    assert [s["cfg"]["train"]["batch_size"] for s in stages] == [16, 8]
    t = dict(cfg["train"], dt4d_root=str(dt4d_dir[0]), dt4d_splits=str(dt4d_dir[1]), dt4d_val_sequences=2)
    ds = data.open_dataset("val", t, log=lambda m: None)
    assert isinstance(ds, dt4d.Dataset) and len(ds.sequences) == 2
    assert cfg["model"]["encoder_kwargs"]["npoints_per_layer"] == [5000, 500, 100]
    with pytest.raises(ValueError, match="train.data"):
        config.complete_config({"model": cfg["model"], "train": {"data": "dt4"}})


def test_the_schedule_printer_counts_the_pairs_of_each_split(dt4d_dir, tmp_path, capsys):
    stages = [{"name": "one", "until": 7200, "model": TINY_MODEL,
               "train": {"data": "dt4d", "dt4d_root": str(dt4d_dir[0]), "dt4d_splits": str(dt4d_dir[1]),
                         "dt4d_val_sequences": 2, "stage1_steps": 600}},
              {"name": "two", "until": 7200 + 450000}]
    recipe_path = tmp_path / "r.yaml"
    recipe_path.write_text(json.dumps({"name": "r", "stages": stages}))
    dt4d.main(["--recipe", str(recipe_path)])
    out = capsys.readouterr().out
    train = dataset(dt4d_dir, "train")
    n = sum(len(train.kept_frames(s)) for s in train.sequences)
    assert f"train: {len(train.sequences)} sequences of 2 identities, {n} canonical pairs" in out
    assert "s2: 2 sequences of 1 identities, 3 pairs" in out  # wolfCC_Walk: frames 3, 6; wolfCC_Idle: 3
    assert dt4d.release_schedule(n)["stage1_steps"] == 600 * -(-n // 16)
    assert "edit it to match" in out


def test_an_exported_model_says_it_was_trained_on_dt4d():
    pytest.importorskip("torch")
    from nsdp_train import export, recipe
    cfg = recipe.load_recipe(TOOLS / "train_config" / "dt4d-release-recipe.yaml")[0]["cfg"]
    said = export.trained_on(cfg, {"step": 10, "elapsed_s": 0.0}, "raw", {"split": "val", "score": 0.5})
    assert said.startswith("DeformingThings4D animals, the release's train_seen sequences less 40 held out")
    assert "chosen on DeformingThings4D val" in said and "synthquad" not in said


def test_ranks_share_out_one_global_batch(dt4d_dir):
    pytest.importorskip("torch")
    from nsdp_train import config, distributed
    tcfg = config.complete_config({"model": TINY_MODEL, "train": {"n_surface": 8, "n_space": 8}})["train"]
    train = dataset(dt4d_dir, "train")
    whole = distributed.shard_arrays_for_step(train, tcfg, 16, 5, 0, 4)
    halves = [distributed.shard_arrays_for_step(train, tcfg, 16, 5, first, 2) for first in (0, 2)]
    glued = np.concatenate([h["query_target"] for h in halves])
    np.testing.assert_array_equal(whole["query_target"], glued)  # the same examples, however many ranks
    assert not np.array_equal(halves[0]["query_target"], halves[1]["query_target"])
    assert not np.array_equal(whole["query_target"],
                              distributed.shard_arrays_for_step(train, tcfg, 16, 6, 0, 4)["query_target"])
    # data workers make the same share ahead (a forked worker per rank, as GPU runs use them)
    from nsdp_train.workers import Prefetcher
    ahead = Prefetcher(train, tcfg, 16, 1, 5, shard=(2, 2))
    try:
        np.testing.assert_array_equal(ahead.get()["query_target"].numpy(), halves[1]["query_target"])
    finally:
        ahead.close()
    with pytest.raises(SystemExit, match="split evenly"):
        distributed.Distributed(0, 0, 3, "cpu").share(4)
    assert distributed.Distributed(1, 1, 2, "cpu").share(8) == (4, 4)


# ---------------------------------------------------------------- several processes (torchrun, gloo)

def torchrun_command(args):
    return [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
            str(TOOLS / "train.py"), *args]


TORCHRUN_ENV = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(TOOLS))


def torchrun(args, cwd):
    done = subprocess.run(torchrun_command(args), cwd=cwd, env=TORCHRUN_ENV, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return done.stdout


def tiny_train(dirs, **over):
    return {"data": "dt4d", "dt4d_root": str(dirs[0]), "dt4d_splits": str(dirs[1]), "dt4d_val_sequences": 2,
            "batch_size": 4, "n_surface": 32, "n_space": 32, "val_pairs": 2, "calib_pairs": 4, "log_every": 1,
            "val_every": 2, "stage1_steps": 3, "threads": 1, **over}


def read_log(run_dir):
    return [json.loads(line) for line in (run_dir / "log.jsonl").read_text().splitlines()]


def test_two_processes_run_the_release_recipe_and_resume_exactly(dt4d_dir, tmp_path):
    """torchrun, 2 processes, gloo: the release recipe's two stages (canonical pairs, batch 4; then pairs of two
    frames, batch 2) on a tiny model, 2 steps and a resume to 5 across the stage boundary, against 5 in one go."""
    torch = pytest.importorskip("torch")
    if not torch.distributed.is_available():
        pytest.skip("this torch has no torch.distributed")
    stages = [{"name": "canonical pairs", "until": 3, "model": TINY_MODEL,
               "train": tiny_train(dt4d_dir, dt4d_pairs="canonical", ema_decay=0.9, resume_precision="float32")},
              {"name": "two frames", "train": {"dt4d_pairs": "arbitrary", "batch_size": 2}}]
    recipe_path = tmp_path / "tiny-dt4d-recipe.yaml"
    recipe_path.write_text(json.dumps({"name": "tiny-dt4d", "stages": stages}))
    run = lambda name, steps: torchrun(["--recipe", str(recipe_path), "--run-dir", str(tmp_path / name),  # noqa: E731
                                        "--max-steps", str(steps)], tmp_path)
    out = run("a", 2)
    assert out.count("saved") == 1  # rank 0 speaks for the job
    out = run("a", 5)
    assert "resumed" in out and "at step 2" in out and "recipe stage two frames" in out
    run("b", 5)
    logs = {name: read_log(tmp_path / name) for name in "ab"}
    ranks = [rec for rec in logs["a"] if rec["kind"] == "ranks"]
    assert [rec["step"] for rec in ranks] == [2, 3, 5]  # each stage's end, each rank's weights hashed
    assert all(rec["world_size"] == 2 and len(set(rec["weights_sha256"])) == 1 for rec in ranks)
    assert [rec["step"] for rec in logs["a"] if rec["kind"] == "train"] == [1, 2, 3, 4, 5]
    assert any(rec["kind"] == "val" for rec in logs["a"]) and (tmp_path / "a" / "best.pt").exists()
    a = torch.load(tmp_path / "a" / "last.pt", weights_only=True)
    b = torch.load(tmp_path / "b" / "last.pt", weights_only=True)
    assert a["state"]["step"] == b["state"]["step"] == 5
    assert all(torch.equal(a["model_state_dict"][k], b["model_state_dict"][k]) for k in a["model_state_dict"])
    assert ranks[-1]["weights_sha256"] == [rec for rec in logs["b"] if rec["kind"] == "ranks"][-1]["weights_sha256"]
    losses = {name: [rec["loss"] for rec in log if rec["kind"] == "train"] for name, log in logs.items()}
    assert losses["a"] == losses["b"]  # the resume redrew exactly the batches of the straight run


def test_two_processes_train_a_config(dt4d_dir, tmp_path):
    """torchrun with --config (not a recipe): both ranks end with the same weights, rank 0 alone writes."""
    pytest.importorskip("torch")
    config_path = tmp_path / "tiny-dt4d.yaml"
    config_path.write_text(json.dumps({"name": "tiny-dt4d", "model": TINY_MODEL, "train": tiny_train(dt4d_dir)}))
    out = torchrun(["--config", str(config_path), "--run-dir", str(tmp_path / "c"), "--max-steps", "2"], tmp_path)
    assert "the 2 ranks hold the same weights" in out
    log = read_log(tmp_path / "c")
    assert [rec["step"] for rec in log if rec["kind"] == "train"] == [1, 2]
    assert json.loads((tmp_path / "c" / "config.json").read_text())["train"]["data"] == "dt4d"
    shutil.rmtree(tmp_path / "c")


def rank_pid(agent_pid, rank):
    """The pid of torchrun's worker with RANK=rank (a child of the agent)."""
    children = Path(f"/proc/{agent_pid}/task/{agent_pid}/children").read_text().split()
    for pid in children:
        env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
        if f"RANK={rank}".encode() in env:
            return int(pid)
    raise AssertionError(f"no rank {rank} among {children}")


def test_a_signal_to_one_rank_stops_every_rank_at_the_same_step(dt4d_dir, tmp_path):
    """SIGTERM to rank 1 alone: the ranks agree to stop, rank 0 saves, nobody waits forever."""
    pytest.importorskip("torch")
    if not Path("/proc/self/task").is_dir():
        pytest.skip("needs /proc to find torchrun's workers")
    config_path = tmp_path / "tiny-dt4d.yaml"
    config_path.write_text(json.dumps({"name": "tiny-dt4d", "model": TINY_MODEL, "train": tiny_train(dt4d_dir)}))
    run_dir = tmp_path / "s"
    job = subprocess.Popen(torchrun_command(["--config", str(config_path), "--run-dir", str(run_dir),
                                             "--max-steps", "100000"]), cwd=tmp_path, env=TORCHRUN_ENV,
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.time() + 300
        while not any(r["kind"] == "train" and r["step"] >= 2 for r in
                      (read_log(run_dir) if (run_dir / "log.jsonl").exists() else [])):
            assert time.time() < deadline and job.poll() is None, "the job did not get to step 2"
            time.sleep(0.5)
        os.kill(rank_pid(job.pid, 1), signal.SIGTERM)
        out, _ = job.communicate(timeout=300)
    finally:
        if job.poll() is None:
            job.kill()
    assert job.returncode == 0, out[-3000:]
    log = read_log(run_dir)
    ranks = [r for r in log if r["kind"] == "ranks"]
    assert len(ranks) == 1 and len(set(ranks[0]["weights_sha256"])) == 1
    torch = pytest.importorskip("torch")
    assert torch.load(run_dir / "last.pt", weights_only=True)["state"]["step"] == ranks[0]["step"] < 100000
