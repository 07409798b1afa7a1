# Issue 25: a synthquad phase after the real-animal fork (session 24, 2026-12-25). Under half-real batches the
# network's synthquad val l2 drifts up (0.93 at step 29,500, the default, to 1.1-1.2 in every real run's own
# validations), and the fork's export rule failed on synthquad val ((b): 1.064x the default's refined l2,
# 1.02x allowed) while it passed on val-real. This run continues runs/real-a256-nc2 (--init-from its last.pt:
# weights, moving average, optimiser, schedule) on synthquad pairs only, with the normal term kept, to see whether
# a short phase brings synthquad back before val-real loses what the real pairs gave. BatchNorm is calibrated on
# the same half-real pairs as the fork's (calib_real_share: the same draws), so that only the gradients' data
# changes. Validation and best.pt as the fork's: synthquad val + val-real, no bound.
name: real-a256-nc2s
base: real-a256-nc.yaml
train: {real_share: 0.0, calib_real_share: 0.5}
