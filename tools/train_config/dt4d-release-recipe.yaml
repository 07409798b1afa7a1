# The release's configuration (Tang et al. 2022; its config/deform4d/{forward,backward,arbitrary}.yaml) on
# DeformingThings4D animals (docs/MODEL.md "The paper's data path (DeformingThings4D)"). One command, resumable:
#   torchrun --standalone --nproc_per_node 4 tools/train.py --recipe tools/train_config/dt4d-release-recipe.yaml \
#       --run-dir runs/dt4d --device cuda
# batch_size is the global batch, shared out over the processes (16 = 4 x 4 on 4 GPUs).
#
# The release trains the backward and the forward net apart for 600 epochs of its canonical-pose pairs (batch
# 16, lr 5e-4, x0.1 every 200 epochs), then end to end for 100 epochs of 36,000 pairs of two frames (batch 8,
# lr 5e-5, x0.1 after 50 epochs: 450,000 steps). Here one stage-1 step trains both nets on the same batch. The
# stage-1 epoch is as long as the canonical pairs of your copy's train split: `python3 -m nsdp_train.dt4d
# --recipe tools/train_config/dt4d-release-recipe.yaml` prints their count and the release's steps. The steps
# below assume 23,000 canonical pairs (1,438 steps an epoch), an estimate: train_seen.lst is 22.7 kB of names
# (~1,380 sequences) and DeformingThings4D's animals average 50 frames (88,137 over 1,772 animations), 17 kept;
# change the `until`s and lr_restart steps to what the command prints for your copy (PYTHONPATH=tools).
# Validation (and what export writes) reads the val split: 40 train sequences held out (the release validated
# on S1, which nothing here reads).
name: dt4d-release
stages:
  - name: "stage 1: the nets apart on canonical-pose pairs, batch 16, lr 5e-4 (x0.1 at epochs 200, 400)"
    until: 862800
    model:
      encoder_kwargs: {npoints_per_layer: [5000, 500, 100], nneighbor: 16, nneighbor_reduced: 10,
                       nfinal_transformers: 3, d_transformer: 256, d_reduced: 120, full_SA: true}
      decoder_kwargs: {dim_inp: 256, dim: 200, nneigh: 7, hidden_dim: 128, n_blocks: 5, out_dim: 3}
    train:
      data: dt4d
      dt4d_pairs: canonical
      dt4d_interval: 3
      batch_size: 16
      # The release's loss is the l2 of its 5,000 near-surface space samples alone, in both stages (its
      # train_on_batch_with_cano / _with_arbitrary); the surface queries are kept for validation to read.
      n_surface: 1024
      n_space: 5000
      w_surface: 0.0
      w_canonical_stage2: 0.0
      release_handle_prob: 1.0   # the release trains on its handle set (head, tail, feet) only
      stage1_steps: 862800
      lr: 5.0e-4
      lr_stage2: 5.0e-5
      lr_restart: [[287600, 5.0e-5], [575200, 5.0e-6], [862800, 5.0e-5], [1087800, 5.0e-6]]
      grad_clip: 0               # the release clips no gradient
      data_workers: 8
      threads: 4
      log_every: 50
      val_every: 2000
      val_pairs: 16
      checkpoint_minutes: 10.0
  - name: "stage 2: end to end on pairs of two frames, batch 8, lr 5e-5 (x0.1 after 50 epochs of 36,000 pairs)"
    until: 1312800
    train: {dt4d_pairs: arbitrary, batch_size: 8}
