"""The paper's data: DeformingThings4D animals (`.anime` files) as training, validation and test pairs with the
release's S1 (seen identities, unseen motions) and S2 (unseen identities) splits (docs/MODEL.md "The paper's
data path (DeformingThings4D)"). numpy only, like the rest of the data side.

`.anime` (DeformingThings4D's README): int32 nf, nv, nt; float32 [nv, 3] vertices of frame 0; int32 [nt, 3]
triangles; float32 [nf - 1, nv, 3] offsets of frames 1 .. nf - 1, each from frame 0 (frame k = frame 0 +
offset k - 1; not cumulative). Little-endian.

The release's pairs (its dataset_deform4d_flow.py and split lists, data/splits/deform4d/*.lst):
  - a sequence is named IDENTITY_MOTION; identity_seen.lst / identity_unseen.lst name one sequence per
    identity whose frame 0 is that identity's canonical pose;
  - frames are kept every `interval` (3) frames, frame 0 included;
  - training (train_seen.lst, seen identities): every ordered pair (source frame, target frame) of one
    sequence's kept frames; the release's stage 1 pairs the canonical pose with each kept frame instead
    (`dt4d_pairs: canonical`: source = target = that frame, so the backward net maps it to the canonical pose
    and the forward net maps the canonical pose to it);
  - S1 = seen identities x test_unseen_motions.lst, S2 = identity_unseen x test_unseen_identities.lst: source =
    frame 0 of the sequence, target = each kept frame after it.
Where this differs from the release, on purpose:
  - validation: the release validated (and so chose its checkpoints) on S1; here `val` is
    `dt4d_val_sequences` sequences of train_seen.lst held out of training (drawn with `data_seed`), with S1's
    protocol, and S1/S2 are never read by training (issue 19);
  - a train sequence that S1 or S2 also lists is left out of training;
  - model space is nsdp's (SPEC 4), as synthquad's pairs: each frame's surface centroid removed, source and
    target scaled by the source frame's 0.35 / sigma_1, the canonical pose by its own (the release scaled
    every frame by its own); handle regions are computed on the source (SPEC 5), the release's on the
    canonical pose. The slabs are the same (head y < min + 0.1, tail y > max - 0.1, feet z < min + 0.1):
    DeformingThings4D animals are z up, head toward -y, as the release's regions assume.
"""

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from synthquad.dataset import Pair
from synthquad.skin import vertex_adjacency
from synthquad.space import model_scale, regions, to_model

SPLIT_FILES = {  # split -> (identity list, sequence list) in the release's data/splits/deform4d/
    "train": ("identity_seen", "train_seen"),
    "val": ("identity_seen", "train_seen"),
    "s1": ("identity_seen", "test_unseen_motions"),
    "s2": ("identity_unseen", "test_unseen_identities"),
}
PAIR_KINDS = ("arbitrary", "canonical")
HEADER = np.dtype("<i4")
FLOAT = np.dtype("<f4")


class AnimeError(ValueError):
    """A file that is not a well-formed `.anime` file."""


@dataclass
class Anime:
    """One `.anime` animation: frame 0's vertices, the triangles, and the offsets of frames 1 .. nf - 1 (a
    memory map: frames are read when asked for)."""
    vertices: np.ndarray  # float32 [nv, 3], frame 0
    faces: np.ndarray     # int64 [nt, 3]
    offsets: np.ndarray   # float32 [nf - 1, nv, 3]

    @property
    def n_frames(self):
        return len(self.offsets) + 1

    def frame(self, k):
        """Vertices of frame k, float32 [nv, 3]."""
        if not 0 <= k < self.n_frames:
            raise IndexError(f"frame {k} of an animation of {self.n_frames} frames")
        return self.vertices if k == 0 else self.vertices + self.offsets[k - 1]


def read_anime(path):
    """Reads a `.anime` file (module docstring); AnimeError names what is wrong with a malformed one."""
    path = Path(path)
    size = path.stat().st_size
    if size < 12:
        raise AnimeError(f"{path}: {size} bytes, shorter than the 12-byte header")
    nf, nv, nt = (int(x) for x in np.fromfile(path, dtype=HEADER, count=3))
    if nf < 1 or nv < 3 or nt < 1:
        raise AnimeError(f"{path}: header nf={nf} nv={nv} nt={nt}: needs a frame, 3 vertices and a triangle")
    expected = 12 + 4 * (3 * nv + 3 * nt + 3 * (nf - 1) * nv)
    if size != expected:
        raise AnimeError(f"{path}: {size} bytes, but nf={nf} nv={nv} nt={nt} make {expected}")
    with open(path, "rb") as f:
        f.seek(12)
        vertices = np.fromfile(f, dtype=FLOAT, count=3 * nv).reshape(nv, 3)
        faces = np.fromfile(f, dtype=HEADER, count=3 * nt).reshape(nt, 3).astype(np.int64)
    outside = faces[(faces < 0) | (faces >= nv)]
    if len(outside):
        raise AnimeError(f"{path}: a triangle names vertex {int(outside[0])}, outside 0..{nv - 1}")
    offset = 12 + 4 * (3 * nv + 3 * nt)
    offsets = (np.memmap(path, dtype=FLOAT, mode="r", offset=offset, shape=(nf - 1, nv, 3)) if nf > 1
               else np.zeros((0, nv, 3), dtype=np.float32))
    return Anime(vertices, faces, offsets)


def write_anime(path, frames, faces):
    """Writes frames (float [nf, nv, 3]) and triangles (int [nt, 3]) as a `.anime` file: frame 0, then each
    later frame as its offset from frame 0 (for tests and converters)."""
    frames = np.asarray(frames, dtype=FLOAT)
    faces = np.asarray(faces, dtype=HEADER)
    nf, nv, _ = frames.shape
    with open(path, "wb") as f:
        f.write(np.array([nf, nv, len(faces)], dtype=HEADER).tobytes())
        f.write(frames[0].tobytes())
        f.write(faces.tobytes())
        f.write((frames[1:] - frames[0]).astype(FLOAT).tobytes())


def identity_of(sequence):
    """The identity of a sequence named IDENTITY_MOTION (the release's rule: the text before the first '_')."""
    return sequence.split("_")[0]


def body_type(identity):
    """The species of an identity: its leading letters (bear3EP -> bear)."""
    letters = ""
    for ch in identity:
        if not ch.isalpha() or (letters and ch.isupper()):
            break
        letters += ch
    return letters or identity


def read_list(path):
    """The names of a release split list (one per line, blank lines skipped)."""
    path = Path(path)
    if not path.is_file():
        raise SystemExit(f"DeformingThings4D split list {path} not found: dt4d_splits names the release's "
                         "data/splits/deform4d folder (docs/MODEL.md)")
    return [line.strip() for line in path.read_text().splitlines() if line.strip()]


def anime_path(root, sequence):
    """root/SEQ/SEQ.anime (DeformingThings4D's layout), or root/SEQ.anime."""
    root = Path(root)
    nested = root / sequence / f"{sequence}.anime"
    return nested if nested.exists() else root / f"{sequence}.anime"


def held_out_for_val(sequences, count, seed):
    """The `count` train sequences validation reads instead of training: the lowest by a keyed hash of their
    names, so the choice is fixed by (names, seed) and does not depend on the list's order."""
    key = lambda name: hashlib.sha256(f"{seed}/{name}".encode()).hexdigest()  # noqa: E731
    return set(sorted(sequences, key=key)[:count])


def split_sequences(splits_dir, split, val_count=0, seed=0):
    """(canonical sequence per identity, the split's sequences) from the release's lists: train leaves out the
    val sequences and any sequence S1 or S2 lists; val is the held-out train sequences."""
    splits_dir = Path(splits_dir)
    if split not in SPLIT_FILES:
        raise ValueError(f"unknown DeformingThings4D split {split!r}, expected one of {sorted(SPLIT_FILES)}")
    ident_file, seq_file = SPLIT_FILES[split]
    canonical = {identity_of(s): s for s in read_list(splits_dir / f"{ident_file}.lst")}
    sequences = read_list(splits_dir / f"{seq_file}.lst")
    if split in ("train", "val"):
        tested = {s for name in ("test_unseen_motions", "test_unseen_identities")
                  for s in read_list(splits_dir / f"{name}.lst")}
        sequences = [s for s in sequences if s not in tested]
        val = held_out_for_val(sequences, val_count, seed)
        sequences = [s for s in sequences if (s in val) == (split == "val")]
    sequences = [s for s in dict.fromkeys(sequences) if identity_of(s) in canonical]
    return canonical, sequences


class Dataset:
    """One split of DeformingThings4D as the training loop reads a data set: `sample_pair(rng)` -> Pair.

    train draws uniformly among its pairs (`pairs`: "arbitrary" or "canonical", module docstring); val, s1
    and s2 draw uniformly among the test protocol's pairs, which `pairs_list()` lists in order."""

    def __init__(self, split, root, splits_dir, interval=3, pairs="arbitrary", val_sequences=0, seed=0,
                 log=print):
        if pairs not in PAIR_KINDS:
            raise ValueError(f"dt4d_pairs must be one of {PAIR_KINDS}, got {pairs!r}")
        if interval < 1:
            raise ValueError(f"dt4d_interval must be at least 1, got {interval}")
        self.split, self.root, self.interval = split, Path(root), int(interval)
        self.kind = pairs if split == "train" else "test"
        canonical, sequences = split_sequences(splits_dir, split, val_sequences, seed)
        self._anime, self._identity = {}, {}
        self.sequences = []
        for seq in sequences:
            ident = identity_of(seq)
            try:
                anime = self.anime(seq)
                self._identity_data(ident, canonical[ident])
                if anime.faces.shape != self._identity[ident][0].shape or \
                        not np.array_equal(anime.faces, self._identity[ident][0]):
                    raise AnimeError(f"{seq}: its triangles differ from {canonical[ident]}'s (the canonical pose)")
            except (OSError, AnimeError) as err:
                log(f"warning: DeformingThings4D {split}: leaving out {seq}: {err}")
                continue
            self.sequences.append(seq)
        if not self.sequences:
            raise SystemExit(f"DeformingThings4D {split}: no sequence of {splits_dir} found under {root}")
        frames = [len(self.kept_frames(s)) for s in self.sequences]
        if self.kind == "arbitrary":
            weight = np.array([n * n for n in frames], dtype=np.float64)
        elif self.kind == "canonical":
            weight = np.array(frames, dtype=np.float64)
        else:
            weight = np.array([n - 1 for n in frames], dtype=np.float64)
        if weight.sum() == 0:
            raise SystemExit(f"DeformingThings4D {split}: no pair (every sequence has one kept frame)")
        self._weight = weight / weight.sum()
        self.identities = sorted({identity_of(s) for s in self.sequences})

    def anime(self, sequence):
        if sequence not in self._anime:
            self._anime[sequence] = read_anime(anime_path(self.root, sequence))
        return self._anime[sequence]

    def _identity_data(self, identity, canonical_sequence):
        """(faces, canonical pose in model space, adjacency) of an identity, read once."""
        if identity not in self._identity:
            anime = self.anime(canonical_sequence)
            faces, verts = anime.faces, anime.frame(0).astype(np.float64)
            canonical = to_model(verts, faces, model_scale(verts, faces))
            self._identity[identity] = (faces, canonical, vertex_adjacency(faces, len(verts)))
        return self._identity[identity]

    def kept_frames(self, sequence):
        """The frames the release keeps: every `interval`-th, frame 0 included."""
        return list(range(0, self.anime(sequence).n_frames, self.interval))

    def pairs_list(self):
        """The test protocol's pairs in order: (sequence, 0, k) for each kept frame k > 0 of each sequence."""
        return [(s, 0, k) for s in self.sequences for k in self.kept_frames(s)[1:]]

    def pair(self, sequence, source_frame, target_frame):
        """The Pair of two frames of a sequence, in model space (module docstring)."""
        faces, canonical, adjacency = self._identity[identity_of(sequence)]
        anime = self.anime(sequence)
        src = anime.frame(source_frame).astype(np.float64)
        tgt = anime.frame(target_frame).astype(np.float64)
        scale = model_scale(src, faces)
        source = to_model(src, faces, scale)
        ident = identity_of(sequence)
        return Pair(faces, source, canonical, to_model(tgt, faces, scale), regions(source), ident, body_type(ident),
                    sequence[len(ident) + 1:], (source_frame, target_frame), adjacency)

    def sample_pair(self, rng):
        """A pair drawn uniformly among the split's pairs: the sequence by its number of pairs, then the frames."""
        seq = self.sequences[int(rng.choice(len(self.sequences), p=self._weight))]
        frames = self.kept_frames(seq)
        if self.kind == "arbitrary":
            i, j = (frames[int(k)] for k in rng.integers(len(frames), size=2))
        elif self.kind == "canonical":
            i = j = frames[int(rng.integers(len(frames)))]
        else:
            i, j = 0, frames[1 + int(rng.integers(len(frames) - 1))]
        return self.pair(seq, i, j)


def open_dataset(split, tcfg, repo, log=print):
    """The DeformingThings4D split that a config's `dt4d_*` keys name (paths relative to the repository)."""
    return Dataset(split, Path(repo) / tcfg["dt4d_root"], Path(repo) / tcfg["dt4d_splits"],
                   interval=tcfg["dt4d_interval"], pairs=tcfg["dt4d_pairs"], val_sequences=tcfg["dt4d_val_sequences"],
                   seed=tcfg["data_seed"], log=log)


def release_schedule(n_canonical_pairs, batch_stage1=16, batch_stage2=8):
    """The release's schedule in steps for a train split of `n_canonical_pairs` (canonical pose, frame) pairs:
    stage 1 600 epochs of them (lr x0.1 at epochs 200 and 400), stage 2 100 epochs of 36,000 pairs (x0.1 at 50)."""
    epoch = -(-n_canonical_pairs // batch_stage1)
    stage2_epoch = 36000 // batch_stage2
    end1 = 600 * epoch
    return {"stage1_steps": end1, "lr_restart": [[200 * epoch, 5.0e-5], [400 * epoch, 5.0e-6], [end1, 5.0e-5],
                                                 [end1 + 50 * stage2_epoch, 5.0e-6]],
            "until": [end1, end1 + 100 * stage2_epoch]}


def main(argv=None):
    """`python3 -m nsdp_train.dt4d --recipe R`: the pairs of each split of your copy, and the release's steps."""
    import argparse

    from .recipe import load_recipe
    p = argparse.ArgumentParser(description=main.__doc__)
    p.add_argument("--recipe", required=True, help="a DeformingThings4D recipe (tools/train_config/dt4d-*.yaml)")
    args = p.parse_args(argv)
    stages = load_recipe(args.recipe)
    tcfg = stages[0]["cfg"]["train"]
    repo = Path(__file__).resolve().parents[2]
    for split in ("train", "val", "s1", "s2"):
        ds = open_dataset(split, dict(tcfg, dt4d_pairs="canonical"), repo)
        frames = [len(ds.kept_frames(s)) for s in ds.sequences]
        if split == "train":
            n_canonical = sum(frames)
            print(f"train: {len(ds.sequences)} sequences of {len(ds.identities)} identities, {n_canonical} "
                  f"canonical pairs, {sum(n * n for n in frames)} pairs of two frames")
        else:
            print(f"{split}: {len(ds.sequences)} sequences of {len(ds.identities)} identities, "
                  f"{len(ds.pairs_list())} pairs (frame 0 -> each kept frame)")
    want = release_schedule(n_canonical)
    have = {"stage1_steps": tcfg["stage1_steps"], "lr_restart": stages[-1]["cfg"]["train"]["lr_restart"],
            "until": [s["until"] for s in stages]}
    print(f"the release's schedule for this copy: {json.dumps(want)}")
    print("the recipe matches it" if have == want else f"the recipe has {json.dumps(have)}: edit it to match")


if __name__ == "__main__":
    main()
