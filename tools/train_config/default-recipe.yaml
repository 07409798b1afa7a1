# The default model's lineage (docs/MODEL.md "Training so far"; runs/small, runs/small-a192, runs/small-a256,
# runs/real-a256) as one run from scratch: `python3 tools/train.py --recipe tools/train_config/default-recipe.yaml
# --run-dir runs/default` (resumes from runs/default/last.pt). Each stage starts at the previous one's `until`
# and names only what changed there; the reasons are in the comments of small.yaml, small-a192.yaml,
# small-a256.yaml and real-a256.yaml, which the original runs used. models/default.safetensors is step 29,500
# (stage 13, which reads the real animals of ../shared/animals); the previous default was step 29,000 (stage 12).
# Validation (and the selection of what export writes) reads synthquad's val split from the start and val-real
# in stage 13, which the original runs before real-a256 did not (they validated on S1/S2, then val): that
# changes no training step.
name: default
stages:
  - name: "1: stage 1, 64 anchors, constant lr, frames scaled by the rest pose (synthquad before e13a7f6)"
    until: 1853
    model:
      encoder_kwargs: {npoints_per_layer: [1024, 192, 64], nneighbor: 16, nneighbor_reduced: 10,
                       nfinal_transformers: 2, d_transformer: 80, d_reduced: 40, full_SA: true}
      decoder_kwargs: {dim_inp: 80, dim: 64, nneigh: 7, hidden_dim: 64, n_blocks: 4, out_dim: 3}
    train: {batch_size: 4, n_surface: 512, n_space: 512, stage1_steps: 12000, frame_scale: rest, knn: exact}
  - name: "2: frames scaled by the source frame's own sigma_1 (synthquad e13a7f6; restart at 02:43 UTC)"
    until: 4537
    train: {frame_scale: source}
  - name: "3: lr halves every 3,000 steps; stage 2 (end to end, 1.25e-4) from step 5,220"
    until: 5925
    train: {lr_halve_every: 3000, stage1_steps: 5220, lr_stage2: 1.25e-4}
  - name: "4: training kNN by one batched product (commit 9738fea)"
    until: 11000
    train: {knn: product}
  - name: "5: 256 handle-vertex queries per pair; lr restarts at 1e-4"
    until: 11267
    train: {n_handle_queries: 256, w_handle: 1.0, lr_restart: [[11000, 1.0e-4]]}
  - name: "6: 96 anchors (runs/small; the 64-anchor run was /tmp/exp/small-a64, outside the repository)"
    until: 11387
    model_overrides: {encoder_kwargs: {npoints_per_layer: [1024, 192, 96]}}
  - name: "7: random articulation, one family of the train split"
    until: 12201
    train: {articulate: true}
  - name: "8: moving average of the weights (decay 0.999)"
    until: 15765
    train: {ema_decay: 0.999}
  - name: "9: articulation 0.3 of the training sequences; lr restarts at 1e-4"
    until: 18755
    train: {articulate: 0.3, lr_restart: [[11000, 1.0e-4], [15765, 1.0e-4]]}
  - name: "10: 192 anchors (runs/small-a192); lr restarts at 1e-4"
    until: 23352
    model_overrides: {encoder_kwargs: {npoints_per_layer: [1024, 384, 192]}}
    train: {lr_restart: [[11000, 1.0e-4], [15765, 1.0e-4], [18755, 1.0e-4]]}
  - name: "11: lr restarts at 1e-4"
    until: 27604
    train: {lr_restart: [[11000, 1.0e-4], [15765, 1.0e-4], [18755, 1.0e-4], [23352, 1.0e-4]]}
  - name: "12: 256 anchors (runs/small-a256, the previous default's run); lr restarts at 1e-4 from step 27,605"
    until: 29017
    model_overrides: {encoder_kwargs: {npoints_per_layer: [1024, 512, 256]}}
    train: {lr_restart: [[11000, 1.0e-4], [15765, 1.0e-4], [18755, 1.0e-4], [23352, 1.0e-4], [27605, 1.0e-4]]}
  - name: "13: real animals for half the pairs, val-real, capped handle vertices, the edge term (runs/real-a256, the default model's run); lr restarts at 1e-4 from step 29,017"
    train: {real_share: 0.5, val_real: true, cap_handle_vertices: true, n_edge_faces: 128, w_edge: 3.0,
            lr_restart: [[11000, 1.0e-4], [15765, 1.0e-4], [18755, 1.0e-4], [23352, 1.0e-4], [27605, 1.0e-4],
                         [29017, 1.0e-4]]}
