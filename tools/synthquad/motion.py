"""Motion families: joint angles and root motion as functions of normalised time t in [0, 1].

A sequence is (family, params); `sample_params` draws amplitude, speed (cycles per sequence), phase, side,
timing and a little per-joint noise, so that two sequences of one family differ. Signs follow rig.py:
+x swings hanging limbs backward / dips the head / raises the tail, +z turns the head to the left.
"""
from __future__ import annotations

import numpy as np

from .rig import Pose, Rig

X, Y, Z = np.eye(3)
DEG = np.pi / 180.0


def _smooth(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _envelope(t, t_in, t_hold, t_out):
    """0 -> 1 over [t_in, t_hold], 1 until t_out, back to 0 by 1 (t_out >= 1 keeps the pose)."""
    up = _smooth((t - t_in) / max(t_hold - t_in, 1e-6))
    down = 1.0 - _smooth((t - t_out) / max(1.0 - t_out, 1e-6)) if t_out < 1.0 else 1.0
    return up * down


class _Builder:
    def __init__(self, rig: Rig, params: dict):
        self.rig, self.p = rig, params
        self.pose = Pose.rest(rig.n)

    def rot(self, joints, axis, angle):
        for j in np.atleast_1d(joints):
            self.pose.local[j] += axis * angle

    def spread(self, joints, axis, total):
        """Distribute a rotation evenly over a chain (neck, spine, tail)."""
        self.rot(joints, axis, total / len(joints))

    def leg(self, leg, swing=0.0, flex=0.0, abduct=0.0):
        """swing: + moves the foot backward; flex: folds the leg (lifts the foot); abduct: foot outward."""
        top, mid, low, toe = self.rig.legs[leg]
        side = 1.0 if leg[1] == "l" else -1.0
        self.rot(top, X, swing)
        self.rot(top, Y, side * abduct)
        if leg[0] == "f":      # elbow slightly forward, carpus folds the paw back and up
            self.rot(mid, X, -0.35 * flex)
            self.rot(low, X, 1.1 * flex)
            self.rot(toe, X, 0.4 * flex)
        else:                  # stifle folds back, hock forward
            self.rot(mid, X, 0.7 * flex)
            self.rot(low, X, -0.9 * flex)
            self.rot(toe, X, 0.4 * flex)


def _gait(b: _Builder, t, phases, swing_deg, flex_deg, bounce):
    p, rig = b.p, b.rig
    cyc = p["cycles"] * t + p["phase"]
    amp = p["amp"] * p["swing"]
    for leg, ph in phases.items():
        u = 2 * np.pi * (cyc + ph)
        b.leg(leg, swing=amp * swing_deg * DEG * np.sin(u), flex=p["amp"] * flex_deg * DEG * max(0.0, -np.cos(u)))
    # Lateral undulation of spine and tail (strong in lizards), vertical bob, head nod.
    u = 2 * np.pi * cyc
    b.spread(rig.spine[1:], Z, p["spine_flex"] * 10 * DEG * p["amp"] * np.sin(u))
    b.spread(rig.tail, Z, -p["spine_flex"] * 20 * DEG * p["amp"] * np.sin(u - 0.8))
    b.rot(rig.neck[0], X, 4 * DEG * np.sin(2 * u))
    b.pose.root_trans[2] += bounce * np.sin(2 * u)


def walk(b, t):
    _gait(b, t, {"hl": 0.0, "fl": 0.25, "hr": 0.5, "fr": 0.75}, 20, 35, 0.01)


def trot(b, t):
    _gait(b, t, {"fl": 0.0, "hr": 0.0, "fr": 0.5, "hl": 0.5}, 26, 50, 0.02)


def gallop(b, t):
    _gait(b, t, {"hl": 0.0, "hr": 0.1, "fl": 0.55, "fr": 0.65}, 36, 60, 0.03)
    u = 2 * np.pi * (b.p["cycles"] * t + b.p["phase"])
    flexion = b.p["amp"] * b.p["spine_flex"] * 14 * DEG * np.sin(u)        # back arches and extends
    b.spread(b.rig.spine[1:], X, flexion)
    b.rot(b.rig.root, X, -0.5 * flexion)
    b.spread(b.rig.neck, X, -0.6 * flexion)
    b.rot(b.rig.tail[0], X, 15 * DEG * b.p["amp"])


def jump(b, t):
    p, rig = b.p, b.rig
    t0 = p["t_in"]
    crouch = _envelope(t, t0, t0 + 0.15, t0 + 0.2) + 0.6 * _envelope(t, t0 + 0.5, t0 + 0.6, t0 + 0.65)
    air = _envelope(t, t0 + 0.2, t0 + 0.3, t0 + 0.45)
    a = p["amp"]
    for leg in rig.legs:
        front = leg[0] == "f"
        b.leg(leg, swing=a * (20 if not front else -10) * DEG * crouch, flex=a * 45 * DEG * crouch)
        # In the air the forelegs reach forward and fold, the hind legs stretch back.
        b.leg(leg, swing=a * (-35 if front else 40) * DEG * air, flex=a * (60 if front else 10) * DEG * air)
    b.rot(rig.root, X, -a * 18 * DEG * air + a * 8 * DEG * crouch)
    b.spread(rig.neck, X, a * 15 * DEG * air)
    b.rot(rig.tail[0], X, a * 25 * DEG * air)
    b.pose.root_trans[2] += a * 0.3 * p["L"] * air - 0.15 * p["L"] * crouch


def lie_down(b, t):
    p, rig = b.p, b.rig
    s = p["amp"] * _envelope(t, p["t_in"], p["t_hold"], p["t_out"])
    for leg in ("fl", "fr"):          # forelegs stretched forward, paws back to flat
        b.leg(leg, swing=-55 * DEG * s)
        b.rot(rig.legs[leg][3], X, 45 * DEG * s)
    for leg in ("hl", "hr"):
        b.leg(leg, swing=-45 * DEG * s, flex=110 * DEG * s, abduct=8 * DEG * s)
    b.spread(rig.neck, X, -15 * DEG * s)
    b.rot(rig.tail[0], X, -15 * DEG * s)
    b.spread(rig.tail, Z, p["side"] * 30 * DEG * s)
    b.pose.root_trans[2] -= 0.6 * p["leg_h"] * p["L"] * s


def sit(b, t):
    p, rig = b.p, b.rig
    s = p["amp"] * _envelope(t, p["t_in"], p["t_hold"], p["t_out"])
    pitch = 35 * DEG * s
    b.rot(rig.root, X, -pitch)                       # front up, about the pelvis
    for leg in ("fl", "fr"):
        b.leg(leg, swing=pitch + 5 * DEG * s)        # forelegs back to vertical
    for leg in ("hl", "hr"):
        b.leg(leg, swing=pitch - 60 * DEG * s, flex=100 * DEG * s, abduct=6 * DEG * s)
    b.spread(rig.neck, X, 0.7 * pitch)
    b.rot(rig.tail[0], X, 0.8 * pitch)
    b.spread(rig.tail, Z, p["side"] * 25 * DEG * s)


def rear_up(b, t):
    p, rig = b.p, b.rig
    s = p["amp"] * _envelope(t, p["t_in"], p["t_hold"], p["t_out"])
    pitch = 45 * DEG * s
    b.rot(rig.root, X, -pitch)
    for leg in ("hl", "hr"):
        b.leg(leg, swing=pitch - 10 * DEG * s, flex=25 * DEG * s)
    paw = np.sin(2 * np.pi * (p["cycles"] * t + p["phase"]))
    for k, leg in enumerate(("fl", "fr")):
        b.leg(leg, swing=(-25 + 12 * paw * (1 - 2 * k)) * DEG * s, flex=70 * DEG * s)
    b.spread(rig.neck, X, 0.6 * pitch)
    b.rot(rig.tail[0], X, 0.5 * pitch)


def turn_head(b, t):
    p, rig = b.p, b.rig
    s = p["amp"] * _envelope(t, p["t_in"], p["t_hold"], p["t_out"])
    look = np.sin(2 * np.pi * (p["cycles"] * t + p["phase"]))       # look around while turned
    b.spread(rig.neck, Z, p["side"] * 60 * DEG * s + 15 * DEG * p["amp"] * look)
    b.spread(rig.neck, X, -12 * DEG * s * p["tilt"])
    b.rot(rig.head, Y, p["side"] * 15 * DEG * s * p["tilt"])
    b.spread(rig.spine[1:], Z, p["side"] * 10 * DEG * s)


def graze(b, t):
    p, rig = b.p, b.rig
    s = p["amp"] * _envelope(t, p["t_in"], p["t_hold"], p["t_out"])
    b.spread(rig.neck[:-1], X, 75 * DEG * s)
    b.rot(rig.head, X, 20 * DEG * s)
    b.spread(rig.neck, Z, p["side"] * 12 * DEG * s)
    chew = 0.5 + 0.5 * np.sin(2 * np.pi * (3 * p["cycles"] * t + p["phase"]))
    b.rot(rig.jaw, X, 12 * DEG * s * chew)
    for leg in ("fl", "fr"):
        b.leg(leg, swing=-8 * DEG * s, abduct=6 * DEG * s)


def wag_tail(b, t):
    p, rig = b.p, b.rig
    s = _envelope(t, 0.0, p["t_in"], 1.0)
    raise_ = p["tilt"] * 30 * DEG * p["amp"]
    b.rot(rig.tail[0], X, raise_ * s)
    for k, j in enumerate(rig.tail):
        u = 2 * np.pi * (p["cycles"] * t + p["phase"] - 0.12 * k)
        b.rot(j, Z, p["amp"] * 22 * DEG * s * np.sin(u))
    b.rot(rig.root, Z, -3 * DEG * s * np.sin(2 * np.pi * (p["cycles"] * t + p["phase"])))


def scratch(b, t):
    p, rig = b.p, b.rig
    s = p["amp"] * _envelope(t, p["t_in"], p["t_hold"], p["t_out"])
    side = p["side"]
    leg = "hl" if side > 0 else "hr"
    quick = np.sin(2 * np.pi * (4 * p["cycles"] * t + p["phase"]))
    b.leg(leg, swing=(-70 + 10 * quick) * DEG * s, flex=(70 + 15 * quick) * DEG * s, abduct=20 * DEG * s)
    b.spread(rig.neck, Z, side * 55 * DEG * s)
    b.spread(rig.neck, X, 20 * DEG * s)
    b.rot(rig.head, Y, -side * 20 * DEG * s)
    b.rot(rig.root, Y, -side * 6 * DEG * s)
    b.spread(rig.spine[1:], Z, side * 15 * DEG * s)


def stretch_bow(b, t):
    p, rig = b.p, b.rig
    s = p["amp"] * _envelope(t, p["t_in"], p["t_hold"], p["t_out"])
    pitch = 22 * DEG * s
    b.rot(rig.root, X, pitch)                        # chest down, about the pelvis
    for leg in ("hl", "hr"):
        b.leg(leg, swing=-pitch)
    for leg in ("fl", "fr"):
        b.leg(leg, swing=-pitch - 55 * DEG * s, flex=-15 * DEG * s)
    b.spread(rig.neck, X, -1.2 * pitch)
    b.rot(rig.tail[0], X, 30 * DEG * s)


def paw(b, t):
    p, rig = b.p, b.rig
    s = p["amp"] * _envelope(t, p["t_in"], p["t_hold"], p["t_out"])
    leg = "fl" if p["side"] > 0 else "fr"
    beat = np.sin(2 * np.pi * (p["cycles"] * t + p["phase"]))
    b.leg(leg, swing=(-35 + 20 * beat) * DEG * s, flex=(60 + 20 * beat) * DEG * s)
    b.spread(rig.neck, X, 15 * DEG * s)
    b.rot(rig.root, Y, -p["side"] * 4 * DEG * s)


def shake(b, t):
    p, rig = b.p, b.rig
    s = _envelope(t, p["t_in"], p["t_in"] + 0.1, p["t_out"])
    for k, j in enumerate(rig.spine + rig.neck):
        u = 2 * np.pi * (3 * p["cycles"] * t + p["phase"] - 0.1 * k)
        b.rot(j, Y, p["amp"] * 12 * DEG * s * np.sin(u))
    for k, j in enumerate(rig.tail):
        b.rot(j, Z, p["amp"] * 15 * DEG * s * np.sin(2 * np.pi * (3 * p["cycles"] * t - 0.1 * k)))


def articulate(b, t):
    """Training-only augmentation (not a motion family of any split's evaluation): every joint group follows
    its own slow random curve, so the two frames of a pair are two unrelated poses and the prior sees joint
    combinations no single family makes. Each range spans what the TRAINING families reach (lie_down,
    jump, rear_up, stretch_bow, graze, turn_head, ...); the held-out families (trot, sit, scratch) set none."""
    p, rig = b.p, b.rig
    r = np.random.default_rng([p["noise_seed"], 1])   # the same curves at every t of one sequence

    def curve(lo, hi):
        f, ph, w = r.uniform(0.2, 1.0), r.uniform(0.0, 1.0), r.uniform(0.3, 1.0)
        return (0.5 * (lo + hi) + 0.5 * (hi - lo) * w * np.sin(2 * np.pi * (f * t + ph))) * DEG

    for leg in rig.legs:
        b.leg(leg, swing=curve(-55, 40), flex=curve(-15, 110), abduct=curve(-2, 10))
    b.rot(rig.root, X, curve(-45, 22))
    b.spread(rig.spine[1:], X, curve(-14, 14))
    b.spread(rig.spine[1:], Z, curve(-15, 15))
    b.spread(rig.neck, X, curve(-15, 75))
    b.spread(rig.neck, Z, curve(-60, 60))
    b.rot(rig.head, Y, curve(-15, 15))
    b.rot(rig.tail[0], X, curve(-15, 30))
    b.spread(rig.tail, Z, curve(-30, 30))
    b.rot(rig.jaw, X, max(0.0, curve(-12, 12)))


def legs_swung(rig: Rig, swings_deg: dict) -> Pose:
    """The rest pose with each named leg ("fl", "fr", "hl", "hr") swung by its angle in degrees (+ moves the
    foot backward), nothing else moved: the controlled edits of tools/diagnose.py --legs."""
    b = _Builder(rig, {})
    for leg, angle in swings_deg.items():
        b.leg(leg, swing=angle * DEG)
    return b.pose


FAMILIES = {
    "walk": walk, "trot": trot, "gallop": gallop, "jump": jump, "lie_down": lie_down, "sit": sit,
    "rear_up": rear_up, "turn_head": turn_head, "graze": graze, "wag_tail": wag_tail, "scratch": scratch,
    "stretch_bow": stretch_bow, "paw": paw, "shake": shake,
}
# Training-only augmentation (dataset.TRAIN_ONLY_MOTIONS): not in FAMILIES, so no evaluation split draws it.
AUGMENT = {"articulate": articulate}
# Cycles per sequence for the periodic part of each family.
_CYCLES = {"walk": (1.0, 2.5), "trot": (1.5, 3.5), "gallop": (2.0, 4.0), "wag_tail": (2.0, 5.0),
           "shake": (2.0, 4.0)}
_LOCOMOTION = {"walk", "trot", "gallop", "jump"}


def sample_params(family: str, identity: dict, rng: np.random.Generator, n_joints: int) -> dict:
    """Random amplitude, speed, phase, timing and root motion of one sequence (JSON-serialisable)."""
    t_in = float(rng.uniform(0.0, 0.25))
    t_hold = float(t_in + rng.uniform(0.2, 0.4))
    p = {
        "family": family,
        "amp": float(rng.uniform(0.6, 1.2)),
        "cycles": float(rng.uniform(*_CYCLES.get(family, (0.5, 2.0)))),
        "phase": float(rng.uniform(0.0, 1.0)),
        "side": float(rng.choice([-1.0, 1.0])),
        "tilt": float(rng.uniform(-1.0, 1.0)),
        "t_in": t_in, "t_hold": t_hold,
        "t_out": float(rng.uniform(t_hold + 0.1, 1.3)),   # >= 1: holds the pose to the end
        "yaw": float(rng.uniform(-25.0, 25.0)) * DEG,      # root turn over the sequence
        "advance": float(rng.uniform(0.5, 2.0)) if family in _LOCOMOTION else 0.0,
        "noise_amp": float(rng.uniform(1.0, 4.0)) * DEG,
        "noise_seed": int(rng.integers(2 ** 31)),
        "L": identity["L"], "leg_h": identity["leg_h"],
        "swing": identity["swing"], "spine_flex": identity["spine_flex"],
    }
    return p


def pose_at(rig: Rig, params: dict, t: float) -> Pose:
    """The pose of sequence `params` at normalised time t in [0, 1]."""
    b = _Builder(rig, params)
    (FAMILIES.get(params["family"]) or AUGMENT[params["family"]])(b, t)
    # Low-frequency per-joint noise so that no two sequences share exact joint curves.
    nrng = np.random.default_rng(params["noise_seed"])
    freq = nrng.uniform(0.3, 1.5, size=(rig.n, 3))
    phase = nrng.uniform(0.0, 2 * np.pi, size=(rig.n, 3))
    b.pose.local += params["noise_amp"] * np.sin(2 * np.pi * freq * t + phase)
    b.pose.root_rot += Z * params["yaw"] * (t - 0.5)
    b.pose.root_trans[1] -= params["advance"] * params["L"] * t       # forward is -y
    return b.pose
