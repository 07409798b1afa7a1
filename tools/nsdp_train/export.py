"""What leaves a run: the nsdp model file (chosen on validation), its `nsdp.trained_on`, the Markdown summary of
a run, and the step benchmark."""

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import yaml

from .batchnorm import calibrate_batchnorm, calibration_batch
from .checkpoint import checkpoint_config, load_checkpoint, load_weights
from .data import open_dataset
from .loop import Trainer, read_log
from .model import build_model, count_parameters

TOOLS = Path(__file__).resolve().parents[1]


def articulation_share(t):
    share = t["articulate"]
    return "one family of the train split's" if share is True else f"{share:g} of the training sequences"


def trained_on(cfg, state, weights="raw", selection=None):
    t = cfg["train"]
    dt4d = t.get("data") == "dt4d"
    data = ("DeformingThings4D animals, the release's train_seen sequences less {dt4d_val_sequences} held out for "
            "val (frames every {dt4d_interval}, {dt4d_pairs} pairs; tools/nsdp_train/dt4d.py)" if dt4d
            else "synthquad train split (tools/synthquad, data seed {data_seed})").format(**t)
    if not dt4d and t.get("real_share"):
        data += (f" and, for {t['real_share']:g} of the training pairs, the train species of the rigged real "
                 "animals (Quaternius, CC0; tools/realanimals, randomised density, proportions and up axis; the val-real "
                 "species held out)")
    return (f"{data}; recipe tools/train.py, "
            f"config {cfg['name']}: stage 1 (separate backward/forward) {min(state['step'], t['stage1_steps'])} "
            f"steps, stage 2 (end to end) {max(0, state['step'] - t['stage1_steps'])} steps, batch "
            f"{t['batch_size']}, {t['n_surface']}+{t['n_space']} queries/pair"
            + (f" + {t['n_handle_queries']} handle vertices (weight {t['w_handle']:g})" if t["n_handle_queries"] else "")
            + f", handles {t['release_handle_prob']:g} release set else random regions+patches"
            + (f", plus random articulation ({articulation_share(t)})" if t["articulate"] else "")
            + "".join(f", {name} at {factor:g}x the lr" for name, factor in (t["lr_mult"] or {}).items())
            + (f"; widened at step {state['widened_at']} from {state['widened_from']} (tools/widen.py)"
               if state.get("widened_at") is not None else "")
            + f"; {state['elapsed_s'] / 3600:.2f} h of training steps"
            + (f" ({state['gpu_s'] / 3600:.2f} h of them on a GPU, the rest on 2 CPU cores); " if state.get("gpu_s")
               else " on 2 CPU cores; ")
            + f"BatchNorm statistics recalibrated on {t['calib_pairs']} training pairs"
            + (f" ({t['calib_real_share']:g} of them real animals)" if t.get("calib_real_share") is not None else "")
            + (f"; weights: moving average (decay {t['ema_decay']:g})" if weights == "ema" else "")
            + (f"; {chosen(selection, dt4d)}" if selection else ""))


def chosen(selection, dt4d):
    """How best.pt was chosen, in words."""
    source = "DeformingThings4D" if dt4d else "synthquad"
    splits, real = selection["split"].split("+")[0], "+val-real" in selection["split"]
    where = (f"chosen on {splits}+val-real ({source}'s {splits} split and the held-out real animals)" if real
             else f"chosen on {source} {splits}")
    return (f"{where}: the lowest sum of the release- and free-handle l2{' over both' if real else ''} of the "
            f"validations so far, {selection['score']:.5f}")


def export_source(run_dir, which="best"):
    """The checkpoint export reads: RUN/best.pt (chosen on val) unless `which` is "last" or there is none."""
    run_dir = Path(run_dir)
    if which == "best" and (run_dir / "best.pt").exists():
        return run_dir / "best.pt"
    if which not in ("best", "last"):
        raise SystemExit(f"--export-from: best or last, not {which!r}")
    return run_dir / "last.pt"


def export(run_dir, out_path, train_dataset=None, model_factory=build_model, which="best"):
    """Converts RUN_DIR's selected checkpoint (export_source), BatchNorm statistics recalibrated, into an
    nsdp model file with tools/export_weights.py."""
    source = export_source(run_dir, which)
    blob = load_checkpoint(source)
    cfg = checkpoint_config(blob)
    model = model_factory(cfg)
    weights = load_weights(model, blob)
    if train_dataset is None:
        train_dataset = open_dataset("train", cfg["train"])
    n_cloud = cfg["model"]["encoder_kwargs"]["npoints_per_layer"][0]
    calibrate_batchnorm(model, calibration_batch(cfg["train"], n_cloud, train_dataset))
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = Path(tmp) / "model.pt"
        torch.save({"model_state_dict": model.state_dict()}, ckpt)
        config = Path(tmp) / "config.yaml"
        config.write_text(yaml.safe_dump({"model": cfg["model"]}))
        cmd = [sys.executable, str(TOOLS / "export_weights.py"), str(ckpt), "--config", str(config),
               "-o", str(out_path), "--trained-on", trained_on(cfg, blob["state"], weights, blob.get("selection"))]
        subprocess.run(cmd, check=True)
    print(f"exported step {blob['state']['step']} of {run_dir} ({source.name}) to {out_path}")


def summary(run_dir, every=1000):
    """Markdown: training state, the mean train loss near every `every` steps, and each validation's l2."""
    blob = load_checkpoint(Path(run_dir) / "last.pt")
    records = [r for r in read_log(Path(run_dir) / "log.jsonl") if r["step"] <= blob["state"]["step"]]
    state = blob["state"]
    lines = [f"checkpoint `{Path(run_dir) / 'last.pt'}`: step {state['step']}, stage {state['stage']}, "
             f"{state['elapsed_s'] / 3600:.2f} h of training steps", ""]
    if state.get("best"):
        lines += [f"selected (best.pt, on {state['best']['split']}): step {state['best']['step']}, "
                  f"score {state['best']['score']:.5f}", ""]
    vals = {r["step"]: r for r in records if r["kind"] == "val"}
    known = ["val_l2", "val_free_l2", "val_canonical_l2", "val_handle_l2", "val_free_handle_l2",
             "s1_l2", "s2_l2", "s2_free_l2", "s1_canonical_l2", "s2_canonical_l2", "s1_handle_l2", "s2_handle_l2"]
    val_keys = [k for k in known if any(k in v for v in vals.values())]
    lines += ["| step | stage | train loss (mean of last 100 steps) | " + " | ".join(val_keys) + " |",
              "| --- " * (3 + len(val_keys)) + "|"]
    trains = [r for r in records if r["kind"] == "train"]
    marks = sorted({s for s in vals if s % every == 0} | {max(vals)} if vals else set())
    for step in marks:
        near = [r["loss"] for r in trains if step - 100 < r["step"] <= step]
        loss = f"{np.mean(near):.5f}" if near else "-"
        lines.append(f"| {step} | {vals[step]['stage']} | {loss} | "
                     + " | ".join(f"{vals[step][k]:.5f}" if k in vals[step] else "-" for k in val_keys) + " |")
    if vals:
        v = vals[max(vals)]
        end_to_end = [k for k in val_keys if k in ("val_l2", "val_free_l2", "s1_l2", "s2_l2", "s2_free_l2")]
        identity = [f"{k} {v[k[:-3] + '_identity_l2']:.5f}" for k in end_to_end if k[:-3] + "_identity_l2" in v]
        if identity:
            lines += ["", "no deformation (output = source) on the same pairs: " + ", ".join(identity)]
    return "\n".join(lines)


def bench(cfg, datasets, steps, stage):
    """Times `steps` optimiser steps (after one warm-up step) of the given stage; prints one JSON line."""
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, tmp, {"train": datasets["train"]}, forced_stage=stage, log=lambda *_: None)
        t0 = time.time()
        trainer.next_batch()
        data_s = time.time() - t0
        trainer.step()
        t0 = time.time()
        for _ in range(steps):
            trainer.step()
        dt = (time.time() - t0) / steps
    n_params, n_bytes = count_parameters(trainer.model)
    result = {"config": cfg["name"], "stage": stage, "s_per_step": round(dt, 3), "steps_per_s": round(1 / dt, 4),
              "data_s_per_batch": round(data_s, 3), "parameters": n_params, "model_mb": round(n_bytes / 1e6, 2),
              "batch_size": cfg["train"]["batch_size"], "threads": torch.get_num_threads()}
    print(json.dumps(result), flush=True)
    return result
