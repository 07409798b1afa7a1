"""synthquad: determinism, mesh validity, model space, splits, regions, examples (fast: one identity built)."""

import json
from pathlib import Path

import numpy as np
import pytest

from synthquad import (ALL_MOTIONS, HELD_OUT_MOTIONS, TRAIN_ONLY_MOTIONS, Dataset, split_identities, split_motions,
                       split_parts)
from synthquad import motion as mo
from synthquad.examples import validate_handles
from synthquad.identity import (GENERATOR_VERSION, PER_TYPE, VERTEX_RANGE, build_identity, catalogue, save_identity,
                                validation_specs)
from nsdp_mesh.obj import read_obj, write_obj
from synthquad.rig import Pose, forward_kinematics, skin
from synthquad.skeleton import BODY_TYPES
from synthquad.skin import mesh_problems
from synthquad.space import REGIONS, model_scale, regions, surface_centroid, surface_moments

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
SPEC = next(s for s in catalogue() if s.name == "pig_00")   # the quickest body type to polygonise


@pytest.fixture(scope="module")
def pig():
    return build_identity(SPEC, seed=0)


@pytest.fixture(scope="module")
def pig_dataset(pig, tmp_path_factory):
    root = tmp_path_factory.mktemp("synthquad")
    save_identity(pig, root / f"seed0-v{GENERATOR_VERSION}" / f"{pig.name}.npz")
    ds = Dataset("train", root=root, seed=0, lazy=True)
    ds.identities = [pig.name]            # sample only the identity cached above
    return ds


def test_identity_build_is_deterministic(pig):
    again = build_identity(SPEC, seed=0)
    assert np.array_equal(pig.verts, again.verts)
    assert np.array_equal(pig.faces, again.faces)
    assert np.array_equal(pig.weights, again.weights) and np.array_equal(pig.weight_idx, again.weight_idx)


def test_other_seed_gives_other_proportions(pig):
    from synthquad.skeleton import sample_params
    p0 = sample_params("pig", np.random.default_rng([0, SPEC.type_index, 0, GENERATOR_VERSION]))
    p1 = sample_params("pig", np.random.default_rng([1, SPEC.type_index, 0, GENERATOR_VERSION]))
    assert p0 == pig.params and p0 != p1


def test_mesh_is_watertight_manifold_and_in_vertex_range(pig):
    assert mesh_problems(pig.verts, pig.faces) == []
    assert VERTEX_RANGE[0] <= len(pig.verts) <= VERTEX_RANGE[1]
    assert pig.faces.dtype == np.int64


def test_mesh_checker_reports_holes_and_flipped_faces(pig):
    assert any("exactly two" in p for p in mesh_problems(pig.verts, pig.faces[1:]))
    flipped = pig.faces.copy()
    flipped[0] = flipped[0, ::-1]
    assert any("directed edge" in p for p in mesh_problems(pig.verts, flipped))


def test_skin_weights_are_normalised_and_smooth(pig):
    assert np.allclose(pig.weights.sum(axis=1), 1.0, atol=1e-5)
    dense = pig.skinning.toarray()
    e = pig.faces[:, [0, 1]]
    jump = np.abs(dense[e[:, 0]] - dense[e[:, 1]]).sum(axis=1)
    assert np.percentile(jump, 99) < 0.5          # neighbours share their bones


def test_rest_pose_skins_to_rest_mesh(pig):
    rot, pos = forward_kinematics(pig.skel, Pose.rest(len(pig.skel.names)))
    assert np.allclose(skin(pig.verts, pig.skinning, rot, pos, pig.skel.rest), pig.verts, atol=1e-9)


def test_every_motion_family_moves_the_mesh(pig):
    rng = np.random.default_rng(0)
    for family in ALL_MOTIONS + TRAIN_ONLY_MOTIONS:
        params = mo.sample_params(family, pig.params, rng, pig.rig.n)
        params.update(amp=1.0, t_in=0.0, t_hold=0.2, t_out=1.2, noise_amp=0.0, yaw=0.0, advance=0.0)
        rot, pos = forward_kinematics(pig.skel, mo.pose_at(pig.rig, params, 0.6))
        verts = skin(pig.verts, pig.skinning, rot, pos, pig.skel.rest)
        verts = verts - surface_centroid(verts, pig.faces)
        rest = pig.verts - surface_centroid(pig.verts, pig.faces)
        assert np.isfinite(verts).all()
        assert np.abs(verts - rest).max() > 0.05 * pig.params["L"], family


def test_model_space_normalisation(pig_dataset, pig):
    canonical = pig_dataset.canonical(pig.name)
    mu, cov = surface_moments(canonical.astype(np.float64), pig.faces)
    assert np.abs(mu).max() < 1e-5
    assert np.sqrt(np.linalg.eigvalsh(cov)[-1]) == pytest.approx(0.35, abs=1e-5)
    pair = pig_dataset.sample_pair(np.random.default_rng(3))
    for pose in (pair.source, pair.target):
        assert np.abs(surface_centroid(pose.astype(np.float64), pair.faces)).max() < 1e-5
    # Scale comes from the rest pose, not the frame: one uniform factor for the whole sequence.
    assert model_scale(pig.verts, pig.faces) == pytest.approx(pig.scale)


def test_model_axes_head_minus_y_up_z_left_x(pig):
    head, tail = pig.skel.rest[pig.skel.index("head")], pig.skel.rest[pig.skel.index("tail0")]
    foot_l, foot_r = pig.skel.rest[pig.skel.index("fl3")], pig.skel.rest[pig.skel.index("fr3")]
    assert head[1] < tail[1] and head[2] > foot_l[2] and foot_l[0] > 0 > foot_r[0]


def test_sample_pair_is_deterministic_with_shared_connectivity(pig_dataset, pig):
    a = pig_dataset.sample_pair(np.random.default_rng(7))
    b = pig_dataset.sample_pair(np.random.default_rng(7))
    for key in ("source", "canonical", "target"):
        assert np.array_equal(getattr(a, key), getattr(b, key))
        assert getattr(a, key).dtype == np.float32 and getattr(a, key).shape == pig.verts.shape
    assert np.array_equal(a.faces, pig.faces) and a.motion in split_motions("train")
    assert not np.allclose(a.source, a.target)


def test_pair_regions_follow_spec5(pig_dataset):
    rng = np.random.default_rng(11)
    for _ in range(5):
        pair = pig_dataset.sample_pair(rng)
        assert set(pair.regions) == set(REGIONS)
        assert all(m.dtype == bool and m.shape == (len(pair.source),) for m in pair.regions.values())
        assert all(pair.regions[k].any() for k in ("head", "tail", "feet"))
        feet = [pair.regions[k] for k in REGIONS[3:]]
        assert np.array_equal(np.logical_or.reduce(feet), pair.regions["feet"] & (pair.source[:, 0] != 0)
                              & (pair.source[:, 1] != 0))
        assert np.all(pair.source[pair.regions["head"], 1] < pair.source[:, 1].min() + 0.1)
    rest = regions(pig_dataset.canonical("pig_00"))
    assert all(rest[k].any() for k in REGIONS)


def test_random_patch_is_a_connected_ball(pig_dataset):
    pair = pig_dataset.sample_pair(np.random.default_rng(5))
    rng = np.random.default_rng(9)
    for radius in (0.03, 0.1):
        patch = pair.random_patch(rng, radius)
        pts = pair.source[patch]
        assert patch.any() and np.linalg.norm(pts - pts.mean(axis=0), axis=1).max() <= 2 * radius + 1e-6


def test_splits_are_disjoint_as_in_the_paper():
    train, s1, s2 = (split_identities(s) for s in ("train", "s1", "s2"))
    assert train == s1 and not set(train) & set(s2)
    assert len(train) + len(s2) >= 40 and len({n.split("_")[0] for n in s2}) == len(BODY_TYPES) >= 8
    assert not set(split_motions("train")) & set(split_motions("s1"))
    assert set(split_motions("s1")) == set(HELD_OUT_MOTIONS)
    assert set(split_motions("s2")) == set(ALL_MOTIONS) and len(ALL_MOTIONS) >= 12


def test_val_split_is_disjoint_from_s1_s2_and_its_new_identities_from_the_catalogue():
    """val = (a) seen identities x training families, (b) one new identity per body type x all families."""
    (seen, seen_motions), (new, new_motions) = split_parts("val")
    catalogued = {s.name for s in catalogue()}
    assert len(catalogued) == len(BODY_TYPES) * PER_TYPE                     # the catalogue is unchanged
    assert seen == split_identities("train") and seen_motions == split_motions("train")
    assert not set(seen_motions) & set(split_motions("s1"))                  # no S1 sequence in val
    assert not set(split_identities("val")) & set(split_identities("s2"))   # no S2 identity in val
    assert not set(new) & catalogued and len(new) == len(BODY_TYPES)
    assert new == [f"{bt}_{PER_TYPE:02d}" for bt in BODY_TYPES] == [s.name for s in validation_specs()]
    assert {(s.body_type, s.k) for s in validation_specs()} == {(bt, PER_TYPE) for bt in BODY_TYPES}
    assert new_motions == list(ALL_MOTIONS) and split_motions("val") == list(ALL_MOTIONS)
    assert split_identities("val") == seen + new
    for split in ("train", "s1", "s2"):                                      # one part each, as before
        assert split_parts(split) == [(split_identities(split), split_motions(split))]


def test_val_draws_each_part_half_the_time_without_building(tmp_path):
    val = Dataset("val", root=tmp_path, lazy=True)
    new = {s.name for s in validation_specs()}
    rng = np.random.default_rng(0)
    drawn = [val._draw(rng) for _ in range(4000)]
    assert abs(np.mean([name in new for name, _ in drawn]) - 0.5) < 0.03
    assert {m for name, m in drawn if name not in new} == set(split_motions("train"))
    assert {m for name, m in drawn if name in new} == set(ALL_MOTIONS)
    assert {name for name, _ in drawn} == set(split_identities("val"))
    assert all(val._draw(rng, motion="trot")[0] in new for _ in range(50))   # only part (b) does trot
    val.identities = [n for n in val.identities if n not in new]             # e.g. after drop_unbuildable
    assert all(val._draw(rng)[0] not in new for _ in range(50))
    with pytest.raises(ValueError, match="trot"):
        val._draw(rng, motion="trot")
    # The one-part splits draw exactly as before val existed: identity, then family, nothing else.
    s1 = Dataset("s1", root=tmp_path, lazy=True)
    a, b = np.random.default_rng(4), np.random.default_rng(4)
    for _ in range(20):
        name = s1.identities[int(b.integers(len(s1.identities)))]
        assert s1._draw(a) == (name, s1.motions[int(b.integers(len(s1.motions)))])


def test_random_articulation_is_added_to_the_train_split_only_when_asked():
    assert TRAIN_ONLY_MOTIONS == ("articulate",) and "articulate" not in ALL_MOTIONS
    assert split_motions("train", augment=True) == split_motions("train") + ["articulate"]
    for split in ("s1", "s2"):
        assert split_motions(split, augment=True) == split_motions(split)


def test_random_articulation_share_sets_how_often_the_train_split_draws_it(tmp_path):
    rng = np.random.default_rng(0)
    train = Dataset(split="train", root=tmp_path, lazy=True, augment=0.3)
    drawn = [train._sample_motion(rng) for _ in range(4000)]
    assert abs(drawn.count("articulate") / len(drawn) - 0.3) < 0.03
    assert set(drawn) == set(split_motions("train", augment=True))
    for split in ("s1", "s2"):                        # held-out splits never draw it, whatever the share
        held = Dataset(split=split, root=tmp_path, lazy=True, augment=0.3)
        assert {held._sample_motion(rng) for _ in range(300)} == set(split_motions(split))
    for bad in (0.0, 1.0, 1.5):
        with pytest.raises(ValueError, match="share"):
            Dataset(split="train", root=tmp_path, lazy=True, augment=bad)
    # True keeps the uniform draw over the families, so runs configured with it draw what they drew before.
    plain = Dataset(split="train", root=tmp_path, lazy=True, augment=True)
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    assert [plain._sample_motion(a) for _ in range(20)] == [plain.motions[int(b.integers(12))] for _ in range(20)]


def test_random_articulation_is_one_smooth_sequence_per_seed(pig):
    params = mo.sample_params("articulate", pig.params, np.random.default_rng(1), pig.rig.n)
    a, b, c = (mo.pose_at(pig.rig, params, t).local for t in (0.3, 0.3, 0.301))
    assert np.array_equal(a, b)                       # a pure function of (params, t)
    assert 0 < np.abs(c - a).max() < 0.01             # and continuous in t
    other = mo.sample_params("articulate", pig.params, np.random.default_rng(2), pig.rig.n)
    assert not np.allclose(mo.pose_at(pig.rig, other, 0.3).local, a)


def test_legs_swung_moves_only_the_named_leg(pig):
    rest = mo.legs_swung(pig.rig, {})
    assert not rest.local.any()
    swung = mo.legs_swung(pig.rig, {"hl": 30})
    moved = set(np.flatnonzero(np.abs(swung.local).sum(axis=1)))
    assert moved and moved <= set(pig.rig.legs["hl"])
    world = lambda pose: skin(pig.verts, pig.skinning, *forward_kinematics(pig.skel, pose), pig.skel.rest)
    a, b = world(rest), world(swung)
    toe = lambda leg: pig.rig.legs[leg][-1]
    weight = lambda leg: np.asarray(pig.skinning[:, toe(leg)].todense()).ravel() > 0.5
    assert (b - a)[weight("hl"), 1].mean() > 0.02                      # + swing: that foot moves backward (+y)
    assert np.abs(b - a)[weight("hr") | weight("fl") | weight("fr")].max() < 1e-9


def test_obj_round_trip(tmp_path, pig):
    write_obj(tmp_path / "a.obj", pig.verts, pig.faces)
    v, f = read_obj(tmp_path / "a.obj")
    assert np.array_equal(f, pig.faces) and np.allclose(v, pig.verts, atol=1e-6)


def test_validate_handles_rejects_unknown_keys_and_bad_targets():
    validate_handles({"space": "mesh", "handles": [{"region": "head", "offset": [0, 0, 1]}]}, 10)
    for bad in ({"handles": [{"region": "head", "offest": [0, 0, 1]}]},
                {"handles": [{"vertices": [1, 2], "target": [0, 0, 1]}]},
                {"handles": [{"vertices": [10]}]},
                {"handles": [{"region": "nose"}]},
                {"handles": [{"region": "head", "offset": [0, float("nan"), 1]}]}):
        with pytest.raises(ValueError):
            validate_handles(bad, 10)


@pytest.mark.skipif(not (EXAMPLES / "fox_pose.obj").exists(), reason="examples/ not generated")
def test_examples_are_valid_handle_files_on_disjoint_regions():
    verts, faces = read_obj(EXAMPLES / "fox_pose.obj")
    assert mesh_problems(verts, faces) == []
    mu = surface_centroid(verts, faces)
    assert np.abs(mu).max() > 0.05 or abs(model_scale(verts, faces) - 1) > 0.05   # not pre-normalised
    reg = regions((verts - mu) * model_scale(verts, faces))
    for name in ("lift_front_left_foot", "turn_head", "raise_tail"):
        doc = json.loads((EXAMPLES / f"{name}.json").read_text())
        validate_handles(doc, len(verts))
        masks = [reg[h["region"]] if "region" in h else np.isin(np.arange(len(verts)), h["vertices"])
                 for h in doc["handles"]]
        moved = [m for m, h in zip(masks, doc["handles"]) if "offset" in h or "target" in h]
        pinned = [m for m, h in zip(masks, doc["handles"]) if not ("offset" in h or "target" in h)]
        assert all(m.any() for m in masks) and len(pinned) >= 4
        assert not (np.logical_or.reduce(moved) & np.logical_or.reduce(pinned)).any(), name


def test_export_writes_sequences_with_shared_connectivity_and_manifest(pig_dataset, pig, tmp_path):
    from synthquad.__main__ import main
    out = tmp_path / "export"
    main(["export", "--split", "train", "--identities", pig.name, "--root", str(pig_dataset.cache.parent),
          "--out", str(out), "--sequences", "2", "--frames", "2", "--seed", "4", "--times", "random"])
    manifest = json.loads((out / "manifest.json").read_text())
    assert [s["motion"] for s in manifest["sequences"]] == split_motions("train")[:2]
    for seq in manifest["sequences"]:
        assert seq["identity"] == pig.name and seq["frames"] == 2 and len(set(seq["times"])) == 2
        frames = [read_obj(out / seq["folder"] / f"frame_{k:03d}.obj") for k in range(2)]
        assert all(np.array_equal(f, pig.faces) for _, f in frames)
        assert np.abs(surface_centroid(frames[0][0], pig.faces)).max() < 1e-4   # model space
