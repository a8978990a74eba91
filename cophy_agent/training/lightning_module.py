"""``AgentLightningModule``: the same contract as NAVSIM's (so checkpoints carry the ``agent.`` prefix)."""

from __future__ import annotations

import dataclasses

import pytorch_lightning as pl

from cophy_agent.training import resume_state


class AgentLightningModule(pl.LightningModule):
    """Wraps an agent: forward -> compute_loss; optimisers from ``agent.get_optimizers()``.

    Unlike NAVSIM's module it also stores the agent's config and kind in the checkpoint
    (``cophy_config``, ``cophy_agent``) so that ``cophy eval --checkpoint`` can rebuild the agent, and the random
    streams (``cophy_random_state``, ``training.resume_state``) so that a resumed run trains as the uninterrupted
    one: they are put back when fitting starts, after Lightning has restored everything else and before it draws
    the first epoch's batch order.
    """

    def __init__(self, agent):
        super().__init__()
        self.agent = agent
        self._pending_random_state = None  # from the checkpoint being resumed, until on_fit_start

    def _step(self, batch, prefix: str):
        features, targets = batch
        predictions = self.agent.forward(features)
        loss = self.agent.compute_loss(features, targets, predictions)
        self.log(
            f"{prefix}/loss",
            loss,
            on_step=prefix == "train",
            on_epoch=True,
            prog_bar=True,
            batch_size=len(next(iter(features.values()))),
            sync_dist=self.trainer.world_size > 1,  # under DDP: the mean over the processes
        )
        return loss

    def training_step(self, batch, batch_idx):
        return self._step(batch, "train")

    def validation_step(self, batch, batch_idx):
        return self._step(batch, "val")

    def configure_optimizers(self):
        return self.agent.get_optimizers()

    def on_save_checkpoint(self, checkpoint) -> None:
        config = getattr(self.agent, "config", None)
        if config is not None and dataclasses.is_dataclass(config):
            checkpoint["cophy_config"] = dataclasses.asdict(config)
        checkpoint["cophy_agent"] = self.agent.name()
        checkpoint["cophy_random_state"] = resume_state.capture(self.agent)

    def on_load_checkpoint(self, checkpoint) -> None:
        self._pending_random_state = checkpoint.get("cophy_random_state")  # older checkpoints have none

    def on_fit_start(self) -> None:
        if self._pending_random_state is not None:
            resume_state.restore(self.agent, self._pending_random_state)
            self._pending_random_state = None
