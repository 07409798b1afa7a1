"""Body types, sampled proportions and the rest-pose skeleton of one identity.

World frame = the model-space axes of SPEC section 4: z up, the animal faces -y (head at min y), its left is +x.
Units are metres; the ground is z = 0 in the rest pose. The rest pose is the canonical pose.

A skeleton is a list of joints (name, parent, rest position); every joint except the tips owns the body
primitives (tapered capsules, ellipsoids) that move with it. Rest orientations are the identity, so a
joint's skinning transform is just its global rotation about its rest position plus its displacement.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

LEGS = ("fl", "fr", "hl", "hr")  # front-left (+x), front-right, hind-left, hind-right

# Proportions per body type. Lengths are in units of the body length L (pelvis to chest, metres given by
# "L"); angles in degrees. Each identity multiplies every entry by its own random factor (see sample_params).
BODY_TYPES: dict[str, dict[str, float]] = {
    "dog": dict(L=0.42, torso_w=0.30, torso_h=0.36, chest_r=1.0, hip_r=0.85, leg_f=1.05, leg_h=1.05,
                leg_r=0.085, leg_taper=0.55, foot_len=0.14, neck_len=0.42, neck_r=0.14, neck_pitch=50,
                head_len=0.36, head_r=0.15, snout_len=0.28, snout_r=0.075, head_pitch=15, ear_len=0.16,
                ear_r=0.045, ear_pitch=60, tail_len=0.85, tail_r0=0.06, tail_r1=0.035, tail_bush=0.0,
                tail_droop=35, tail_curl=-8, tail_n=6, splay=0.0, trunk=0.0, swing=1.0, spine_flex=0.6),
    "cat": dict(L=0.30, torso_w=0.28, torso_h=0.32, chest_r=0.95, hip_r=0.95, leg_f=0.95, leg_h=1.05,
                leg_r=0.075, leg_taper=0.6, foot_len=0.13, neck_len=0.32, neck_r=0.14, neck_pitch=40,
                head_len=0.30, head_r=0.17, snout_len=0.12, snout_r=0.08, head_pitch=5, ear_len=0.16,
                ear_r=0.05, ear_pitch=75, tail_len=1.25, tail_r0=0.05, tail_r1=0.04, tail_bush=0.0,
                tail_droop=15, tail_curl=-10, tail_n=7, splay=0.0, trunk=0.0, swing=1.0, spine_flex=0.9),
    "fox": dict(L=0.38, torso_w=0.26, torso_h=0.30, chest_r=0.95, hip_r=0.85, leg_f=0.85, leg_h=0.9,
                leg_r=0.07, leg_taper=0.55, foot_len=0.13, neck_len=0.38, neck_r=0.13, neck_pitch=40,
                head_len=0.32, head_r=0.14, snout_len=0.30, snout_r=0.06, head_pitch=10, ear_len=0.22,
                ear_r=0.06, ear_pitch=70, tail_len=1.1, tail_r0=0.07, tail_r1=0.05, tail_bush=0.13,
                tail_droop=30, tail_curl=-6, tail_n=6, splay=0.0, trunk=0.0, swing=1.0, spine_flex=0.7),
    "horse": dict(L=1.05, torso_w=0.26, torso_h=0.36, chest_r=1.0, hip_r=0.95, leg_f=1.15, leg_h=1.15,
                  leg_r=0.065, leg_taper=0.5, foot_len=0.06, neck_len=0.65, neck_r=0.13, neck_pitch=55,
                  head_len=0.50, head_r=0.11, snout_len=0.12, snout_r=0.08, head_pitch=60, ear_len=0.11,
                  ear_r=0.03, ear_pitch=70, tail_len=0.65, tail_r0=0.06, tail_r1=0.05, tail_bush=0.05,
                  tail_droop=65, tail_curl=5, tail_n=5, splay=0.0, trunk=0.0, swing=0.9, spine_flex=0.3),
    "bear": dict(L=0.85, torso_w=0.40, torso_h=0.46, chest_r=1.0, hip_r=0.95, leg_f=0.75, leg_h=0.70,
                 leg_r=0.12, leg_taper=0.75, foot_len=0.16, neck_len=0.30, neck_r=0.22, neck_pitch=20,
                 head_len=0.32, head_r=0.18, snout_len=0.18, snout_r=0.09, head_pitch=15, ear_len=0.08,
                 ear_r=0.045, ear_pitch=60, tail_len=0.16, tail_r0=0.06, tail_r1=0.05, tail_bush=0.0,
                 tail_droop=40, tail_curl=0, tail_n=4, splay=0.05, trunk=0.0, swing=0.8, spine_flex=0.4),
    "giraffe": dict(L=1.2, torso_w=0.26, torso_h=0.36, chest_r=1.05, hip_r=0.85, leg_f=1.6, leg_h=1.45,
                    leg_r=0.055, leg_taper=0.55, foot_len=0.06, neck_len=1.55, neck_r=0.09, neck_pitch=68,
                    head_len=0.38, head_r=0.08, snout_len=0.12, snout_r=0.06, head_pitch=35, ear_len=0.09,
                    ear_r=0.025, ear_pitch=40, tail_len=0.7, tail_r0=0.035, tail_r1=0.03, tail_bush=0.03,
                    tail_droop=70, tail_curl=5, tail_n=5, splay=0.0, trunk=0.0, swing=0.8, spine_flex=0.2),
    "elephant": dict(L=1.6, torso_w=0.42, torso_h=0.50, chest_r=1.05, hip_r=0.95, leg_f=0.85, leg_h=0.80,
                     leg_r=0.14, leg_taper=0.9, foot_len=0.05, neck_len=0.16, neck_r=0.30, neck_pitch=15,
                     head_len=0.30, head_r=0.26, snout_len=0.0, snout_r=0.10, head_pitch=30, ear_len=0.28,
                     ear_r=0.09, ear_pitch=0, tail_len=0.45, tail_r0=0.035, tail_r1=0.025, tail_bush=0.0,
                     tail_droop=70, tail_curl=0, tail_n=4, splay=0.0, trunk=0.75, swing=0.6, spine_flex=0.15),
    "lizard": dict(L=0.30, torso_w=0.26, torso_h=0.18, chest_r=0.9, hip_r=0.8, leg_f=0.45, leg_h=0.50,
                   leg_r=0.07, leg_taper=0.65, foot_len=0.16, neck_len=0.20, neck_r=0.14, neck_pitch=8,
                   head_len=0.34, head_r=0.11, snout_len=0.16, snout_r=0.065, head_pitch=0, ear_len=0.0,
                   ear_r=0.03, ear_pitch=0, tail_len=1.9, tail_r0=0.09, tail_r1=0.035, tail_bush=0.0,
                   tail_droop=5, tail_curl=0, tail_n=8, splay=0.45, trunk=0.0, swing=0.9, spine_flex=1.6),
    "pig": dict(L=0.70, torso_w=0.38, torso_h=0.42, chest_r=1.0, hip_r=1.0, leg_f=0.50, leg_h=0.50,
                leg_r=0.075, leg_taper=0.7, foot_len=0.06, neck_len=0.18, neck_r=0.26, neck_pitch=10,
                head_len=0.32, head_r=0.17, snout_len=0.16, snout_r=0.09, head_pitch=20, ear_len=0.14,
                ear_r=0.05, ear_pitch=35, tail_len=0.18, tail_r0=0.03, tail_r1=0.025, tail_bush=0.0,
                tail_droop=10, tail_curl=-30, tail_n=4, splay=0.0, trunk=0.0, swing=0.8, spine_flex=0.3),
    "deer": dict(L=0.75, torso_w=0.24, torso_h=0.34, chest_r=1.0, hip_r=0.95, leg_f=1.3, leg_h=1.3,
                 leg_r=0.05, leg_taper=0.5, foot_len=0.05, neck_len=0.60, neck_r=0.11, neck_pitch=60,
                 head_len=0.34, head_r=0.10, snout_len=0.12, snout_r=0.06, head_pitch=35, ear_len=0.17,
                 ear_r=0.045, ear_pitch=30, tail_len=0.20, tail_r0=0.05, tail_r1=0.04, tail_bush=0.0,
                 tail_droop=20, tail_curl=-15, tail_n=4, splay=0.0, trunk=0.0, swing=1.0, spine_flex=0.4),
}

# Entries that are counts or switches are not perturbed.
_FIXED = {"tail_n", "trunk"}


@dataclass
class Primitive:
    """One piece of the implicit skin, owned by joint `bone`."""
    kind: str            # "capsule" (tapered, a->b with radii ra->rb) or "ellipsoid" (centre a, radii r)
    bone: int
    a: np.ndarray
    b: np.ndarray | None = None
    ra: float = 0.0
    rb: float = 0.0
    r: np.ndarray | None = None
    blend: float = 0.0   # smooth-union radius with everything placed before it


@dataclass
class Skeleton:
    """Joints in rest pose (world frame, metres) and the primitives of the skin."""
    names: list[str]
    parents: np.ndarray          # int [J], -1 for the root
    rest: np.ndarray             # float64 [J,3]
    primitives: list[Primitive] = field(default_factory=list)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def chain(self, prefix: str) -> list[int]:
        """Joint indices prefix0, prefix1, ... in order (tips included)."""
        out, k = [], 0
        while f"{prefix}{k}" in self.names:
            out.append(self.names.index(f"{prefix}{k}"))
            k += 1
        return out


def sample_params(body_type: str, rng: np.random.Generator) -> dict[str, float]:
    """Proportions of one identity: the body type's table with every length and angle jittered."""
    base = BODY_TYPES[body_type]
    p = {}
    for key, value in base.items():
        if key in _FIXED:
            p[key] = value
        elif key == "L":
            p[key] = value * float(rng.uniform(0.85, 1.18))
        elif key.endswith(("pitch", "droop", "curl")):
            p[key] = value + float(rng.uniform(-8.0, 8.0))
        else:
            p[key] = value * float(rng.uniform(0.86, 1.16))
    p["tail_n"] = int(base["tail_n"])
    return p


class _Builder:
    def __init__(self):
        self.names: list[str] = []
        self.parents: list[int] = []
        self.rest: list[np.ndarray] = []
        self.prims: list[Primitive] = []

    def joint(self, name: str, parent: str | None, pos) -> int:
        self.names.append(name)
        self.parents.append(-1 if parent is None else self.names.index(parent))
        self.rest.append(np.asarray(pos, dtype=np.float64))
        return len(self.names) - 1

    def pos(self, name: str) -> np.ndarray:
        return self.rest[self.names.index(name)]

    def capsule(self, bone: str, a, b, ra, rb, blend):
        self.prims.append(Primitive("capsule", self.names.index(bone), np.asarray(a, float),
                                    np.asarray(b, float), float(ra), float(rb), blend=float(blend)))

    def ellipsoid(self, bone: str, centre, radii, blend):
        self.prims.append(Primitive("ellipsoid", self.names.index(bone), np.asarray(centre, float),
                                    r=np.asarray(radii, float), blend=float(blend)))


def _dir(pitch_deg: float, forward: bool) -> np.ndarray:
    """Unit vector in the y-z plane, `pitch_deg` above horizontal, toward -y (forward) or +y (backward)."""
    a = np.radians(pitch_deg)
    return np.array([0.0, -np.cos(a) if forward else np.cos(a), np.sin(a)])


def build_skeleton(p: dict[str, float], min_radius: float = 0.0) -> Skeleton:
    """Rest skeleton and skin primitives from proportions `p`; radii are clamped to `min_radius` (metres)."""
    L = p["L"]
    rmin = lambda r: max(r, min_radius)  # noqa: E731 - thin parts must survive polygonisation
    b = _Builder()
    tw, th = p["torso_w"] * L, p["torso_h"] * L          # torso half width / half height at the chest
    leg_f, leg_h = p["leg_f"] * L, p["leg_h"] * L        # shoulder / hip joint heights above the ground
    z_f, z_h = leg_f + 0.35 * th, leg_h + 0.35 * th      # spine heights
    y_f, y_h = -0.5 * L, 0.5 * L

    # Spine: pelvis (root) -> spine1 -> spine2 -> chest.
    spine = [("root", None), ("spine1", "root"), ("spine2", "spine1"), ("chest", "spine2")]
    for k, (name, parent) in enumerate(spine):
        s = k / 3.0
        b.joint(name, parent, [0.0, y_h + (y_f - y_h) * s, z_h + (z_f - z_h) * s])
    chest_r = p["chest_r"] * np.array([tw, 0.55 * L, th])
    hip_r = p["hip_r"] * np.array([tw, 0.5 * L, th])
    belly_r = 0.5 * (chest_r + hip_r) * np.array([0.95, 0.9, 0.92])
    b.ellipsoid("root", b.pos("root") + [0, -0.05 * L, -0.1 * th], hip_r, 0.0)
    b.ellipsoid("spine1", 0.5 * (b.pos("spine1") + b.pos("spine2")) + [0, 0, -0.15 * th], belly_r, 0.25 * th)
    b.ellipsoid("chest", b.pos("chest") + [0, 0.05 * L, -0.15 * th], chest_r, 0.25 * th)
    for j0, j1 in (("root", "spine1"), ("spine1", "spine2"), ("spine2", "chest")):
        b.capsule(j0, b.pos(j0), b.pos(j1), 0.75 * min(tw, th), 0.75 * min(tw, th), 0.2 * th)

    # Neck chain and head.
    n_neck = 3 if p["neck_len"] > 0.5 else 2
    neck_dir = _dir(p["neck_pitch"], forward=True)
    neck_base = b.pos("chest") + [0.0, -0.55 * chest_r[1], 0.25 * th]
    seg = p["neck_len"] * L / n_neck
    parent = "chest"
    for k in range(n_neck + 1):
        name = f"neck{k}" if k < n_neck else "head"
        b.joint(name, parent, neck_base + neck_dir * seg * k)
        parent = name
    nr = p["neck_r"] * L
    for k in range(n_neck):
        nxt = f"neck{k + 1}" if k + 1 < n_neck else "head"
        r0 = nr * (1.0 - 0.25 * k / n_neck)
        r1 = nr * (1.0 - 0.25 * (k + 1) / n_neck)
        b.capsule(f"neck{k}", b.pos(f"neck{k}"), b.pos(nxt), r0 if k else max(r0, 0.8 * min(tw, th)), r1,
                  0.35 * th if k == 0 else 0.3 * nr)
    head = b.pos("head")
    hdir = _dir(-p["head_pitch"], forward=True)
    hl, hr = p["head_len"] * L, p["head_r"] * L
    # Skull along the head's own direction (an axis-aligned ellipsoid would stay level when the head dips).
    b.capsule("head", head + hdir * 0.1 * hl + [0, 0, 0.1 * hr], head + hdir * 0.55 * hl, hr, 0.85 * hr, 0.3 * nr)
    sr = rmin(p["snout_r"] * L)
    snout_base = head + hdir * 0.55 * hl
    if p["trunk"] > 0:  # elephant: a hanging trunk chain instead of a snout
        tdir = _dir(-75.0, forward=True)
        seg = p["trunk"] * L / 3
        b.joint("snout0", "head", snout_base)
        for k in range(1, 4):
            d = tdir if k > 1 else _dir(-40.0, forward=True)
            b.joint(f"snout{k}", f"snout{k - 1}", b.pos(f"snout{k - 1}") + d * seg)
        for k in range(3):
            b.capsule(f"snout{k}", b.pos(f"snout{k}"), b.pos(f"snout{k + 1}"), rmin(sr * (1.4 - 0.3 * k)),
                      rmin(sr * (1.1 - 0.3 * k)), 0.5 * sr if k == 0 else 0.3 * sr)
    else:
        b.joint("snout0", "head", snout_base)
        b.joint("snout1", "snout0", snout_base + hdir * (0.45 * hl + p["snout_len"] * L))
        b.capsule("snout0", b.pos("snout0"), b.pos("snout1"), rmin(0.8 * hr), sr, 0.4 * hr)
    # Lower jaw: hinged under the skull, slightly thinner than the snout.
    jaw_len = 0.5 * hl + (0.8 * p["snout_len"] * L if p["trunk"] == 0 else 0.1 * hl)
    b.joint("jaw0", "head", head + hdir * 0.3 * hl - [0, 0, 0.35 * hr])
    b.joint("jaw1", "jaw0", b.pos("jaw0") + _dir(-p["head_pitch"] - 12, forward=True) * jaw_len)
    b.capsule("jaw0", b.pos("jaw0"), b.pos("jaw1"), rmin(0.55 * hr), rmin(0.6 * sr), 0.25 * hr)
    if p["ear_len"] > 0:
        for side, sx in (("l", 1.0), ("r", -1.0)):
            base = head + hdir * 0.3 * hl + np.array([sx * 0.6 * hr, 0.0, 0.7 * hr])
            a = np.radians(p["ear_pitch"])
            tip_dir = np.array([sx * 0.35, 0.55 * np.cos(a), np.sin(a)])
            tip_dir /= np.linalg.norm(tip_dir)
            b.joint(f"ear_{side}0", "head", base)
            b.joint(f"ear_{side}1", f"ear_{side}0", base + tip_dir * p["ear_len"] * L)
            b.capsule(f"ear_{side}0", base, b.pos(f"ear_{side}1"), rmin(p["ear_r"] * L),
                      rmin(0.45 * p["ear_r"] * L), 0.25 * hr)

    # Tail chain, drooping and curling segment by segment.
    n_tail = p["tail_n"]
    tseg = p["tail_len"] * L / n_tail
    pos = b.pos("root") + [0.0, 0.85 * hip_r[1], 0.35 * th]
    parent = "root"
    for k in range(n_tail + 1):
        b.joint(f"tail{k}", parent, pos)
        parent = f"tail{k}"
        pos = pos + _dir(-(p["tail_droop"] + p["tail_curl"] * k), forward=False) * tseg
    for k in range(n_tail):
        s0, s1 = k / n_tail, (k + 1) / n_tail
        bump = lambda s: p["tail_bush"] * L * np.sin(np.pi * min(1.0, 1.15 * s))  # noqa: E731 fox brush
        r0 = p["tail_r0"] * L * (1 - s0) + p["tail_r1"] * L * s0 + bump(s0)
        r1 = p["tail_r0"] * L * (1 - s1) + p["tail_r1"] * L * s1 + bump(s1)
        b.capsule(f"tail{k}", b.pos(f"tail{k}"), b.pos(f"tail{k + 1}"), rmin(r0), rmin(0.7 * r1 if k == n_tail - 1 else r1),
                  0.3 * th if k == 0 else 0.3 * r0)

    # Legs: top (shoulder / hip) -> elbow / knee -> wrist / hock -> toe -> toe tip.
    lr = p["leg_r"] * L
    for leg in LEGS:
        front, sx = leg[0] == "f", (1.0 if leg[1] == "l" else -1.0)
        top_z = leg_f if front else leg_h
        top = np.array([sx * 0.55 * tw, y_f + 0.12 * L if front else y_h - 0.05 * L, top_z])
        # Segment fractions and angles from vertical (degrees, + = lower end toward +y / backward).
        fr, ang = ((0.42, 0.36, 0.22), (12.0, -4.0, -12.0)) if front else ((0.40, 0.38, 0.22), (-22.0, 30.0, -6.0))
        foot_r = rmin(0.75 * lr * p["leg_taper"])
        drop = top_z - foot_r
        splay = p["splay"] * L
        vert = sum(f * np.cos(np.radians(a)) for f, a in zip(fr, ang))
        vert_len = drop / vert
        joints = [top]
        for k, (f, a) in enumerate(zip(fr, ang)):
            step = np.array([0.0, np.sin(np.radians(a)), -np.cos(np.radians(a))]) * f * vert_len
            if k == 0:
                step[0] += sx * splay
            joints.append(joints[-1] + step)
        joints[-1][2] = foot_r
        joints.append(joints[-1] + [0.0, -p["foot_len"] * L, 0.0])
        parent = "chest" if front else "root"
        for k, jp in enumerate(joints):
            b.joint(f"{leg}{k}", parent, jp)
            parent = f"{leg}{k}"
        radii = [1.5 * lr, lr, lr * (0.5 + 0.5 * p["leg_taper"]), lr * p["leg_taper"], foot_r]
        for k in range(4):
            b.capsule(f"{leg}{k}", joints[k], joints[k + 1], rmin(radii[k]), rmin(radii[k + 1]),
                      0.4 * th if k == 0 else 0.25 * lr)

    return Skeleton(b.names, np.array(b.parents, dtype=np.int64), np.stack(b.rest), b.prims)
