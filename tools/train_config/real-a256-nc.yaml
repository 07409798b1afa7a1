# Issue 25, item 3 (a smoother field): real-a256 plus a normal term on the same 128 queried triangles per pair,
# mean 1 - n . n' of their predicted and true unit normals (nsdp_train.model.normal_error), the roughness FNC
# measures. Forked from runs/real-a256/last.pt at step 30,763 (--init-from: weights, moving average, optimiser,
# schedule). Weight 0.05 so that it starts near the size of the surface term, as the edge term's weight was
# chosen: on 6 training batches of that checkpoint the normal term was 0.141, end-to-end surface 0.0065, edge
# 0.00055 (/tmp script, 2026-12-25). Validation and best.pt as real-a256's: synthquad val + val-real.
name: real-a256-nc
base: real-a256.yaml
# From step 30,903 (session 21, 06:03 UTC) on, bfloat16 autocast (train.autocast; the positional MLPs and the decoder's
# per-query MLP in float32, nsdp_train.loop.FLOAT32_MODULES): 1.5-1.7x the steps per second here.
train: {w_normal: 0.05, autocast: bfloat16}
