# Issue 25: the prior on real rigged animals (tools/realanimals: Quaternius' CC0 packs in ../shared/animals,
# val-real held out) together with synthquad, continuing the default model's weights (runs/small-a256 step
# 29,017 via --init-from; the same tensors and anchors). Half of the training pairs are real animals with the
# density / proportion / up-axis randomisation of realanimals.AUGMENT; the appended handle vertices are capped
# as SPEC 5 caps them at inference (subdivided meshes have thousands); 128 triangles per pair add the edge term
# (issue 25 item 3: a smoother field), weight 3 so that it starts near the size of the surface term (first
# steps from the default model, half-real batches: end-to-end surface 0.0086, edge 0.0036).
# Validation and best.pt: synthquad val + val-real, 8 pairs each per handle set.
name: real-a256
base: small-a256.yaml
train: {lr_restart: [[11000, 1.0e-4], [15765, 1.0e-4], [18755, 1.0e-4], [23352, 1.0e-4], [27605, 1.0e-4],
                     [29017, 1.0e-4]],
        real_share: 0.5, val_real: true, cap_handle_vertices: true, n_edge_faces: 128, w_edge: 3.0}
