# Experiment (session 5, from runs/small step 18755 via --init-from): small.yaml, with the first layer of each
# decoder's position encoding (decoder.ct1.fc_delta.0.weight, SPEC 2: delta = fc_delta(q - c_j)) trained at 30x
# the lr. Why: the decoder averages its 7 anchors. For the vertices of a hind foot, the softmax weights of the 7
# neighbours and the global token were 0.11-0.15 each, at anchor distances 0.05-0.22, with a per-channel logit
# spread of ~1.1; so a foot follows the mean of both feet and legs, while the encoder's anchor codes do tell the
# feet apart (a throwaway probe, session 5). Those weights act on offsets of ~0.1 and are still near their
# initial size (mean |w| 0.40), and Adam moves each weight ~lr per step, so sharp attention needs them ~10x
# larger: a higher lr for them alone gets there in thousands of steps instead of never. The lr stays at 1e-4
# (small's would halve to 5e-5 at step 18765).
name: small-delta
base: small.yaml
train: {lr_mult: {decoder.ct1.fc_delta.0.weight: 30.0},
        lr_restart: [[11000, 1.0e-4], [15765, 1.0e-4], [18755, 1.0e-4]]}
