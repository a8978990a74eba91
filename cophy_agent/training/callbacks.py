"""Lightning callbacks: per-term loss logging, per-process random streams under DDP, and BEV pictures of
predictions and imagined futures."""

from __future__ import annotations

import os

import cv2
import pytorch_lightning as pl
import torch


class LossTermsLogger(pl.Callback):
    """Logs ``agent.last_loss_terms`` (each IL term) after every training and validation batch; under DDP the
    values are averaged over the processes (every process logs the same names, so the reductions match)."""

    def _log(self, trainer, pl_module, prefix: str, batch_size: int) -> None:
        terms = getattr(pl_module.agent, "last_loss_terms", {}) or {}
        sync = trainer.world_size > 1
        for name, value in terms.items():
            pl_module.log(
                f"{prefix}/{name}",
                value,
                on_step=prefix == "train",
                on_epoch=True,
                batch_size=batch_size,
                sync_dist=sync,
            )

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self._log(trainer, pl_module, "train", len(batch[1]["trajectory"]))

    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        self._log(trainer, pl_module, "val", len(batch[1]["trajectory"]))


def rank_seed(base: int, rank: int) -> int:
    """The torch seed of process ``rank``: ``base`` for rank 0, distinct for the others."""
    return (base + 1_000_003 * rank) % (2**63)


class DistinctRankSeeds(pl.Callback):
    """Under DDP, gives every process its own torch random stream when training starts.

    NAVSIM's run_training.py seeds every process with the same ``seed`` (pl.seed_everything), so without this
    all processes would draw the same noise: the same GRPO samples around their (different) selected
    candidates, the same world-model candidate j and the same prior / distilled mix in L_IL, the same dropout
    masks.  DDP broadcasts rank 0's parameters at the start, so the model itself is the same everywhere.
    Rank 0 (and a single process) keeps its stream; rank r > 0 is reseeded with ``rank_seed(seed, r)``."""

    def on_train_start(self, trainer, pl_module):
        if trainer.world_size > 1 and trainer.global_rank > 0:
            torch.manual_seed(rank_seed(torch.initial_seed(), trainer.global_rank))


class BEVPictureCallback(pl.Callback):
    """After each validation epoch, draws the first validation sample: candidates, selected and expert
    trajectories on the current map, and the selected candidate's imagined maps next to the ground truth.
    Written to TensorBoard when that logger is active, else as PNG under the trainer's log folder."""

    def __init__(self, every_n_epochs: int = 1):
        self.every_n_epochs = every_n_epochs
        self._batch = None

    def on_validation_batch_start(self, trainer, pl_module, batch, batch_idx, dataloader_idx=0):
        if batch_idx == 0:
            self._batch = batch

    def on_validation_epoch_end(self, trainer, pl_module):
        if not trainer.is_global_zero:  # one picture per epoch under DDP, from rank 0's first batch
            self._batch = None
            return
        if self._batch is None or trainer.sanity_checking or trainer.current_epoch % self.every_n_epochs:
            return
        from cophy_agent import viz

        features, targets = self._batch
        agent = pl_module.agent
        with torch.no_grad():
            out = agent.forward({k: v[:1] for k, v in features.items()})
        fig = viz.prediction_figure(
            out, {k: (v[:1] if torch.is_tensor(v) else v[:1]) for k, v in targets.items()}, agent.config
        )
        image = viz.figure_to_array(fig)
        logger = trainer.logger
        if logger is not None and hasattr(logger.experiment, "add_image"):
            logger.experiment.add_image("val/bev_prediction", image, trainer.global_step, dataformats="HWC")
        else:
            folder = os.path.join(trainer.log_dir or trainer.default_root_dir, "pictures")
            os.makedirs(folder, exist_ok=True)
            cv2.imwrite(os.path.join(folder, f"epoch{trainer.current_epoch:03d}.png"), image[..., ::-1])
        self._batch = None
