"""A recipe: the stages of one run, each a config made of the previous stage's and the changes it names.

    name: default
    stages:
      - name: stage-1, 64 anchors
        until: 1853                      # the first step of the next stage
        model: {encoder_kwargs: ..., decoder_kwargs: ...}
        train: {...}                     # over DEFAULT_TRAIN
      - name: 96 anchors
        until: 11387
        model_overrides: {encoder_kwargs: {npoints_per_layer: [1024, 192, 96]}}
        train: {lr_restart: [[11000, 1.0e-4]]}   # over the previous stage's train keys
      - name: ...                        # the last stage may omit `until`: it trains until stopped

One command runs it and resumes it (`tools/train.py --recipe R --run-dir D`): the step in D/last.pt says which
stage comes next, and a stage boundary hands the run over exactly (float32 state) to the next stage's config.
"""

import copy
from pathlib import Path

import yaml

from .config import complete_config, deep_merge

STAGE_KEYS = {"name", "until", "model", "train", "model_overrides", "note"}


def load_recipe(path):
    """The stages of the recipe at `path`: [{name, start, until, cfg, changes}], cfg a complete config."""
    raw = yaml.safe_load(Path(path).read_text())
    stages, model, train, start = [], None, {}, 0
    for k, stage in enumerate(raw["stages"]):
        extra = set(stage) - STAGE_KEYS
        if extra:
            raise ValueError(f"{path}: stage {k}: unknown keys {sorted(extra)}")
        if k == 0:
            if "model" not in stage or "model_overrides" in stage:
                raise ValueError(f"{path}: the first stage sets the whole `model`, later ones `model_overrides`")
            model = copy.deepcopy(stage["model"])
        elif "model" in stage:
            raise ValueError(f"{path}: stage {k} ({stage.get('name')}): use model_overrides, not model")
        else:
            model = deep_merge(model, stage.get("model_overrides"))
        train = {**train, **(stage.get("train") or {})}
        until = stage.get("until")
        if until is not None and until <= start:
            raise ValueError(f"{path}: stage {k} ({stage.get('name')}) ends at {until}, not after {start}")
        if until is None and k != len(raw["stages"]) - 1:
            raise ValueError(f"{path}: only the last stage may leave out `until`")
        cfg = complete_config({"name": raw.get("name", Path(path).stem), "model": model, "train": train})
        changes = {key: stage[key] for key in ("model", "model_overrides", "train") if key in stage}
        stages.append({"name": stage.get("name", f"stage {k}"), "start": start, "until": until, "cfg": cfg,
                       "changes": changes})
        start = until
    return stages


def stage_index(stages, step):
    """The index of the stage that trains `step`; None once the last stage's `until` is reached."""
    for k, stage in enumerate(stages):
        if stage["until"] is None or step < stage["until"]:
            return k
    return None


class RecipeRun:
    """Runs a recipe's stages in one run folder, resuming from its last.pt; `stop()` (a signal handler) ends
    the current stage at the next step, saving."""

    def __init__(self, stages, run_dir, log=print, device="cpu", open_datasets=None, dist=None):
        self.stages, self.run_dir, self.log, self.device = stages, Path(run_dir), log, device
        self.dist = dist  # a torchrun job's rank (nsdp_train.distributed): every rank runs the same stages
        self.trainer = None
        self.stopped = False
        if open_datasets is None:
            from .data import open_dataset, training_splits

            def open_datasets(tcfg):
                return {s: open_dataset(s, tcfg, log=log) for s in training_splits(tcfg)}
        self.open_datasets = open_datasets

    def stop(self):
        self.stopped = True
        if self.trainer is not None:
            self.trainer.stop = True

    def _agree(self, flag):
        """`flag`, the same on every rank of a torchrun job (True if any rank's is)."""
        return flag if self.dist is None else self.dist.agree(flag)

    def current_step(self):
        from .checkpoint import load_checkpoint
        ckpt = self.run_dir / "last.pt"
        return load_checkpoint(ckpt)["state"]["step"] if ckpt.exists() else 0

    def run(self, max_minutes=None, max_steps=None):
        """Trains stage after stage until the recipe ends, `max_steps` total steps, `max_minutes` of wall
        time, or stop(); returns the step reached."""
        import time

        from .loop import Trainer
        start = time.time()
        step = self.current_step()
        while self.dist is not None or not self.stopped:  # torchrun ranks stop when all agree
            if self._agree(self.stopped):
                break
            k = stage_index(self.stages, step)
            if k is None or (max_steps is not None and step >= max_steps):
                break
            stage = self.stages[k]
            left = None if max_minutes is None else max_minutes - (time.time() - start) / 60.0
            if self._agree(left is not None and left <= 0):
                break
            until = stage["until"] if max_steps is None else min(x for x in (stage["until"], max_steps) if x is not None)
            cfg = stage["cfg"]
            self.trainer = Trainer(cfg, self.run_dir, self.open_datasets(cfg["train"]), log=self.log,
                                   device=self.device, model_change=True, dist=self.dist)
            if self.trainer.state.get("recipe_stage") != stage["name"]:
                self.trainer.state["recipe_stage"] = stage["name"]
                self.trainer.write_log({"kind": "stage", "step": step, "name": stage["name"],
                                        "changes": stage["changes"]})
                self.trainer.save(precision="float32")  # so a resume does not write the record twice
                self.log(f"step {step}: recipe stage {stage['name']}")
            if self.trainer.main:
                (self.run_dir / "config.json").write_text(__import__("json").dumps(cfg, indent=1))
            self.trainer.stop = self.stopped
            self.trainer.run(max_minutes=left, max_steps=until)
            step = self.trainer.state["step"]
            if stage["until"] is not None and step >= stage["until"]:
                self.trainer.save(precision="float32")  # the next stage continues this state exactly
            if self._agree(self.trainer.stop or (left is not None and time.time() - start >= 60.0 * max_minutes)):
                break
        return step
