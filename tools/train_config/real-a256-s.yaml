# Issue 25: the synthquad phase of real-a256-nc2s.yaml from runs/real-a256/last.pt (step 30,763) instead of
# from real-a256-nc2's last.pt (session 25, 2026-12-25). nc2s's start was lost with session 24's machine, and
# rebuilding it costs 1,000 steps (~85 min here) before the phase itself; real-a256 at 30,763 is the only
# resume state left, and its export failed the rule on synthquad val alone ((b): 1.073x, 1.02x allowed).
# Same settings as nc2s: synthquad pairs only, the normal term (w_normal 0.05), BatchNorm calibrated on the
# half-real pairs of the real runs (calib_real_share 0.5). Validation and best.pt as theirs.
name: real-a256-s
base: real-a256-nc2s.yaml
# autocast auto (session 25): bfloat16 where the CPU multiplies it natively (the Zen 5 of nc2s), float32 on this
# session's AVX2 Zen 3, where bfloat16 is emulated (python3 tools/train.py --config ... --bench 3 --stage 2:
# 25.8 s a step under bfloat16 autocast, 7.7 s in float32).
train: {autocast: auto}
