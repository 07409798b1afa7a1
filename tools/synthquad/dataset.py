"""Splits and the training-facing API: `Dataset(split, root, seed).sample_pair(rng)`."""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from . import motion as mo
from .identity import (GENERATOR_VERSION, Identity, build_identity, catalogue, is_held_out, load_identity,
                       save_identity, validation_specs)
from .rig import forward_kinematics, skin
from .skin import vertex_adjacency
from .space import regions, to_model, model_scale

SPLITS = ("train", "s1", "s2", "val")
HELD_OUT_MOTIONS = ("trot", "sit", "scratch")   # S1: seen identities doing these families
ALL_MOTIONS = tuple(mo.FAMILIES)
TRAIN_ONLY_MOTIONS = tuple(mo.AUGMENT)           # random articulation (motion.articulate): train split only


def split_identities(split: str) -> list[str]:
    """train and S1 share the seen identities; S2 holds out one identity per body type; val is the seen
    identities plus validation_specs() (one new identity per body type), see split_parts."""
    _check_split(split)
    if split == "val":
        return [name for names, _ in split_parts("val") for name in names]
    return [s.name for s in catalogue() if is_held_out(s) == (split == "s2")]


def split_motions(split: str, augment: bool = False) -> list[str]:
    """The split's motion families; `augment` adds TRAIN_ONLY_MOTIONS to the train split (no other). For val
    the union of its parts' families (all of ALL_MOTIONS; which identity does which: split_parts)."""
    _check_split(split)
    if split == "train":
        return [m for m in ALL_MOTIONS if m not in HELD_OUT_MOTIONS] + (list(TRAIN_ONLY_MOTIONS) if augment else [])
    return list(HELD_OUT_MOTIONS) if split == "s1" else list(ALL_MOTIONS)


def split_parts(split: str) -> list[tuple[list[str], list[str]]]:
    """(identities, motion families) of each part of a split; a sequence draws its part uniformly first.
    Every split is one part except val, the split for choosing parameters (refinement), disjoint from S1 / S2:
      (a) the seen (training) identities doing the training families (no augmentation): S1's identities but
          none of its motions, so val never contains an S1 or S2 sequence;
      (b) validation_specs(), one new identity per body type that neither training nor S2 uses, doing all
          families.
    Each part is drawn half the time (rng.integers(2) before the identity and the family)."""
    _check_split(split)
    if split == "val":
        return [(split_identities("train"), split_motions("train")),
                ([s.name for s in validation_specs()], list(ALL_MOTIONS))]
    return [(split_identities(split), split_motions(split))]


def _check_split(split: str) -> None:
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}, expected one of {SPLITS}")


@dataclass
class Sequence:
    """One animation: an identity performing a motion family with sampled parameters."""
    identity: Identity
    params: dict

    @property
    def motion(self) -> str:
        return self.params["family"]

    def world(self, t: float) -> np.ndarray:
        """Vertices at normalised time t in the world frame (metres, root motion included)."""
        ident = self.identity
        rot, pos = forward_kinematics(ident.skel, mo.pose_at(ident.rig, self.params, t))
        return skin(ident.verts, ident.skinning, rot, pos, ident.skel.rest)

    def model(self, t: float) -> np.ndarray:
        """Vertices at time t in model space: this frame's centroid removed, the rest pose's scale."""
        return to_model(self.world(t), self.identity.faces, self.identity.scale)


@dataclass
class Pair:
    """A training triplet on one mesh: source and target frames of one sequence, and the canonical pose."""
    faces: np.ndarray
    source: np.ndarray
    canonical: np.ndarray
    target: np.ndarray
    regions: dict
    identity: str
    body_type: str
    motion: str
    times: tuple
    adjacency: sparse.csr_matrix = field(repr=False)

    def random_patch(self, rng: np.random.Generator, radius: float) -> np.ndarray:
        """Vertices within Euclidean `radius` (model units) of a random vertex of the source, restricted to
        the part of that ball connected to it over mesh edges (so a patch does not jump across a gap)."""
        centre = int(rng.integers(len(self.source)))
        ball = np.linalg.norm(self.source - self.source[centre], axis=1) <= radius
        idx = np.flatnonzero(ball)
        sub = self.adjacency[idx][:, idx]
        _, labels = connected_components(sub, directed=False)
        mask = np.zeros(len(self.source), bool)
        mask[idx[labels == labels[np.searchsorted(idx, centre)]]] = True
        return mask


class Dataset:
    """Identities and motions of one split; identities are built once and cached under `root`."""

    def __init__(self, split: str = "train", root: str | Path = "data/synthquad", seed: int = 0,
                 lazy: bool = False, progress: bool = True, augment: bool | float = False,
                 frame_scale: str = "source"):
        """`augment`: True adds TRAIN_ONLY_MOTIONS to the train split as families like the others (each drawn
        as often as any); a float in (0, 1) draws them for that share of the sequences instead.
        `frame_scale`: "source" (the default) scales both frames of a pair by the source frame's own sigma_1,
        as `nsdp deform` does; "rest" scales each by the rest pose's, as synthquad did before commit e13a7f6
        (steps 0-1,852 of the default model's training; docs/MODEL.md)."""
        if frame_scale not in ("source", "rest"):
            raise ValueError(f"frame_scale must be 'source' or 'rest', got {frame_scale!r}")
        self.frame_scale = frame_scale
        self.split = split
        self.identities = split_identities(split)
        self.motions = split_motions(split, bool(augment))
        self.augment_share = None
        if not isinstance(augment, bool):
            if not 0.0 < float(augment) < 1.0:
                raise ValueError(f"augment: a share must lie in (0, 1), got {augment}")
            if split == "train":
                self.augment_share = float(augment)
        self.seed = seed
        self.cache = Path(root) / f"seed{seed}-v{GENERATOR_VERSION}"
        self.progress = progress
        self._specs = {s.name: s for s in catalogue() + validation_specs()}
        # val: the two parts of split_parts; others: None (one part, self.identities x self.motions). The
        # parts are filtered by self.identities when drawn, so drop_unbuildable or a caller restricting
        # self.identities restricts them too.
        self._parts = split_parts(split) if split == "val" else None
        self._loaded: dict[str, Identity] = {}
        self._derived: dict[str, tuple] = {}
        if not lazy:
            for k, name in enumerate(self.identities):
                self.identity(name, note=f"[{k + 1}/{len(self.identities)}] ")

    def identity(self, name: str, note: str = "") -> Identity:
        """The identity `name`, from the cache or built (and cached) now."""
        if name in self._loaded:
            return self._loaded[name]
        path = self.cache / f"{name}.npz"
        if path.exists():
            ident = load_identity(path)
        else:
            start = time.time()
            ident = build_identity(self._specs[name], self.seed)
            save_identity(ident, path)
            if self.progress:
                print(f"{note}built {name}: {len(ident.verts)} vertices in {time.time() - start:.1f} s",
                      file=sys.stderr, flush=True)
        self._loaded[name] = ident
        return ident

    def _identity_derived(self, ident: Identity):
        if ident.name not in self._derived:
            canonical = to_model(ident.verts, ident.faces, ident.scale)
            self._derived[ident.name] = (canonical, vertex_adjacency(ident.faces, len(ident.verts)))
        return self._derived[ident.name]

    def drop_unbuildable(self, log=print) -> list[str]:
        """Leave out (and log) the identities the generator refuses to build; returns their names."""
        kept, dropped = [], []
        for name in self.identities:
            try:
                self.identity(name)
                kept.append(name)
            except RuntimeError as err:
                log(f"warning: {self.split}: leaving out {name}: {err}")
                dropped.append(name)
        self.identities = kept
        return dropped

    def canonical(self, name: str) -> np.ndarray:
        """Rest (= canonical) pose of identity `name` in model space, float32 [V,3]."""
        return self._identity_derived(self.identity(name))[0]

    def adjacency(self, name: str):
        """Vertex adjacency of identity `name`'s mesh (skin.vertex_adjacency), as a Pair carries it."""
        return self._identity_derived(self.identity(name))[1]

    def parts(self) -> list[tuple[list[str], list[str]]]:
        """(identities, motion families) of each part of the split (split_parts), restricted to
        self.identities; parts left without an identity are dropped."""
        if self._parts is None:
            return [(self.identities, self.motions)]
        kept = set(self.identities)
        parts = [([n for n in names if n in kept], families) for names, families in self._parts]
        return [(names, families) for names, families in parts if names]

    def sample_sequence(self, rng: np.random.Generator, identity: str | None = None,
                        motion: str | None = None) -> Sequence:
        """A random sequence of this split (or of the given identity / motion family)."""
        name, family = self._draw(rng, identity, motion)
        ident = self.identity(name)
        return Sequence(ident, mo.sample_params(family, ident.params, rng, ident.rig.n))

    def _draw(self, rng: np.random.Generator, identity: str | None = None,
              motion: str | None = None) -> tuple[str, str]:
        """(identity, family) of a sequence; nothing is built. One-part splits draw exactly as they always
        did (identity, then family); val first draws its part (only among parts that have `motion`)."""
        if self._parts is None:
            name = identity if identity is not None else self.identities[int(rng.integers(len(self.identities)))]
            return name, motion if motion is not None else self._sample_motion(rng)
        parts = self.parts()
        if identity is not None:
            families = next((f for names, f in parts if identity in names), self.motions)
            return identity, motion if motion is not None else self._sample_motion(rng, families)
        if motion is not None:
            parts = [(names, families) for names, families in parts if motion in families]
        if not parts:
            raise ValueError(f"split {self.split}: no identity does {motion!r}")
        names, families = parts[int(rng.integers(len(parts)))] if len(parts) > 1 else parts[0]
        name = names[int(rng.integers(len(names)))]
        return name, motion if motion is not None else self._sample_motion(rng, families)

    def _sample_motion(self, rng: np.random.Generator, families: list[str] | None = None) -> str:
        if families is not None:
            return families[int(rng.integers(len(families)))]
        if self.augment_share is None:
            return self.motions[int(rng.integers(len(self.motions)))]
        extra = [m for m in self.motions if m in TRAIN_ONLY_MOTIONS]
        pool = extra if rng.random() < self.augment_share else [m for m in self.motions if m not in extra]
        return pool[int(rng.integers(len(pool)))]

    def sample_pair(self, rng: np.random.Generator) -> Pair:
        """Random identity, motion sequence and two frames of it, in model space (SPEC 4)."""
        seq = self.sample_sequence(rng)
        t_src, t_tgt = (float(x) for x in rng.uniform(0.0, 1.0, size=2))
        faces = seq.identity.faces
        canonical, adjacency = self._identity_derived(seq.identity)
        if self.frame_scale == "rest":
            source = seq.model(t_src)
            return Pair(faces, source, canonical, seq.model(t_tgt), regions(source), seq.identity.name,
                        seq.identity.body_type, seq.motion, (t_src, t_tgt), adjacency)
        src_world, tgt_world = seq.world(t_src), seq.world(t_tgt)
        # Both frames take the SOURCE's own scale, as `nsdp deform` normalises a source by its own sigma_1
        # (SPEC 4) and maps handle targets with the same transform; centroids stay per frame.
        scale = model_scale(src_world, faces)
        source = to_model(src_world, faces, scale)
        return Pair(faces, source, canonical, to_model(tgt_world, faces, scale), regions(source),
                    seq.identity.name, seq.identity.body_type, seq.motion, (t_src, t_tgt), adjacency)
