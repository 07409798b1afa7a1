"""Real rigged animals as training pairs: `RealAnimals(split).sample_pair(rng)` -> synthquad's `Pair`.

The animals are Quaternius' CC0 packs in `../shared/animals` (read from there, never copied into the repo;
its README). A pair is one animal, a source and a target frame of its clips (baked by `bake.Animal`), and its
bind pose as the canonical pose, all with one connectivity, in model space (SPEC 4) exactly as synthquad's:
per frame the surface centroid removed, both frames scaled by the source frame's own sigma_1 (as `nsdp
deform` normalises its input), the canonical pose by its own.

What real inputs vary in and the animals do not (issue 25, item 2), drawn per pair in training only:
  density     the mesh as modelled, or midpoint-subdivided once or twice (x4 / x16 faces, the same surface):
              real inputs range from a few hundred to 40,000+ vertices, and the handle vertices appended to
              the forward cloud follow the density
  proportions each model axis scaled by exp(N(0, sigma)) (all three poses: another body, same motion)
  up axis     source and target turned together by a small random tilt about a horizontal axis (the
              canonical pose stays upright: the backward net must undo it)
Validation (`val-real`) draws no augmentation.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy import sparse

from .bake import Animal

REPO = Path(__file__).resolve().parents[2]
DEFAULT_ROOT = REPO.parent / "shared" / "animals"

# Held out of training (issue 25: val-real), whole species in every pack they appear in: the foxes (so no
# fox is ever trained on: the README's example is a fox), the pigs, the donkey, a dinosaur and a rodent.
VAL_REAL = ("quaternius_animals/Fox.glb", "quaternius_wild/wild_redfox_animated.glb",
            "quaternius_animals/Donkey.glb", "quaternius_farm/Pig.gltf", "quaternius_livestock/quaternius-pig.glb",
            "quaternius_dinosaurs/Stegosaurus.glb", "quaternius_critters/Rat.glb")
SPLITS = ("train", "val-real")

AUGMENT = {"density": [0.5, 0.3, 0.2], "proportion_sigma": 0.1, "tilt_degrees": 4.0, "rest_source_prob": 0.1,
           "same_clip_prob": 0.5}


def animal_files(root: Path) -> list[str]:
    """Every .glb / .gltf below root, as paths relative to it, sorted."""
    return sorted(str(p.relative_to(root)) for p in root.glob("*/*") if p.suffix in (".glb", ".gltf"))


def split_files(split: str, root: Path) -> list[str]:
    if split not in SPLITS:
        raise ValueError(f"unknown real-animal split {split!r}, expected one of {SPLITS}")
    files = animal_files(root)
    missing = [f for f in VAL_REAL if f not in files]
    if missing:
        raise ValueError(f"{root}: held-out animals missing: {missing}")
    return [f for f in files if (f in VAL_REAL) == (split == "val-real")]


def subdivide(faces: np.ndarray, n: int):
    """One midpoint subdivision: (sparse [n + E, n] map from the old vertices, new faces [4F, 3])."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.sort(e, axis=1)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(3, -1).T + n                      # per face: midpoint ids of edges 01, 12, 20
    rows = np.concatenate([np.arange(n), np.repeat(np.arange(n, n + len(uniq)), 2)])
    cols = np.concatenate([np.arange(n), uniq.ravel()])
    vals = np.concatenate([np.ones(n), np.full(2 * len(uniq), 0.5)])
    m = sparse.csr_matrix((vals, (rows, cols)), shape=(n + len(uniq), n))
    a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
    ab, bc, ca = inv[:, 0], inv[:, 1], inv[:, 2]
    new = np.concatenate([np.stack([a, ab, ca], 1), np.stack([ab, b, bc], 1), np.stack([ca, bc, c], 1),
                          np.stack([ab, bc, ca], 1)])
    return m, new


class Variant:
    """One density of an animal: vertices = `lift @ welded vertices`, its faces and adjacency."""

    def __init__(self, animal: Animal, level: int):
        from synthquad.skin import vertex_adjacency
        n = animal.n_vertices
        lift = sparse.identity(n, format="csr")
        faces = animal.faces
        for _ in range(level):
            m, faces = subdivide(faces, lift.shape[0])
            lift = (m @ lift).tocsr()
        self.lift, self.faces = lift, faces
        self.adjacency = vertex_adjacency(faces, lift.shape[0])


class RealAnimals:
    """The real animals of one split (`train` or `val-real`) with synthquad's Dataset interface for
    training and evaluation: `sample_pair(rng)`, `identities`."""

    def __init__(self, split: str = "train", root: str | Path | None = None, augment: bool | None = None,
                 settings: dict | None = None):
        self.root = Path(root) if root is not None else DEFAULT_ROOT
        if not self.root.is_dir():
            raise FileNotFoundError(f"real animals: no folder {self.root} (../shared/animals, see its README)")
        self.split = split
        self.files = split_files(split, self.root)
        self.identities = [f.rsplit(".", 1)[0] for f in self.files]
        self.augment = (split == "train") if augment is None else augment
        self.settings = {**AUGMENT, **(settings or {})}
        self._animals: dict[int, Animal] = {}
        self._variants: dict[tuple, Variant] = {}

    def animal(self, i: int) -> Animal:
        if i not in self._animals:
            self._animals[i] = Animal.load(self.root / self.files[i], name=self.identities[i])
        return self._animals[i]

    def variant(self, i: int, level: int) -> Variant:
        if (i, level) not in self._variants:
            self._variants[(i, level)] = Variant(self.animal(i), level)
        return self._variants[(i, level)]

    def sample_pair(self, rng: np.random.Generator):
        """A random animal, two frames of its clips (or its rest pose as the source), in model space."""
        from synthquad.dataset import Pair
        from synthquad.space import model_scale, regions, to_model
        cfg = self.settings
        i = int(rng.integers(len(self.files)))
        animal = self.animal(i)
        clips = animal.clips
        c_src = int(rng.integers(len(clips)))
        c_tgt = c_src if rng.random() < cfg["same_clip_prob"] else int(rng.integers(len(clips)))
        t_src = float(rng.uniform(0.0, clips[c_src].duration))
        t_tgt = float(rng.uniform(0.0, clips[c_tgt].duration))
        rest_source = self.augment and rng.random() < cfg["rest_source_prob"]
        level = int(rng.choice(3, p=cfg["density"])) if self.augment else 0
        var = self.variant(i, level)
        rest = animal.rest()
        src = rest if rest_source else animal.pose(c_src, t_src)
        tgt = animal.pose(c_tgt, t_tgt)
        if self.augment:
            scale = np.exp(rng.normal(0.0, cfg["proportion_sigma"], size=3))
            rest, src, tgt = rest * scale, src * scale, tgt * scale
            tilt = tilt_matrix(rng, cfg["tilt_degrees"])
            src, tgt = src @ tilt.T, tgt @ tilt.T
        rest, src, tgt = (var.lift @ p for p in (rest, src, tgt))
        faces = var.faces
        s = model_scale(src, faces)
        source = to_model(src, faces, s)
        canonical = to_model(rest, faces, model_scale(rest, faces))
        motion = "rest" if rest_source else clips[c_src].name
        return Pair(faces, source, canonical, to_model(tgt, faces, s), regions(source), self.identities[i],
                    "real", f"{motion}->{clips[c_tgt].name}", (t_src, t_tgt), var.adjacency)


def tilt_matrix(rng: np.random.Generator, degrees: float) -> np.ndarray:
    """A rotation by |N(0, degrees)| (at most 3 x degrees) about a random horizontal axis."""
    angle = np.radians(min(abs(rng.normal(0.0, degrees)), 3.0 * degrees))
    phi = rng.uniform(0.0, 2.0 * np.pi)
    axis = np.array([np.cos(phi), np.sin(phi), 0.0])
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
