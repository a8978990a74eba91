"""What crosses the model's module boundaries, typed: the encoded state, the plan and the selection's report.

They are ``TypedDict``s, so they stay the plain dicts NAVSIM's ``forward`` / ``compute_loss`` pass around
(``AbstractAgent`` returns a dict of tensors) while a reader and a type checker know every key and shape.
Letters as in docs/model.md ("Shapes"): B scenes, N candidates, k a subset of them, R the candidates the world
model rolls out, K imagined steps, T poses, L BEV tokens, d model width, C classes, H x W a BEV raster, M boxes.
"""

from __future__ import annotations

from typing import TypedDict

import torch


class EncodedState(TypedDict, total=False):
    """``CoPhyModel.encode``: what the scene gives every candidate."""

    bev_tokens: torch.Tensor  # (B, L, d): B0, the token grid over the LiDAR range
    status_token: torch.Tensor  # (B, d)
    ego_status: torch.Tensor  # (B, status_dim): driving command, velocity, acceleration
    cognitive_vector: torch.Tensor  # (B, cognitive_dim): c_hat = BE(B0)
    bev_semantic_map: torch.Tensor  # (B, C, H, W): decoded current map (logits)
    bev_skip: torch.Tensor  # (B, c, H/4, W/4): the decoder's LiDAR skip (decoder_lidar_skip)
    lidar_feature: torch.Tensor  # (B, frames, h, w): the sweeps (agent_forecast)
    agent_heat: torch.Tensor  # (B, C_obs, h', w'): the detector's centre logits (agent_forecast, eval)
    agent_reg: torch.Tensor  # (B, 6, h', w'): its box regression (agent_forecast, eval)
    agent_forecast: torch.Tensor  # (B, K, C_obs, H, W): forecast occupancy, made once on demand


class Plan(TypedDict, total=False):
    """``CoPhyModel.plan``: the N refined candidates, their world-model rollout and both scores."""

    candidates: torch.Tensor  # (B, N, T, 3)
    wm_states: torch.Tensor  # (B, R, K, L, d): the rollout's imagined states B_1..B_K (R = N, or the shortlist)
    wm_egos: torch.Tensor  # (B, R, K, d): its ego features e_1..e_K
    rolled: torch.Tensor  # (B, R): the shortlist's candidates in the rollout's order (wm_candidates)
    pre_logits: torch.Tensor  # (B, N): the pre-score that made the shortlist (wm_candidates)
    s_phy_logits: torch.Tensor  # (B, N): -inf outside the shortlist
    s_phy: torch.Tensor  # (B, N): softmax over N, fp32 (0 outside the shortlist)
    s_co: torch.Tensor  # (B, N): cognitive score under the plan's C, in [-1, 1]
    kinematic_trajectory: torch.Tensor  # (B, T, 3): T_kin (refiner_kinematic_prior)


class Selection(TypedDict, total=False):
    """``CoPhyModel.select``'s report beside the chosen index (B,): what the safety check saw."""

    safety_hazard: torch.Tensor  # (B, k): imagined hazard of the order's first k without a command
    selected_collision: torch.Tensor  # (B,): the imagined collision score of the choice without a command
    command_declined: torch.Tensor  # (B,) bool: no candidate of the command passed, the plain choice kept
