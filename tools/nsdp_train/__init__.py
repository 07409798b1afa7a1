"""Training of the NSDP prior (backward + forward TD-Net) on synthquad; `tools/train.py` is its command line.

One job per module, in the order a step uses them:
  config      the recipe's keys and their defaults, config files (`base:`, `model_overrides:`)
  recipe      a sequence of configs (stages of one run, each with its changes) and where a step falls in it
  data        synthquad splits, the cache (or DeformingThings4D's, train.data "dt4d")
  dt4d        DeformingThings4D: .anime files, the release's S1/S2 splits and pairs
  examples    one pair -> encoder clouds, handles and query triplets (numpy)
  batching    examples -> batches, batch k of a run, tensors
  workers     batches made ahead by forked processes (GPU runs)
  model       the reference model with the training kNN, the end-to-end pass, the losses
  schedule    stage, learning rate, optimiser and its parameter groups
  batchnorm   running statistics from one large batch; training mode
  ema         the moving average of the weights
  checkpoint  the resume state (compact: optimiser moments in bfloat16) and the selected weights
  validation  the fixed validation batches (synthquad `val`) and their metrics
  loop        the Trainer: one run, resumable
  distributed several processes through torchrun (DDP): a rank's share of each batch, what ranks agree on
  export      the nsdp model file, its `trained_on`, the run summary, the step benchmark
  cli         the command line of tools/train.py
"""
