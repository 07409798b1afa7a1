# Experiment (session 9, from runs/small-a192 step 27604 via --init-from): small-a192.yaml with 256 anchors and
# 512 mid-level points ([1024, 512, 256]; npoints_per_layer sets no tensor shape). Why: at 192 anchors the 300-pair
# S1 l2 (tools/evaluate.py --methods model) sat at 1.901-1.913e-3 from step 25671 to 27421 (bar 1.899), and the
# decoder still averages its 7 nearest anchors, so nearer anchors are the lever that worked at 96 -> 192. With NO
# retraining, step 26651 at [1024, 512, 256] moves the 300-pair S1 from 1.901 to 2.016e-3 (S2 1.292 -> 1.380)
# while the handle l2 falls 2.165 -> 1.788e-3: the handles follow better, the codes were trained at 192.
# The lr restarts at 1e-4 (it had halved to 5e-5 at step 26352).
name: small-a256
model:
  encoder_kwargs: {npoints_per_layer: [1024, 512, 256], nneighbor: 16, nneighbor_reduced: 10, nfinal_transformers: 2,
                   d_transformer: 80, d_reduced: 40, full_SA: true}
  decoder_kwargs: {dim_inp: 80, dim: 64, nneigh: 7, hidden_dim: 64, n_blocks: 4, out_dim: 3}
# Session 2 (step 4537): val l2 had flattened at lr 5e-4 since step ~3000, so the lr halves every 3000 steps
# (2.5e-4 from 3000) and stage 2 (end to end, 1.25e-4, halving every 3000) starts where the session-2 run
# stopped stage 1 (step 5220), to leave stage 2 most of that session: the model misses its
# own handles by as much as its free vertices (handle l2 6.6-10.6e-3 at step 3450), and stage 1 never shows the
# forward net the backward net's canonical cloud it meets at inference.
# Session 3 (step 11000): tools/diagnose.py put most of the error on the handle vertices (end to end 3.07e-3
# there against 1.81e-3 on free vertices, step 10205), and --exact-handles, which fixes only that, takes S1 from
# 0.32x to 0.19x of no deformation. So each pair adds 256 handle vertices as queries (weight 1, on top of the
# area-weighted surface samples), and the lr restarts at 1e-4 (it had halved to 6.25e-5 with val l2 flat).
train: {batch_size: 4, n_surface: 512, n_space: 512, stage1_steps: 5220, lr_halve_every: 3000, lr_stage2: 1.25e-4,
        n_handle_queries: 256, w_handle: 1.0, lr_restart: [[11000, 1.0e-4], [15765, 1.0e-4], [18755, 1.0e-4], [23352, 1.0e-4], [27605, 1.0e-4]], articulate: 0.3,
        ema_decay: 0.999}
# Step 11267: 96 anchors instead of 64 (npoints_per_layer sets no tensor shape, so the weights carry over:
# tools/train.py --init-from). With no retraining, 96 anchors cut the forward net's handle-vertex error by 10-19 %
# on 8 S1/S2 pairs (a throwaway loop over tools/diagnose.py pair_errors); a step costs 1.38x (--bench 12, stage 2).
# From step 11387 the train split adds synthquad's random-articulation sequences (motion.articulate: each joint
# group on its own slow random curve within the ranges of the TRAINING families; 1 of 12 families). The
# backward net is S1's bottleneck: end to end it doubles the forward net's handle error on held-out motions
# (9.1 against 4.4e-3 on 8 S1 pairs at step 11000) but not on S2 (4.0 against 3.8e-3).
# From step 12201 the run keeps a moving average of the weights (decay 0.999, a ~1,000-step horizon), and
# validation and export use it: between validations 250 steps apart the 8-pair S2 l2 jumped 2.37 -> 3.56e-3
# (steps 11750 -> 12000), so which step gets exported was a lottery at lr 1e-4.
# Session 4 (step 15765): on the 300 S1 pairs of docs/MODEL.md the mean l2 is carried by a few trot pairs of
# long-legged identities (5 pairs = 12 % of the S1 sum, handle l2 48-74e-3), and there the FORWARD net already
# misses the feet on the true canonical pose (diagnose pair_errors: 19-36e-3): trot swings the diagonal legs
# against each other, which no training family does at that amplitude (walk: four phases, smaller; gallop: the
# two front legs together). Random articulation moves every leg on its own curve, but was 1 of 12 families; from
# here it is 0.3 of the training sequences, and the lr restarts at 1e-4 (it had halved to 5e-5, val flat).
