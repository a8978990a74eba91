"""The CoPhy model: encoder -> BE -> refiner -> world model -> decoder / physical and cognitive scores -> selection."""

from __future__ import annotations

from typing import Dict, Optional

import torch
import torch.nn.functional as F
from torch import nn

from cophy_agent.config import CoPhyConfig
from cophy_agent.model.cognition import BEVTokenizer, CognitiveScorer
from cophy_agent.model.decoder import SpatialDecoder
from cophy_agent.model.encoder import BEVEncoder
from cophy_agent.model.scoring import PhysicalScoreHead
from cophy_agent.model.selection import command_select, hierarchical_select
from cophy_agent.model.trajectory import Refiner, TrajectoryEncoder
from cophy_agent.model.world_model import WorldModel


class CoPhyModel(nn.Module):
    """All CoPhy modules but the VLM.  ``prototypes`` (N, T, 3) is a frozen buffer (not a parameter)."""

    def __init__(self, cfg: CoPhyConfig, prototypes: torch.Tensor):
        super().__init__()
        expected = (cfg.num_prototypes, cfg.num_poses, 3)
        if tuple(prototypes.shape) != expected:
            raise ValueError(
                f"prototypes must have shape {expected} (num_prototypes, num_poses, 3), got {tuple(prototypes.shape)}"
            )
        self.cfg = cfg
        self.encoder = BEVEncoder(cfg)
        self.tokenizer = BEVTokenizer(cfg)
        self.traj_encoder = TrajectoryEncoder(cfg)
        self.refiner = Refiner(cfg)
        self.world_model = WorldModel(cfg)
        self.decoder = SpatialDecoder(cfg)
        self.physical_head = PhysicalScoreHead(cfg)
        self.cognitive_scorer = CognitiveScorer(cfg)
        self.register_buffer("prototypes", prototypes.detach().float().clone())

    def encode(self, features: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        """B0 (B, T, d), status token (B, d), the raw ego status (B, 8), c_hat = BE(B0) (B, c) and the decoded
        current map (B, classes, H, W)."""
        bev, status = self.encoder(features)
        return {
            "bev_tokens": bev,
            "status_token": status,
            "ego_status": features["status_feature"],
            "cognitive_vector": self.tokenizer(bev),
            "bev_semantic_map": self.decoder(bev),
        }

    def refine(
        self, encoded: Dict[str, torch.Tensor], c: torch.Tensor, kinematic: Optional[torch.Tensor] = None
    ) -> torch.Tensor:
        """The N refined candidates (B, N, T, 3) from ``bev_tokens``, ``status_token`` and ``ego_status``
        (``kinematic``: T_kin (B, T, 3) when already computed, with ``refiner_kinematic_prior``)."""
        bev, status = encoded["bev_tokens"], encoded["status_token"]
        protos = self.prototypes[None].expand(bev.shape[0], -1, -1, -1)  # (B, N, T, 3)
        memory = torch.cat([bev, status[:, None]], dim=1)  # (B, G*G + 1, d)
        return self.refiner(protos, self.traj_encoder(protos), memory, c, encoded["ego_status"], kinematic)

    def kinematic_prior(self, encoded: Dict[str, torch.Tensor]) -> Optional[torch.Tensor]:
        """T_kin (B, T, 3) from ``ego_status`` with ``refiner_kinematic_prior``, else None."""
        if not self.cfg.refiner_kinematic_prior:
            return None
        return self.refiner.kinematic_trajectory(encoded["ego_status"])

    def kinematic_offset(self, scored: torch.Tensor, kinematic: Optional[torch.Tensor]) -> Optional[torch.Tensor]:
        """T_hat - T_kin (B, N, T, 3), the physical score's extra input with ``score_kinematic_offset``, else
        None.  T_kin is detached: it is trained by L_kin alone."""
        if not self.cfg.score_kinematic_offset:
            return None
        return scored - kinematic.detach()[:, None]

    def plan(self, encoded: Dict[str, torch.Tensor], c: torch.Tensor) -> Dict:
        """Refine the N prototypes, imagine K steps for each, score them.  c: (B, cognitive_dim)."""
        bev, status = encoded["bev_tokens"], encoded["status_token"]
        kinematic = self.kinematic_prior(encoded)  # computed once, for the refiner and for L_kin
        candidates = self.refine(encoded, c, kinematic)  # (B, N, T, 3)
        scored = candidates if self.cfg.score_gradient_to_refiner else candidates.detach()
        e0 = self.traj_encoder(scored)  # (B, N, d)
        maps, egos = self.world_model(bev, e0, c)
        offset = self.kinematic_offset(scored, kinematic)
        s_phy_logits = self.physical_head(maps, egos, status, e0, offset)  # (B, N)
        out = {} if kinematic is None else {"kinematic_trajectory": kinematic}
        return {
            **out,
            "candidates": candidates,
            "wm_states": maps,  # K x (B, N, T, d)
            "wm_egos": egos,  # K x (B, N, d)
            "s_phy_logits": s_phy_logits,
            "s_phy": F.softmax(s_phy_logits, dim=-1),
            "s_co": self.cognitive_scorer(scored, c),
        }

    def decode_candidates(self, wm_states, index: torch.Tensor) -> torch.Tensor:
        """Imagined maps of one candidate per sample: index (B,) -> logits (B, K, classes, H, W)."""
        b = index.shape[0]
        rows = torch.arange(b, device=index.device)
        picked = torch.stack([state[rows, index] for state in wm_states], dim=1)  # (B, K, T, d)
        logits = self.decoder(picked.flatten(0, 1))
        return logits.unflatten(0, (b, len(wm_states)))

    def forward(
        self,
        features: Dict[str, torch.Tensor],
        c: Optional[torch.Tensor] = None,
        decode_imagined: Optional[bool] = None,
    ) -> Dict[str, torch.Tensor]:
        """Inference: C = ``c`` (an encoded command) or BE(B0); returns the selected trajectory (B, T, 3)
        plus candidates, scores and (optionally) the selected candidate's imagined maps."""
        encoded = self.encode(features)
        cond = encoded["cognitive_vector"] if c is None else c.to(encoded["cognitive_vector"])
        if cond.shape[0] == 1 and encoded["bev_tokens"].shape[0] > 1:
            cond = cond.expand(encoded["bev_tokens"].shape[0], -1)
        out = self.plan(encoded, cond)
        if c is None:  # VLM-free: C = BE(B0), hierarchical selection with the calibrated psi
            index = hierarchical_select(out["s_phy"], out["s_co"], self.cfg.selection_threshold)
        else:  # a command: the best-matching candidates are eligible, s_phy decides among them
            index = command_select(out["s_phy"], out["s_co"], self.cfg.command_top_k)
        rows = torch.arange(index.shape[0], device=index.device)
        result = {**encoded, **out, "selected_index": index, "trajectory": out["candidates"][rows, index]}
        if self.cfg.decode_imagined if decode_imagined is None else decode_imagined:
            result["imagined_maps"] = self.decode_candidates(out["wm_states"], index)
        return result
