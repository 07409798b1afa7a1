"""The command line of tools/train.py."""

import argparse
import json
import os
import signal
from pathlib import Path

DESCRIPTION = """Train the NSDP prior (backward + forward TD-Net) on synthquad (tools/nsdp_train; docs/MODEL.md).

Stage 1 trains the backward net (source -> canonical) and the forward net (GT canonical + handles -> target)
separately; stage 2 fine-tunes end to end (source -> Omega_b -> Omega_f -> target). L2 = mean squared
distance. Adam. Validation, and the choice of what export writes (RUN_DIR/best.pt), read synthquad's val split.

Runs resume from RUN_DIR/last.pt automatically. Examples:
  python3 tools/train.py --recipe tools/train_config/default-recipe.yaml --run-dir runs/default  # from scratch
  nice -n 19 python3 tools/train.py --config tools/train_config/small-a256.yaml --run-dir runs/small-a256
  python3 tools/train.py --config tools/train_config/small.yaml --bench 5        # steps/s, parameter count
  python3 tools/train.py --run-dir runs/small-a256 --export models/default.safetensors
  python3 tools/train.py --config tools/train_config/small.yaml --build-cache     # synthquad, every core
  torchrun --standalone --nproc_per_node 4 tools/train.py --recipe tools/train_config/dt4d-release-recipe.yaml \
      --run-dir runs/dt4d --device cuda   # the release's configuration on DeformingThings4D, 4 GPUs (DDP)
"""


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", help="YAML/JSON config (tools/train_config/*.yaml); a resume uses the run's own")
    p.add_argument("--recipe", help="a sequence of configs (tools/train_config/default-recipe.yaml): train "
                                    "through its stages in --run-dir, resuming where last.pt stopped")
    p.add_argument("--run-dir", help="output folder: last.pt, best.pt, log.jsonl (resumed automatically)")
    p.add_argument("--max-minutes", type=float, help="stop (and checkpoint) after this many minutes")
    p.add_argument("--max-steps", type=int, help="stop (and checkpoint) at this total step count")
    p.add_argument("--stage", choices=["auto", "1", "2"], default="auto",
                   help="auto: stage 1 for train.stage1_steps steps, then stage 2; 1/2: force a stage")
    p.add_argument("--init-from", metavar="CKPT",
                   help="start a new --run-dir from another run's checkpoint (same weights, other config)")
    p.add_argument("--widen", action="store_true",
                   help="with --init-from: the config has more channels; start from the checkpoint's function "
                        "(tools/widen.py)")
    p.add_argument("--device", default="cpu", help="torch device to train on (cpu, cuda); default cpu. Under "
                                                   "torchrun each process takes cuda:LOCAL_RANK (DDP; gloo on cpu)")
    p.add_argument("--bench", type=int, metavar="STEPS", help="time STEPS steps of --config and exit")
    p.add_argument("--export", metavar="OUT", help="export --run-dir's selected checkpoint to an nsdp model file")
    p.add_argument("--export-from", choices=["best", "last"], default="best",
                   help="best: best.pt, chosen on the val split (last.pt where a run has none); last: last.pt")
    p.add_argument("--summary", action="store_true", help="print --run-dir's progress as Markdown and exit")
    p.add_argument("--build-cache", action="store_true",
                   help="build the synthquad cache of the train and val splits on every core and exit")
    return p.parse_args(argv)


def main(argv=None):
    # On a shared 2-core machine at nice 19, spinning OpenMP workers burn our small share waiting for a
    # descheduled peer: passive waiting measured 3.7 s/step against 6.2 s/step (docs/MODEL.md).
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    args = parse_args(argv)
    import torch

    from .checkpoint import checkpoint_config, load_checkpoint
    from .config import load_config
    from .data import build_cache, open_dataset, training_splits
    from .distributed import Distributed
    from .export import bench, export, summary
    from .loop import Trainer
    from .recipe import RecipeRun, load_recipe

    if args.summary:
        print(summary(args.run_dir))
        return
    if args.export:
        if not args.run_dir:
            raise SystemExit("--export needs --run-dir")
        export(args.run_dir, args.export, which=args.export_from)
        return
    if args.recipe:
        if args.config or args.init_from or args.stage != "auto" or args.bench:
            raise SystemExit("--recipe sets every config itself: no --config, --init-from, --stage or --bench")
        if not args.run_dir:
            raise SystemExit("--recipe needs --run-dir")
        stages = load_recipe(args.recipe)
        if args.build_cache:
            n, seconds = build_cache(stages[0]["cfg"]["train"])
            print(f"synthquad cache: {n} identities in {seconds:.0f} s", flush=True)
            return
        torch.set_num_threads(stages[0]["cfg"]["train"]["threads"])
        dist = Distributed.init(args.device)
        log = _log_for(dist)
        run = RecipeRun(stages, args.run_dir, log=log, device=dist.device if dist else args.device, dist=dist)
        _stop_on_signals(run.stop)
        step = run.run(max_minutes=args.max_minutes, max_steps=args.max_steps)
        log(f"recipe {args.recipe}: step {step} in {args.run_dir}")
        if dist is not None:
            dist.close()
        return
    ckpt = Path(args.run_dir) / "last.pt" if args.run_dir else None
    if args.config:
        cfg = load_config(args.config)
    elif ckpt is not None and ckpt.exists():
        cfg = checkpoint_config(load_checkpoint(ckpt))
    else:
        raise SystemExit("need --config or --recipe (or a --run-dir holding last.pt)")
    if args.build_cache:
        n, seconds = build_cache(cfg["train"])
        print(f"synthquad cache: {n} identities in {seconds:.0f} s", flush=True)
        return
    torch.set_num_threads(cfg["train"]["threads"])
    forced = None if args.stage == "auto" else int(args.stage)
    if args.bench:
        bench(cfg, {"train": open_dataset("train", cfg["train"])}, args.bench, forced or 1)
        return
    if not args.run_dir:
        raise SystemExit("need --run-dir")
    if args.widen and not args.init_from:
        raise SystemExit("--widen needs --init-from")
    dist = Distributed.init(args.device)
    log = _log_for(dist)
    datasets = {s: open_dataset(s, cfg["train"], log=log) for s in training_splits(cfg["train"])}
    trainer = Trainer(cfg, args.run_dir, datasets, forced_stage=forced, log=log, init_from=args.init_from,
                      widen=args.widen, device=dist.device if dist else args.device, dist=dist)
    if trainer.main:
        (Path(args.run_dir) / "config.json").write_text(json.dumps(cfg, indent=1))

    def stop():
        trainer.stop = True
    _stop_on_signals(stop)
    trainer.run(max_minutes=args.max_minutes, max_steps=args.max_steps)
    if dist is not None:
        dist.close()


def _log_for(dist):
    """print for a single process and for rank 0 of a torchrun job; nothing for the other ranks."""
    if dist is None or dist.is_main:
        return lambda m: print(m, flush=True)
    return lambda m: None


def _stop_on_signals(stop):
    """SIGTERM and SIGINT save and stop (at the next step) instead of killing the run."""
    def handler(signum, _frame):
        print(f"signal {signum}: saving and stopping", flush=True)
        stop()
    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)
