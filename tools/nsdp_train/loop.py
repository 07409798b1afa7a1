"""The Trainer: one run's model, optimiser, data and loop; resumable from `run_dir/last.pt`."""

import contextlib
import functools
import json
import math
import re
import time
from pathlib import Path

import numpy as np
import torch

from .batching import batch_arrays, to_device, to_tensors
from .batchnorm import calibrate_batchnorm, calibration_batch, set_train_mode
from .checkpoint import load_checkpoint, save_checkpoint, save_selected
from .config import widths
from .data import VAL_REAL
from .ema import parameter_copy, swapped_in, update_ema
from .model import build_model, losses
from .schedule import learning_rate, make_optimizer, regrouped_optimizer_state, set_lr, stage_for
from .validation import evaluate, selectable, selection_label, selection_score, validation_sets
from .workers import Prefetcher


def read_log(path):
    """The records of a log.jsonl (none if it does not exist)."""
    path = Path(path)
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def keep_log_until(path, step):
    """Drops the records after `step` from the log at `path`: a resume redoes them, and the log keeps one
    record per step (issue 19: logs repeated steps after a resume)."""
    path = Path(path)
    if not path.is_file():
        return
    lines = [line for line in path.read_text().splitlines() if line.strip()]
    kept = [line for line in lines if json.loads(line)["step"] <= step]
    if len(kept) != len(lines):
        path.write_text("".join(line + "\n" for line in kept))


def _silent(_message):
    """The log of ranks other than 0 (rank 0 speaks for the job)."""


def native_bfloat16(device, cpu_flags=None):
    """Whether `device` multiplies bfloat16 in hardware: a CUDA device that supports it, or a CPU with AVX512-BF16
    or AMX-BF16 (`cpu_flags`: the flags of /proc/cpuinfo, read when None; unknown elsewhere: False). On other CPUs
    torch emulates bfloat16 matmuls, slower than float32 (docs/MODEL.md)."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    if device.type != "cpu":
        return False
    flags = _cpu_flags() if cpu_flags is None else set(cpu_flags)
    return bool({"avx512_bf16", "amx_bf16"} & flags)


@functools.cache
def _cpu_flags():
    """The flags of /proc/cpuinfo's first CPU, read once (`autocast` asks every training step); empty where
    there is no such file."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return frozenset()
    line = next((line for line in text.splitlines() if line.startswith("flags")), "")
    return frozenset(line.partition(":")[2].split())


def autocast_enabled(tcfg, device):
    """Whether the forward passes run under bfloat16 autocast (`train.autocast`: bfloat16 always, auto where
    the device has it natively, null never)."""
    mode = tcfg["autocast"]
    return mode == "bfloat16" or (mode == "auto" and native_bfloat16(device))


def autocast(tcfg, device):
    """The forward passes' precision (`train.autocast`): torch.autocast to bfloat16, or nothing."""
    if not autocast_enabled(tcfg, device):
        return contextlib.nullcontext()
    return torch.autocast(device.type, dtype=torch.bfloat16)


# Modules that run in float32 under `train.autocast` (by the last part of their name): the positional MLPs
# (fc_delta*: relative positions of nearby points) and the whole decoder (its cross-attention and per-query MLP
# down to the output positions). In bfloat16 they raised the trained model's losses by up to 2x (canonical
# surface) and its normal term by up to 50 % on the same batches (session 21, with the kNN then in bfloat16
# too); the per-query MLP alone in float32 left the normal term 5-22 % above float32's, the whole decoder
# -5 to +2 %, at the same step time (docs/MODEL.md). The encoders' attention stays in bfloat16.
FLOAT32_MODULES = ("fc_delta", "fc_delta1", "fc_delta2", "decoder", "init_enc", "fc_0", "fc_1", "fc_out")


# Of those, the positional MLPs of the encoders' full self-attention (final_transformers: 256 × 256 pairs a block,
# most of a step's memory traffic) hand their float32 output back rounded to the autocast dtype, so that the
# attention around them (q − k + δ into fc_gamma, v + δ into the weighted sum) stays in bfloat16 instead of being
# promoted to float32 and cast back per pair. Their inputs (relative positions) are still resolved in float32.
ROUNDED_OUTPUT = re.compile(r"encoder\.final_transformers\.\d+\.fc_delta$")


def _float32(value):
    """A tensor as float32, a named tuple of them (the decoder's Encoding) field by field; anything else as is."""
    if torch.is_tensor(value):
        return value.float()
    if isinstance(value, tuple) and hasattr(value, "_fields"):
        return type(value)(*[_float32(v) for v in value])
    return value


def keep_float32(model, rounded_output=ROUNDED_OUTPUT):
    """Makes FLOAT32_MODULES of `model` run in float32 inside an autocast region (their inputs cast up); those
    whose full name `rounded_output` matches return their output in the autocast dtype."""
    def wrapped(forward, rounded):
        def run(*args, **kwargs):
            device = next((a.device.type for a in args if torch.is_tensor(a)), "cpu")
            dtype = torch.get_autocast_dtype(device) if rounded and torch.is_autocast_enabled(device) else None
            with torch.autocast("cpu", enabled=False), torch.autocast("cuda", enabled=False):
                out = forward(*[_float32(a) for a in args], **{k: _float32(v) for k, v in kwargs.items()})
            return out if dtype is None else out.to(dtype)
        return run
    for name, module in model.named_modules():
        if name.rsplit(".", 1)[-1] in FLOAT32_MODULES:
            rounded = rounded_output is not None and rounded_output.search(name) is not None
            module.forward = wrapped(module.forward, rounded)


class Trainer:
    """One run: model, optimiser, data and the loop; resumable from `run_dir/last.pt`.

    `datasets`: {"train": ..., and the val split to validate and select on}. `model_change`: resuming a
    last.pt saved under another model config is allowed (a recipe stage that changes no tensor shape, e.g.
    more anchors); otherwise it is refused. `dist`: this process's place in a torchrun job
    (nsdp_train.distributed), None for a single process; only its rank 0 writes files and validates."""

    def __init__(self, cfg, run_dir, datasets, model_factory=build_model, forced_stage=None, log=print,
                 init_from=None, widen=False, device="cpu", model_change=False, dist=None):
        self.dist = dist
        self.main = dist is None or dist.is_main
        if not self.main:
            log = _silent
        self.cfg, self.tcfg = cfg, cfg["train"]
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.datasets = datasets
        self.forced_stage = forced_stage
        self.log = log
        self.n_cloud = cfg["model"]["encoder_kwargs"]["npoints_per_layer"][0]
        torch.manual_seed(self.tcfg["seed"])
        self.device = torch.device(device)
        self.model = model_factory(cfg).to(self.device)
        bfloat16 = autocast_enabled(self.tcfg, self.device)
        if bfloat16:
            keep_float32(self.model)
        if self.tcfg["autocast"] == "auto":
            log(f"train.autocast auto: {'bfloat16' if bfloat16 else 'float32'} on this {self.device.type}")
        elif self.tcfg["autocast"] == "bfloat16" and not native_bfloat16(self.device):
            log("warning: bfloat16 autocast on a device without native bfloat16 matmuls (slower than float32 "
                "here; train.autocast auto picks per device)")
        self.model.train()
        self.prefetch = None
        self.rng = np.random.default_rng(self.tcfg["seed"])
        self.state = {"step": 0, "stage": 1, "elapsed_s": 0.0}
        self.optimizer = make_optimizer(self.model, self.tcfg, self.tcfg["lr"])
        self.ckpt = self.run_dir / "last.pt"
        self.best = self.run_dir / "best.pt"
        self.ema = None
        if dist is not None:
            dist.barrier()  # rank 0 has written what it was writing (a recipe stage's last.pt) before anyone reads
        resume = self.ckpt.exists()
        if resume:
            self._resume(self.ckpt, same_model=not model_change)
        if dist is not None:
            dist.barrier()  # every rank has read last.pt before rank 0 writes anything
        if resume:
            if self.main:
                keep_log_until(self.run_dir / "log.jsonl", self.state["step"])
        elif init_from:
            self._init_from(Path(init_from), widen)
        self.ddp = None
        if dist is not None:  # rank 0's weights on every rank from here on
            from .distributed import wrap
            self.ddp = wrap(self.model, dist)
        if self.tcfg["ema_decay"] and self.ema is None:  # starts at the current weights
            self.ema = parameter_copy(self.model)
        split = self.tcfg["val_split"]
        validates = split in datasets and self.main
        self.val_sets = validation_sets(self.tcfg, self.n_cloud, datasets[split]) if validates else {}
        if self.tcfg.get("val_real") and VAL_REAL in datasets and self.main:
            self.val_sets.update(validation_sets(self.tcfg, self.n_cloud, datasets[VAL_REAL], VAL_REAL,
                                                 self.tcfg["val_real_pairs"]))
        self.val_sets = {name: to_device(b, self.device) for name, b in self.val_sets.items()}
        self.calib = None
        self.stop = False

    def _resume(self, path, same_model=True, widen=False):
        blob = load_checkpoint(path)
        saved = json.loads(blob["config"])
        if same_model and saved["model"] != self.cfg["model"]:
            raise SystemExit(f"{path}: its model config differs from the one given; use another --run-dir")
        if widen:
            import widen as widening
            try:
                blob = widening.widen_checkpoint(blob, self.model)
            except ValueError as e:
                raise SystemExit(f"--widen {path}: {e}")
        try:
            self.model.load_state_dict(blob["model_state_dict"])
        except RuntimeError as e:  # a tensor the other model lacks or shapes it differently
            raise SystemExit(f"{path}: its weights do not fit this model config: {e}")
        if self.tcfg["ema_decay"] and "ema" in blob:
            self.ema = {name: t.to(self.device, copy=True) for name, t in blob["ema"].items()}
        self.state = dict(blob["state"])
        self.optimizer.load_state_dict(regrouped_optimizer_state(blob["optimizer"], self.optimizer, self.model))
        self.rng.bit_generator.state = json.loads(blob["numpy_rng"])
        torch.set_rng_state(blob["torch_rng"])
        self.log(f"resumed {path} at step {self.state['step']} (stage {self.state['stage']}, "
                 f"{self.state['elapsed_s'] / 3600:.2f} h trained)")
        return saved

    def _init_from(self, path, widen=False):
        """A new run that continues another run's checkpoint under a model config with the same weights (for
        example more anchors: npoints_per_layer sets no tensor shape), or with `widen` under one with more
        channels (tools/widen.py: the same function to start with): weights, optimiser, step, elapsed time
        and RNG carry over, and so does the other run's log up to that step, so the history stays whole. The
        other run's best score does not: this run's best.pt is the lowest of its own validations (a carried
        score would keep every validation of the new run from being saved until one beats the other run's)."""
        if not path.is_file():
            raise SystemExit(f"--init-from {path}: no such checkpoint")
        saved = self._resume(path, same_model=False, widen=widen)
        self.state.pop("best", None)
        kept = [r for r in read_log(path.parent / "log.jsonl") if r["step"] <= self.state["step"]]
        if self.main:
            (self.run_dir / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in kept))
        self.write_log({"kind": "init", "step": self.state["step"], "from": str(path), "widened": widen,
                        "from_model": saved["model"], "model": self.cfg["model"]})
        if widen:
            self.state["widened_at"] = self.state["step"]
            self.state["widened_from"] = widths(saved["model"])
        self.save()

    def save(self, precision=None):
        """last.pt in `train.resume_precision` (or `precision`: "float32" for an exact hand-over);
        rank 0 only."""
        if not self.main:
            return
        save_checkpoint(self.ckpt, self.model, self.optimizer, self.state, self.rng, self.cfg, self.ema,
                        precision or self.tcfg["resume_precision"])

    def write_log(self, record):
        if not self.main:
            return
        with open(self.run_dir / "log.jsonl", "a") as f:
            f.write(json.dumps(record) + "\n")

    def next_batch(self):
        if self.dist is not None:
            return self._next_shard()
        if self.tcfg["data_workers"]:
            if self.prefetch is None:
                self.prefetch = Prefetcher(self.datasets["train"], self.tcfg, self.n_cloud,
                                           self.tcfg["data_workers"], self.state["step"])
            return self.prefetch.get()
        return to_tensors(batch_arrays(self.datasets["train"], self.rng, self.tcfg, self.n_cloud))

    def _next_shard(self):
        """This rank's share of the step's global batch (nsdp_train.distributed), made ahead by workers or now."""
        from .distributed import shard_arrays_for_step
        first, count = self.dist.share(self.tcfg["batch_size"])
        if self.tcfg["data_workers"]:
            if self.prefetch is None:
                self.prefetch = Prefetcher(self.datasets["train"], self.tcfg, self.n_cloud,
                                           self.tcfg["data_workers"], self.state["step"], shard=(first, count))
            return self.prefetch.get()
        return to_tensors(shard_arrays_for_step(self.datasets["train"], self.tcfg, self.n_cloud, self.state["step"],
                                                first, count))

    def step(self):
        """One optimiser step; returns the loss terms as floats."""
        stage = stage_for(self.state["step"], self.forced_stage, self.tcfg)
        if stage != self.state["stage"]:
            self.log(f"step {self.state['step']}: entering stage {stage}")
            self.optimizer = make_optimizer(self.model, self.tcfg, self.tcfg["lr"])  # fresh moments per stage
            self.state["stage"] = stage
        set_lr(self.optimizer, learning_rate(self.state["step"], stage, self.tcfg))
        freeze = self.tcfg["freeze_bn_step"] is not None and self.state["step"] >= self.tcfg["freeze_bn_step"]
        if freeze and not self.state.get("bn_frozen"):
            self.log(f"step {self.state['step']}: BatchNorm frozen (running statistics) from here on")
            self.state["bn_frozen"] = True
        set_train_mode(self.model, freeze)
        batch = to_device(self.next_batch(), self.device)
        with autocast(self.tcfg, self.device):
            if self.ddp is not None:
                loss, terms = self.ddp(losses(stage), batch, self.tcfg)
            else:
                loss, terms = losses(stage)(self.model, batch, self.tcfg)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.tcfg["grad_clip"]:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.tcfg["grad_clip"])
        self.optimizer.step()
        if self.ema is not None:
            update_ema(self.ema, self.model, self.tcfg["ema_decay"])
        self.state["step"] += 1
        out = {"loss": loss.item()}
        out.update({k: v.item() for k, v in terms.items()})
        return out if self.dist is None else self.dist.mean(out)

    def validate(self):
        """Metrics on the fixed val batches (BatchNorm calibrated, moving average swapped in); the lowest
        selection score so far is saved as best.pt, what export writes. Rank 0 only (its BatchNorm statistics
        reach the other ranks with the next step's buffers)."""
        if not self.val_sets:
            return
        if self.calib is None:
            self.calib = to_device(calibration_batch(self.tcfg, self.n_cloud, self.datasets["train"]), self.device)
        weights = "raw" if self.ema is None else "ema"
        split = self.tcfg["val_split"]
        with swapped_in(self.model, self.ema):
            calibrate_batchnorm(self.model, self.calib)
            metrics = evaluate(self.model, self.val_sets)
            score = selection_score(metrics, split)
            best = self.state.get("best") or {}
            eligible = selectable(metrics, self.tcfg)
            if math.isfinite(score) and eligible and score < best.get("score", math.inf):
                self.state["best"] = {"step": self.state["step"], "score": score, "split": selection_label(self.tcfg)}
                save_selected(self.best, self.model, self.state, self.cfg, weights, self.state["best"])
        record = {"kind": "val", "step": self.state["step"], "stage": self.state["stage"], "weights": weights,
                  "elapsed_s": round(self.state["elapsed_s"], 1), **metrics, "score": score}
        if self.tcfg["selection_val_max"] is not None:
            record["selectable"] = eligible
        self.write_log(record)
        best_step = (self.state.get("best") or {}).get("step", "none yet")
        self.log("val " + " ".join(f"{k}={v:.5f}" for k, v in metrics.items() if not k.endswith("identity_l2"))
                 + f" score={score:.5f} (best: step {best_step})")

    def run(self, max_minutes=None, max_steps=None):
        """Trains until `max_minutes` of wall time, `max_steps` total steps, or a stop signal; then saves."""
        start = time.time()
        last_ckpt = start
        window = []
        if self.state["step"] == 0:
            self.validate()
        while self.dist is not None or not self.stop:  # a torchrun rank stops when all agree, below
            if self.dist is not None:  # every rank stops at the same step, whichever saw the signal
                timed_out = max_minutes is not None and time.time() - start >= 60.0 * max_minutes
                if self.dist.agree(self.stop or timed_out):
                    self.stop = True
                    break
            if max_steps is not None and self.state["step"] >= max_steps:
                break
            if max_minutes is not None and time.time() - start >= 60.0 * max_minutes:
                break
            t0 = time.time()
            terms = self.step()
            dt = time.time() - t0
            self.state["elapsed_s"] += dt
            if self.device.type != "cpu":
                self.state["gpu_s"] = self.state.get("gpu_s", 0.0) + dt
            window.append((terms, dt))
            step = self.state["step"]
            if step % self.tcfg["log_every"] == 0:
                mean = {k: float(np.mean([t[k] for t, _ in window])) for k in window[0][0]}
                sps = len(window) / sum(d for _, d in window)
                self.write_log({"kind": "train", "step": step, "stage": self.state["stage"],
                                "elapsed_s": round(self.state["elapsed_s"], 1), "steps_per_s": round(sps, 4),
                                "lr": self.optimizer.param_groups[0]["lr"], **mean})
                self.log(f"step {step} stage {self.state['stage']} loss {mean['loss']:.5f} "
                         f"({sps:.3f} steps/s, {self.state['elapsed_s'] / 3600:.2f} h)")
                window = []
            if step % self.tcfg["val_every"] == 0:
                self.validate()
            if time.time() - last_ckpt >= 60.0 * self.tcfg["checkpoint_minutes"]:
                self.save()
                last_ckpt = time.time()
        self.save()
        if self.prefetch is not None:
            self.prefetch.close()
            self.prefetch = None
        self.log(f"saved {self.ckpt} at step {self.state['step']}")
        if self.dist is not None:
            self.check_ranks_agree()

    def check_ranks_agree(self):
        """Every rank's weights (and moving average) hashed and compared; rank 0 logs them. Stops the job when
        they differ: the ranks would no longer be training one model."""
        tensors = dict(self.model.named_parameters())
        if self.ema is not None:
            tensors.update({f"ema.{k}": v for k, v in self.ema.items()})
        digests = self.dist.digests(tensors)
        self.write_log({"kind": "ranks", "step": self.state["step"], "world_size": self.dist.world,
                        "weights_sha256": digests})
        if len(set(digests)) != 1:
            raise SystemExit(f"step {self.state['step']}: the {self.dist.world} ranks hold different weights")
        self.log(f"step {self.state['step']}: the {self.dist.world} ranks hold the same weights")
