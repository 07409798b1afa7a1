# Experiment (session 5, from runs/small step 18755 via --init-from): small.yaml with 192 anchors and 384
# mid-level points ([1024, 384, 192]; npoints_per_layer sets no tensor shape). Why: the decoder attends almost
# evenly to its 7 nearest anchors (tools/diagnose.py --legs --attention), which at 96 anchors lie 0.05-0.28 from a
# foot, so the two feet of a pair get the mean of both. With denser anchors the 7 nearest are nearer. With NO
# retraining, at [1024, 384, 192] the legs probe (forward only) goes 4.70 / 0.50 / 15.38 / 12.24 / 0.51 ->
# 2.73 / 1.11 / 6.00 / 4.92 / 1.08: legs that move apart improve 2.5x; legs that move together get worse, as the
# codes were trained at 96. A step costs 2.6x small's (3.52 s against 1.35, --bench 6 --stage 2, alone).
# The lr stays at 1e-4 (small's would halve to 5e-5 at step 18765).
# Session 7 (step 23352): the lr restarts at 1e-4. It had halved to 5e-5 at step 21755, and on 60 pairs
# (tools/evaluate.py --pairs 60 --methods model) S1 went flat under it: 2.103 -> 2.100e-3 from step 22346 to 23211.
# The session-2..4 reasons for the train keys it shares are in small.yaml.
name: small-a192
base: small.yaml
model_overrides: {encoder_kwargs: {npoints_per_layer: [1024, 384, 192]}}
train: {lr_restart: [[11000, 1.0e-4], [15765, 1.0e-4], [18755, 1.0e-4], [23352, 1.0e-4]]}
