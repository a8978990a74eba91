"""``CoPhyAgent``: CoPhy as a NAVSIM agent (v1.1 and main), plus the optimiser, schedule and checkpoint loading."""

from __future__ import annotations

import math
import os
from typing import Dict, List, Optional

import torch

from cophy_agent import navsim_api as nav
from cophy_agent.config import CoPhyConfig
from cophy_agent.data.features import CoPhyFeatureBuilder, status_velocity
from cophy_agent.data.prior_target import CognitivePriorTargetBuilder
from cophy_agent.data.targets import CoPhyTargetBuilder
from cophy_agent.data.vocabulary import load_vocabulary
from cophy_agent.io_utils import load_torch
from cophy_agent.losses import anchor_losses, il_losses, nearest_prototype
from cophy_agent.model.cophy import CoPhyModel


def warmup_cosine(total: float, warmup: float):
    """LR factor: linear warm-up over ``warmup`` units, then cosine annealing to 0 at ``total``."""

    def factor(step: int) -> float:
        if warmup > 0 and step < warmup:
            return min(1.0, (step + 1) / warmup)  # a warm-up shorter than one unit must not start above lr
        progress = min(1.0, (step - warmup) / max(1e-9, total - warmup))
        return 0.5 * (1.0 + math.cos(math.pi * progress))

    return factor


CHECKPOINT_FIX = (
    "train one with `cophy train --out RUN` (RUN/checkpoints/last.ckpt) or NAVSIM's run_training.py agent=cophy; "
    "a damaged one: delete it and train again"
)


# CoPhyModel's optional modules (the prefix of their weights) and the config switch that builds them, with the
# switch's value that leaves them out: a checkpoint that differs from the agent by whole optional modules only was
# trained with another value of these switches
OPTIONAL_MODULES: Dict[str, tuple] = {
    "model.pre_score.": ("wm_candidates", 0),
    "model.agent_detector.": ("agent_forecast", False),
    "model.collision_probe.": ("collision_probe", False),
}


def switch_hint(missing: List[str], unexpected: List[str]) -> str:
    """The fix for a checkpoint whose keys differ from the agent's (``missing`` from it, ``unexpected`` in it) by
    whole optional modules only (``OPTIONAL_MODULES``): the switches to set, else ""."""

    def modules(keys: List[str]) -> Optional[set]:
        found = {next((p for p in OPTIONAL_MODULES if k.startswith(p)), None) for k in keys}
        return None if None in found else found

    absent, extra = modules(missing), modules(unexpected)
    if absent is None or extra is None:
        return ""
    fixes = [f"{OPTIONAL_MODULES[p][0]}: {str(OPTIONAL_MODULES[p][1]).lower()}" for p in sorted(absent)]
    fixes += [
        f"{OPTIONAL_MODULES[p][0]} as in its training (not {str(OPTIONAL_MODULES[p][1]).lower()})"
        for p in sorted(extra)
    ]
    told = [f"it was trained without {p[len('model.') : -1]}" for p in sorted(absent)]
    told += [f"it was trained with {p[len('model.') : -1]}" for p in sorted(extra)]
    return f" {'; '.join(told).capitalize()}: set {', '.join(fixes)} (the run's config.json holds its values)."


def load_agent_state(agent: torch.nn.Module, checkpoint_path: str) -> None:
    """Load a Lightning checkpoint (keys prefixed ``agent.``) or a plain state dict into ``agent``; strict.  A
    missing, truncated or foreign file raises an error naming it and the fix."""
    if not os.path.isfile(checkpoint_path):
        raise FileNotFoundError(f"checkpoint_path {checkpoint_path!r} does not exist; {CHECKPOINT_FIX}")
    ckpt = load_torch(checkpoint_path, CHECKPOINT_FIX)
    state = ckpt.get("state_dict", ckpt) if isinstance(ckpt, dict) else ckpt
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError(
            f"checkpoint {checkpoint_path} holds no state dict of tensors (a {type(state).__name__}); {CHECKPOINT_FIX}"
        )
    state = {(k[len("agent.") :] if k.startswith("agent.") else k): v for k, v in state.items()}
    own = agent.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    wrong = sorted(k for k in set(own) & set(state) if own[k].shape != state[k].shape)
    if missing or unexpected or wrong:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing (e.g. {missing[:3]})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected (e.g. {unexpected[:3]})")
        if wrong:
            parts.append(
                f"{len(wrong)} with other shapes (e.g. {wrong[0]}: {tuple(state[wrong[0]].shape)} in the "
                f"checkpoint vs {tuple(own[wrong[0]].shape)} here)"
            )
        hint = "" if wrong else switch_hint(missing, unexpected)
        hint = hint or " Is the agent config the one it was trained with?"
        raise ValueError(
            f"checkpoint {checkpoint_path} does not match {type(agent).__name__}: " + "; ".join(parts) + "." + hint
        )
    agent.load_state_dict(state, strict=True)


class TrainableAgentMixin:
    """Optimiser + schedule and loss-term bookkeeping shared by CoPhy and the trained baselines."""

    _config: CoPhyConfig
    last_loss_terms: Dict[str, float]

    def get_optimizers(self):
        cfg = self._config
        params = [p for p in self.parameters() if p.requires_grad]
        if cfg.stage == "rl":  # GRPO: the refiner only, constant warm-up-free cosine over rl_max_epochs
            optimizer = torch.optim.AdamW(params, lr=cfg.rl_lr, weight_decay=0.0)
            scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, warmup_cosine(cfg.rl_max_epochs, 0.0))
            return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "epoch"}}
        optimizer = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
        if cfg.schedule_total_steps > 0:
            steps_per_epoch = cfg.schedule_total_steps / max(1, cfg.max_epochs)
            factor = warmup_cosine(cfg.schedule_total_steps, cfg.warmup_epochs * steps_per_epoch)
            interval = "step"
        else:
            factor, interval = warmup_cosine(cfg.max_epochs, cfg.warmup_epochs), "epoch"
        scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": interval}}

    def get_training_callbacks(self) -> list:
        from cophy_agent.training.callbacks import DistinctRankSeeds, LossTermsLogger

        return [LossTermsLogger(), DistinctRankSeeds()]


class CoPhyAgent(TrainableAgentMixin, nav.AbstractAgent):
    """CoPhy for NAVSIM.

    ``forward`` in training mode runs the encoder only; ``compute_loss`` then plans with the teacher prior
    C from the targets (``cognitive_prior``) and returns L_IL.  In eval mode ``forward`` is the VLM-free
    inference: C = BE(B0), or the encoded user command; it returns ``trajectory`` (B, 8, 3) and the
    candidates, scores and imagined maps.
    """

    def __init__(
        self,
        config: Optional[CoPhyConfig] = None,
        checkpoint_path: Optional[str] = None,
        trajectory_sampling=None,
        prior_store: str = "",
        requires_scene: bool = False,
    ):
        cfg = config or CoPhyConfig()
        sampling = trajectory_sampling or nav.TrajectorySampling(
            num_poses=cfg.num_poses, interval_length=cfg.interval_length
        )
        if sampling.num_poses != cfg.num_poses:
            raise ValueError(
                f"trajectory_sampling has {sampling.num_poses} poses but config.num_poses is {cfg.num_poses}"
            )
        nav.init_abstract_agent(self, sampling, requires_scene=requires_scene)
        self._config = cfg
        self._checkpoint_path = checkpoint_path
        self._prior_store = prior_store
        if cfg.vocab_path:
            prototypes = torch.from_numpy(load_vocabulary(cfg.vocab_path, cfg.num_prototypes, cfg.num_poses))
        elif checkpoint_path or (cfg.stage == "rl" and cfg.rl_init_checkpoint):
            prototypes = torch.zeros(cfg.num_prototypes, cfg.num_poses, 3)  # filled from the checkpoint
        else:
            raise ValueError(
                "CoPhyAgent needs the trajectory vocabulary: set config.vocab_path (build it with "
                "`cophy vocab`) or give a checkpoint_path that contains it"
            )
        self.model = CoPhyModel(cfg, prototypes)
        self.last_loss_terms = {}
        self._command_cache: Dict[str, torch.Tensor] = {}
        self._grpo = None
        if cfg.stage == "rl":
            if cfg.rl_init_checkpoint:  # NAVSIM's run_training does not call initialize(): load here
                load_agent_state(self, cfg.rl_init_checkpoint)
                # the IL stage never trains the policy's std: its checkpoint holds the IL config's rl_init_std,
                # which would silently replace this stage's
                self.model.refiner.policy.reset_std(cfg)
            elif not checkpoint_path:
                raise ValueError(
                    "stage='rl' starts from an IL checkpoint: set config.rl_init_checkpoint (a checkpoint of "
                    "`cophy train` or NAVSIM's run_training.py with agent=cophy)"
                )
        self._set_trainable()
        self.train()  # puts the frozen modules of the RL stage in eval mode (Lightning 2.x never calls train())

    # ------------------------------------------------------------------ stages
    def _set_trainable(self) -> None:
        """IL: everything but the RL policy's std trains; RL: only ``model.refiner.*`` (its std if learned) but
        its kinematic prior: T_kin and the gate are an ego-status regression shared by every candidate, and
        the policy gradient moved them (and so every plan) by metres in two epochs of the demo."""
        cfg = self._config
        for name, param in self.named_parameters():
            is_std = name.startswith("model.refiner.policy.")
            if cfg.stage == "il":
                param.requires_grad_(not is_std)  # the Gaussian policy only exists for the RL stage
            else:
                is_prior = name.startswith(("model.refiner.kinematic.", "model.refiner.kinematic_gate"))
                policy = name.startswith("model.refiner.") and not is_prior
                param.requires_grad_(policy and (cfg.rl_learn_std or not is_std))

    def frozen_modules(self) -> List[torch.nn.Module]:
        """Modules kept in eval mode during training (RL: everything but the refiner)."""
        if self._config.stage != "rl":
            return []
        m = self.model
        frozen = [m.encoder, m.tokenizer, m.traj_encoder, m.world_model, m.decoder, m.physical_head, m.cognitive_scorer]
        optional = [m.agent_detector, m.collision_probe]
        return frozen + [module for module in optional if module is not None]

    def train(self, mode: bool = True):
        super().train(mode)
        for module in self.frozen_modules():
            module.eval()
        return self

    def _check_frozen(self) -> None:
        bad = [m.__class__.__name__ for m in self.frozen_modules() if any(x.training for x in m.modules())]
        grads = [n for n, p in self.named_parameters() if p.requires_grad and not n.startswith("model.refiner.")]
        assert not bad and not grads, f"RL stage: frozen modules in train mode {bad} / trainable {grads[:3]}"

    def grpo_trainer(self):
        """The RL stage's ``GRPOTrainer``, made on first use (its samples come from the global torch stream)."""
        if self._grpo is None:
            from cophy_agent.rl.grpo import GRPOTrainer

            self._grpo = GRPOTrainer(self._config)
        return self._grpo

    def resume_state(self) -> Dict:
        """What a resumed run needs beyond the process's random streams (``training.resume_state``): the collision
        probe's generator and GRPO's buffer of the last batches' groups (``rl_epochs_per_batch``)."""
        state: Dict = {}
        if self.model.collision_probe is not None:
            state["collision_probe_generator"] = self.model.collision_probe.generator.get_state()
        if self._grpo is not None:
            state["grpo_buffer"] = list(self._grpo.buffer)
        return state

    def load_resume_state(self, state: Dict) -> None:
        """Put back a ``resume_state()``."""
        if "collision_probe_generator" in state:
            if self.model.collision_probe is None:
                raise ValueError(
                    "the checkpoint was trained with collision_probe: true and this agent has none; resume it with "
                    "the config that wrote it"
                )
            self.model.collision_probe.generator.set_state(state["collision_probe_generator"])
        if "grpo_buffer" in state:
            from pytorch_lightning.utilities import move_data_to_device

            buffer = self.grpo_trainer().buffer
            buffer.clear()
            device = self.model.prototypes.device  # where the model trains now (the checkpoint may come from elsewhere)
            buffer.extend(move_data_to_device(group, device) for group in state["grpo_buffer"])

    @property
    def config(self) -> CoPhyConfig:
        return self._config

    def name(self) -> str:
        return "cophy"

    def initialize(self) -> None:
        if self._checkpoint_path:
            load_agent_state(self, self._checkpoint_path)
        elif not (self._config.vocab_path or (self._config.stage == "rl" and self._config.rl_init_checkpoint)):
            raise ValueError("initialize() without checkpoint_path leaves the model untrained")

    def get_sensor_config(self):
        return CoPhyFeatureBuilder(self._config).sensor_config()

    def get_feature_builders(self) -> List:
        return [CoPhyFeatureBuilder(self._config)]

    def get_target_builders(self) -> List:
        builders = [CoPhyTargetBuilder(self._config)]
        if self._prior_store:
            builders.append(CognitivePriorTargetBuilder(self._prior_store))
        return builders

    # ------------------------------------------------------------------ cognition input
    def encode_command(self, command: str) -> torch.Tensor:
        """C = text_encoder(command) (1, cognitive_dim), cached per command."""
        if command not in self._command_cache:
            from cophy_agent.cognition.text_encoder import encoder_for_config

            vec = encoder_for_config(self._config).encode([command])
            self._command_cache[command] = torch.from_numpy(vec)
        return self._command_cache[command]

    def command_vectors(self) -> Dict[str, torch.Tensor]:
        """The intent commands' vectors (command -> (cognitive_dim,)) for L_cmd (``w_cmd``)."""
        from cophy_agent.cognition.intent import INTENT_COMMANDS

        return {command: self.encode_command(command)[0].float() for command in INTENT_COMMANDS}

    # ------------------------------------------------------------------ NAVSIM interface
    def forward(self, features: Dict[str, torch.Tensor], command: Optional[str] = None) -> Dict[str, torch.Tensor]:
        if self.training:
            if self._config.stage == "rl":  # the encoder is frozen: no graph
                with torch.no_grad():
                    return self.model.encode(features)
            return self.model.encode(features)
        command = command if command is not None else self._config.command
        c = self.encode_command(command) if command else None
        return self.model(features, c=c, command_check=self.command_check(command) if command else None)

    def command_check(self, command: str):
        """The compliance check of ``command`` for ``command_relative`` (``cognition.intent``): candidates
        (B, k, T, 3) and a reference (B, 1, T, 3) -> bool (B, k); None for a command without one (free text)."""
        from cophy_agent.cognition.intent import INTENT_COMMANDS, compliance

        if command not in INTENT_COMMANDS:
            return None
        cfg = self._config
        return lambda candidates, reference: compliance(command, candidates, reference, cfg)

    def compute_trajectory(self, agent_input, scene=None, command: Optional[str] = None):
        """Plan for one ``AgentInput``; ``command`` (e.g. "slow down") overrides the config's command."""
        self.eval()
        features: Dict[str, torch.Tensor] = {}
        for builder in self.get_feature_builders():
            features.update(builder.compute_features(agent_input))
        device = next(self.parameters()).device
        features = {k: v.unsqueeze(0).to(device) for k, v in features.items()}
        with torch.no_grad():
            poses = self.forward(features, command=command)["trajectory"].squeeze(0).cpu().numpy()
        return nav.Trajectory(poses, self._trajectory_sampling)

    def compute_loss(self, features, targets, predictions) -> torch.Tensor:
        if "cognitive_prior" not in targets:
            raise KeyError(
                "CoPhy training needs the target 'cognitive_prior' (the teacher's C): give the agent a "
                "prior_store (see `cophy priors`), as `cophy train` does for the synthetic world"
            )
        # fp32 whatever autocast made of the network's outputs: C is the teacher's vector, not an activation
        prior = targets["cognitive_prior"].to(predictions["bev_tokens"].device).float()
        cond = self.planner_condition(prior, predictions["cognitive_vector"])
        # with a shortlist (wm_candidates), IL's holds L_traj's candidate, the expert-nearest prototype, and
        # wm_explore random ones; the RL stage's is inference's (the pre-score's best): GRPO samples around the
        # candidate inference would select, and reads no other candidate's rollout
        keep = None
        if self.model.pre_score is not None and self._config.stage == "il":
            keep = nearest_prototype(self.model.prototypes, targets["trajectory"])[:, None]  # (B, 1)
            if self._config.wm_explore:  # and random ones, that the pre-score need not rank high
                n = self.model.prototypes.shape[0]
                explore = torch.randint(0, n, (keep.shape[0], self._config.wm_explore), device=keep.device)
                keep = torch.cat([keep, explore], dim=1)  # (B, 1 + wm_explore)
        plan = self.model.plan(predictions, cond, keep=keep)
        if self._config.stage == "il":
            commands = self.command_vectors() if self._config.w_cmd > 0 else None
            losses = il_losses(self._config, self.model, predictions, plan, targets, prior, commands)
        else:  # RL stage: only the refiner trains, and only L_IL's refiner terms reach it
            losses = anchor_losses(self._config, self.model, plan, targets)
        self.last_loss_terms = {k: float(v.detach()) for k, v in losses.items() if k != "loss"}
        if self._config.stage == "il":
            return losses["loss"]
        # RL stage: GRPO on the refiner, L_IL as the anchor to expert data
        if self.training:
            self._check_frozen()
        encoded = {**predictions, "velocity": status_velocity(features["status_feature"]).to(prior)}  # fp32
        loss, terms = self.grpo_trainer().loss(
            self.model, encoded, plan, losses["loss"], cond, prior, training=self.training, targets=targets
        )
        self.last_loss_terms.update(terms)
        return loss

    def planner_condition(self, prior: torch.Tensor, distilled: torch.Tensor) -> torch.Tensor:
        """The C that the refiner, world model and scorer see in training (``cognition_input``): the teacher's
        prior (teacher forcing) or BE(B0); validation sees what inference sees unless it is ``prior``."""
        return prior if self._config.cognition_input == "prior" else distilled

    def get_training_callbacks(self) -> list:
        from cophy_agent.training.callbacks import BEVPictureCallback

        return super().get_training_callbacks() + [BEVPictureCallback()]
