# The default model's configuration (docs/MODEL.md): 1024-point cloud, 64 anchors, widths 40/80.
name: small
model:
  encoder_kwargs: {npoints_per_layer: [1024, 192, 64], nneighbor: 16, nneighbor_reduced: 10, nfinal_transformers: 2,
                   d_transformer: 80, d_reduced: 40, full_SA: true}
  decoder_kwargs: {dim_inp: 80, dim: 64, nneigh: 7, hidden_dim: 64, n_blocks: 4, out_dim: 3}
train: {batch_size: 4, n_surface: 512, n_space: 512, stage1_steps: 12000}
