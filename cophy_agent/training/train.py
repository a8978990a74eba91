"""Standalone training on a NAVSIM-layout cache with pytorch-lightning (CPU here, GPU / DDP where available)."""

from __future__ import annotations

import dataclasses
import glob
import json
import os
import shutil
from typing import Dict, Optional

import pytorch_lightning as pl
import torch
from torch.utils.data import DataLoader, Dataset

from cophy_agent.config import is_path_field
from cophy_agent.io_utils import describe_changes, load_torch
from cophy_agent.training.lightning_module import AgentLightningModule


def last_checkpoint(out_dir: str) -> Optional[str]:
    path = os.path.join(out_dir, "checkpoints", "last.ckpt")
    return path if os.path.isfile(path) else None


# what a resumed run may change: its length, its batch size, psi (calibrated after training) and paths (a moved
# folder)
RESUMABLE_CHANGES = ("max_epochs", "rl_max_epochs", "batch_size", "selection_threshold")


def check_resume_config(ckpt_path: str, config) -> None:
    """Resuming ``ckpt_path`` with a ``config`` other than the one stored in it (beyond ``RESUMABLE_CHANGES``
    and path fields) would load weights into another model, or train one model under two settings: raise,
    naming the fields."""
    if config is None or not dataclasses.is_dataclass(config):
        return
    run_dir = os.path.dirname(os.path.dirname(ckpt_path))
    fix = f"delete it (or pass --no-resume) to train the run again from the start, or delete {run_dir}"
    # mmap: only the pickle is read, the weights stay on disk (the paper preset's are hundreds of MB)
    checkpoint = load_torch(ckpt_path, fix, mmap=True)
    if not isinstance(checkpoint, dict):
        raise ValueError(f"{ckpt_path} holds a {type(checkpoint).__name__}, not a Lightning checkpoint; {fix}")
    stored = checkpoint.get("cophy_config")
    if not stored:
        return
    stored = json.loads(json.dumps(stored))  # tuples and lists compare alike
    now = json.loads(json.dumps(dataclasses.asdict(config)))
    detail = describe_changes(stored, now, ignore=lambda k: k in RESUMABLE_CHANGES or is_path_field(k))
    if detail:
        raise ValueError(
            f"{ckpt_path} was trained with another config ({detail}); resuming it would mix two models: "
            f"train into another folder, or delete {run_dir} to start over"
        )


def fit(
    agent,
    train_set: Dataset,
    val_set: Optional[Dataset],
    out_dir: str,
    max_epochs: int,
    batch_size: int,
    num_workers: int = 0,
    max_time_s: Optional[float] = None,
    resume: bool = True,
    seed: int = 0,
    accelerator: str = "auto",
    devices="auto",
    progress: bool = True,
    log_every_n_steps: int = 10,
) -> Dict:
    """Train ``agent`` with Lightning; TensorBoard logs and checkpoints under ``out_dir``; resumes from last.ckpt."""
    pl.seed_everything(seed, workers=True)
    module = AgentLightningModule(agent)
    loader_args = {"batch_size": batch_size, "num_workers": num_workers, "persistent_workers": num_workers > 0}
    train_loader = DataLoader(train_set, shuffle=True, drop_last=len(train_set) > batch_size, **loader_args)
    val_loader = DataLoader(val_set, shuffle=False, **loader_args) if val_set is not None and len(val_set) else None
    ckpt_dir = os.path.join(out_dir, "checkpoints")
    if not resume and os.path.isdir(ckpt_dir):
        # starting over replaces the run: Lightning would otherwise save beside the old files as last-v1.ckpt and
        # leave checkpoints/last.ckpt (what every later command reads) holding the old run's weights
        shutil.rmtree(ckpt_dir)
    callbacks = [
        pl.callbacks.ModelCheckpoint(
            dirpath=ckpt_dir,
            filename="epoch{epoch:03d}",
            save_last=True,
            auto_insert_metric_name=False,
            # overwrite last.ckpt in place: a run resumed from a moved folder (the checkpoint's callback state names
            # another folder) would otherwise write last-v1.ckpt beside it, and every later command and resume
            # would read the stale last.ckpt
            enable_version_counter=False,
        )
    ]
    callbacks += agent.get_training_callbacks()
    trainer = pl.Trainer(
        default_root_dir=out_dir,
        max_epochs=max_epochs,
        max_time={"seconds": int(max_time_s)} if max_time_s else None,
        accelerator=accelerator,
        devices=devices,
        logger=pl.loggers.TensorBoardLogger(out_dir, name="tensorboard", version=""),
        callbacks=callbacks,
        enable_progress_bar=progress,
        enable_model_summary=False,
        log_every_n_steps=log_every_n_steps,
        num_sanity_val_steps=0,
        deterministic=False,
    )
    ckpt_path = last_checkpoint(out_dir) if resume else None
    if ckpt_path:
        check_resume_config(ckpt_path, getattr(agent, "config", None))
    trainer.fit(module, train_loader, val_loader, ckpt_path=ckpt_path)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if torch.is_tensor(v) and v.numel() == 1}
    return {
        "last_checkpoint": last_checkpoint(out_dir),
        "checkpoints": sorted(glob.glob(os.path.join(ckpt_dir, "*.ckpt"))),
        "epochs": trainer.current_epoch,
        "global_step": trainer.global_step,
        "resumed_from": ckpt_path,
        "metrics": metrics,
    }
