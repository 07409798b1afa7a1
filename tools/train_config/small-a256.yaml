# Experiment (session 9, from runs/small-a192 step 27604 via --init-from): small-a192.yaml with 256 anchors and
# 512 mid-level points ([1024, 512, 256]; npoints_per_layer sets no tensor shape). Why: at 192 anchors the 300-pair
# S1 l2 (tools/evaluate.py --methods model) sat at 1.901-1.913e-3 from step 25671 to 27421 (bar 1.899), and the
# decoder still averages its 7 nearest anchors, so nearer anchors are the lever that worked at 96 -> 192. With NO
# retraining, step 26651 at [1024, 512, 256] moves the 300-pair S1 from 1.901 to 2.016e-3 (S2 1.292 -> 1.380)
# while the handle l2 falls 2.165 -> 1.788e-3: the handles follow better, the codes were trained at 192.
# The lr restarts at 1e-4 (it had halved to 5e-5 at step 26352).
# The reasons for the train keys it shares are in small-a192.yaml and small.yaml.
name: small-a256
base: small-a192.yaml
model_overrides: {encoder_kwargs: {npoints_per_layer: [1024, 512, 256]}}
train: {lr_restart: [[11000, 1.0e-4], [15765, 1.0e-4], [18755, 1.0e-4], [23352, 1.0e-4], [27605, 1.0e-4]]}
