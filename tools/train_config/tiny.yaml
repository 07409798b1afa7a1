# Candidate "tiny" (measured, not chosen): 512-point cloud, 48 anchors, widths 32/64.
name: tiny
model:
  encoder_kwargs: {npoints_per_layer: [512, 128, 48], nneighbor: 16, nneighbor_reduced: 10, nfinal_transformers: 2,
                   d_transformer: 64, d_reduced: 32, full_SA: true}
  decoder_kwargs: {dim_inp: 64, dim: 48, nneigh: 7, hidden_dim: 48, n_blocks: 4, out_dim: 3}
train: {batch_size: 4, n_surface: 512, n_space: 512, stage1_steps: 12000}
