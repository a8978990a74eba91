"""TE (trajectory encoder) and the refiner pi_theta: T_hat = T_p + pi_theta(TE(T_p), B0, C)."""

from __future__ import annotations

import contextlib
import math
from typing import Optional

import torch
from torch import nn
from torch.distributions import Normal

from cophy_agent.config import CoPhyConfig
from cophy_agent.data.features import STATUS_ACCELERATION, status_velocity
from cophy_agent.model.cognition import flatten_trajectory, mlp


class TrajectoryEncoder(nn.Module):
    """TE: trajectories (..., T, 3) -> embeddings (..., d)."""

    def __init__(self, cfg: CoPhyConfig):
        super().__init__()
        self.cfg = cfg
        self.net = mlp([3 * cfg.num_poses, cfg.d_model, cfg.d_model])

    def forward(self, traj: torch.Tensor) -> torch.Tensor:
        return self.net(flatten_trajectory(traj, self.cfg))


def kinematic_rollout(ego_status: torch.Tensor, cfg: CoPhyConfig) -> torch.Tensor:
    """Poses (B, T, 3) of driving on with the current speed, longitudinal acceleration and curvature, from the
    ego status (B, status_dim): velocity (vx, vy) and acceleration (a_long, a_lat) in the ego frame, curvature
    a_lat / v^2 (constant turn rate and acceleration; the speed stops at 0, the curvature is bounded by
    ``kinematic_max_curvature``).  Constant velocity leaves the road in every curve; this follows it."""
    t = torch.arange(1, cfg.num_poses + 1, device=ego_status.device, dtype=ego_status.dtype) * cfg.interval_length
    velocity = status_velocity(ego_status)  # (B, 2)
    accel = ego_status[..., STATUS_ACCELERATION]  # (B, 2)
    speed = velocity.norm(dim=-1, keepdim=True)  # (B, 1)
    a_long = accel[:, :1]
    stop = torch.where(a_long < 0, speed / (-a_long).clamp(min=1e-6), torch.full_like(speed, float("inf")))
    tc = torch.minimum(t[None], stop)  # (B, T): time driven before standing still
    s = speed * tc + 0.5 * a_long * tc**2  # (B, T) arc length
    kappa = (accel[:, 1:] / speed.clamp(min=1.0) ** 2).clamp(-cfg.kinematic_max_curvature, cfg.kinematic_max_curvature)
    kappa = torch.where(speed > 1.0, kappa, torch.zeros_like(kappa))  # (B, 1)
    heading0 = torch.where(speed > 0.1, torch.atan2(velocity[:, 1:2], velocity[:, 0:1]), torch.zeros_like(speed))
    turn = kappa * s  # (B, T) heading change along the arc
    along = s * torch.sinc(turn / math.pi)  # sin(turn) / kappa, stable at kappa = 0
    across = s * (turn / 2) * torch.sinc(turn / (2 * math.pi)) ** 2  # (1 - cos(turn)) / kappa
    c, n = torch.cos(heading0), torch.sin(heading0)
    x, y = c * along - n * across, n * along + c * across
    return torch.stack([x, y, heading0 + turn], dim=-1)  # (B, T, 3)


def initial_gate_logits(cfg: CoPhyConfig) -> torch.Tensor:
    """The kinematic gate's initial logits (T, 3): linear from ``kinematic_gate_init[0]`` at the first pose to
    ``kinematic_gate_init[1]`` at the last, the same for x, y and heading."""
    first, last = cfg.kinematic_gate_init
    return torch.linspace(first, last, cfg.num_poses)[:, None].repeat(1, 3)


class Refiner(nn.Module):
    """pi_theta: candidate queries TE(T_p) + C attend to each other and to [B0, status]; an MLP predicts
    offsets (N, T, 3) that are added to the prototypes.  The MLP also reads an embedding of the raw ego status
    (B, 8); with ``refiner_kinematic_prior`` the offsets are added to
    T_p + sigmoid(g) * (T_kin - T_p) instead, T_kin an ego-status regression.  The last layer starts at zero."""

    def __init__(self, cfg: CoPhyConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.c_proj = nn.Linear(cfg.cognitive_dim, d)
        layer = nn.TransformerDecoderLayer(
            d, cfg.num_heads, cfg.ffn_dim, cfg.dropout, batch_first=True, norm_first=True
        )
        self.decoder = nn.TransformerDecoder(layer, cfg.refiner_layers)
        self.ego_proj = mlp([cfg.status_dim, d, d])  # the first second of a plan is mostly the current kinematics
        head_in = d + 3 * cfg.num_poses + d
        if cfg.refiner_kinematic_prior:
            self.kinematic = mlp([cfg.status_dim, 4 * d, 4 * d, 3 * cfg.num_poses])  # ego status -> T_kin - CV
            nn.init.zeros_(self.kinematic[-1].weight)
            nn.init.zeros_(self.kinematic[-1].bias)
            self.kinematic_gate = nn.Parameter(initial_gate_logits(cfg))  # (T, 3)
        self.head_norm = nn.LayerNorm(head_in)  # the pre-norm decoder's residual stream is not normalised
        self.head = mlp([head_in, d, 3 * cfg.num_poses])
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)
        self.policy = GaussianWaypointPolicy(cfg)  # the stochastic refiner of the RL stage

    def kinematic_trajectory(self, ego_status: torch.Tensor) -> torch.Tensor:
        """T_kin (B, T, 3): the kinematic rollout of the raw ego status (B, status_dim; ``kinematic_rollout``) plus
        the kinematic MLP's residual.  The residual's last layer starts at zero, so an untrained prior drives on
        along the current curvature, not a random trajectory: a few optimiser steps (NAVSIM's batch-64 epochs on
        a small split) left a random start in place and drove every candidate off the road."""
        scale = ego_status.new_tensor(self.cfg.refiner_offset_norm)
        residual = self.kinematic(ego_status).unflatten(-1, (self.cfg.num_poses, 3)) * scale  # (B, T, 3)
        return kinematic_rollout(ego_status, self.cfg) + residual

    def base(
        self, prototypes: torch.Tensor, ego_status: torch.Tensor, kinematic: Optional[torch.Tensor] = None
    ) -> torch.Tensor:
        """What the offsets are added to (B, N, T, 3): T_p, or T_p + sigmoid(g) * (T_kin - T_p).  ``kinematic``:
        T_kin (B, T, 3) when the caller already has it, else computed from ``ego_status``."""
        if not self.cfg.refiner_kinematic_prior:
            return prototypes
        if kinematic is None:
            kinematic = self.kinematic_trajectory(ego_status)
        gate = torch.sigmoid(self.kinematic_gate)  # (T, 3)
        return prototypes + gate * (kinematic[:, None] - prototypes)

    def forward(
        self,
        prototypes: torch.Tensor,
        proto_emb: torch.Tensor,
        memory: torch.Tensor,
        c: torch.Tensor,
        ego_status: torch.Tensor,
        kinematic: Optional[torch.Tensor] = None,
    ) -> torch.Tensor:
        """prototypes (B, N, T, 3), proto_emb (B, N, d), memory (B, M, d), c (B, cognitive_dim), ego_status
        (B, status_dim) [, T_kin (B, T, 3)] -> T_hat = base + offsets (B, N, T, 3).  The offset head reads each
        query's output, the normalised base itself (an offset is relative to it) and, optionally, the
        ego-status embedding; offsets are in metres / rad, scaled by ``refiner_offset_norm``."""
        base = self.base(prototypes, ego_status, kinematic)  # (B, N, T, 3)
        queries = proto_emb + self.c_proj(c)[:, None]
        out = self.decoder(queries, memory)  # (B, N, d)
        ego = self.ego_proj(ego_status)[:, None].expand_as(out)  # (B, N, d)
        parts = [out, flatten_trajectory(base, self.cfg), ego]  # (B, N, d), (B, N, 3T), (B, N, d)
        scale = out.new_tensor(self.cfg.refiner_offset_norm)
        offsets = self.head(self.head_norm(torch.cat(parts, dim=-1))).unflatten(-1, (self.cfg.num_poses, 3)) * scale
        return base + offsets  # (B, N, T, 3)


def full_precision(device: torch.device):
    """A context with autocast off on ``device`` (fp32 arithmetic inside a mixed-precision step); a no-op on
    device types that autocast does not know (it refuses them even to be turned off)."""
    if device.type not in ("cpu", "cuda"):
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, enabled=False)


class GaussianWaypointPolicy(nn.Module):
    """The RL stage's stochastic refiner: a Gaussian over waypoint offsets around a refined candidate.

    Offsets are ``A @ eta`` per coordinate (x, y, heading) with ``eta ~ N(0, diag(std^2))`` and ``A`` (T, T)
    the lower-triangular double-integration matrix (``rl_noise="acceleration"``: noise on the acceleration,
    so samples stay smooth) or the identity (``"white"``: independent per-waypoint noise).  ``A`` is
    invertible with unit diagonal, so the density of a trajectory is exact, log det A = 0, and the
    log-probabilities, ratios and entropy are those of the diagonal Gaussian over eta.
    The std is state-independent, one value per pose and coordinate (T, 3), learned (``rl_learn_std``) and
    bounded: log_std = lo + (hi - lo) * (tanh(raw) + 1) / 2 with lo, hi = ``rl_log_std_min / max``.
    Samples and log-probabilities are fp32 with autocast off: they enter exp(log-ratio) (GRPO's ratio), and
    the mixing matmuls would otherwise run in fp16 / bf16 under mixed precision.
    """

    def __init__(self, cfg: CoPhyConfig):
        super().__init__()
        self.lo, self.hi = cfg.rl_log_std_min, cfg.rl_log_std_max
        self.raw_log_std = nn.Parameter(self._raw_log_std(cfg))  # (T, 3)
        t = torch.arange(cfg.num_poses, dtype=torch.float32)
        if cfg.rl_noise == "acceleration":
            mix = (t[:, None] - t[None] + 1).clamp(min=0)  # A[t, s] = t - s + 1 for s <= t
        else:
            mix = torch.eye(cfg.num_poses)
        self.register_buffer("mix", mix, persistent=False)  # (T, T)
        self.register_buffer("unmix", torch.linalg.inv(mix), persistent=False)

    def _raw_log_std(self, cfg: CoPhyConfig) -> torch.Tensor:
        """The raw parameter (T, 3) whose squashed value is log(``rl_init_std``) at every pose."""
        init = torch.tensor([math.log(v) for v in cfg.rl_init_std])  # inside (lo, hi): checked by the config
        raw = torch.atanh(2 * (init - self.lo) / (self.hi - self.lo) - 1)  # inverse of the squash
        return raw[None].repeat(cfg.num_poses, 1)

    @torch.no_grad()
    def reset_std(self, cfg: CoPhyConfig) -> None:
        """Set the std to ``cfg.rl_init_std`` (the RL stage's, after an IL checkpoint brought the IL config's)."""
        self.raw_log_std.copy_(self._raw_log_std(cfg).to(self.raw_log_std))

    def log_std(self) -> torch.Tensor:
        return self.lo + (self.hi - self.lo) * (torch.tanh(self.raw_log_std) + 1) / 2  # (T, 3)

    def sample(self, mean: torch.Tensor, num: int, generator=None) -> torch.Tensor:
        """``num`` samples around mean (B, T, 3) -> (B, num, T, 3)."""
        mean = mean.float()
        with full_precision(mean.device):
            std = self.log_std().exp()
            eta = torch.randn((mean.shape[0], num) + tuple(mean.shape[1:]), generator=generator, device=mean.device)
            return mean[:, None] + torch.einsum("ts,bgsc->bgtc", self.mix, eta * std)

    def log_prob(self, mean: torch.Tensor, samples: torch.Tensor) -> torch.Tensor:
        """log pi(samples | mean): mean (B, T, 3), samples (B, G, T, 3) -> (B, G) (summed over T and xyh)."""
        with full_precision(mean.device):
            eta = torch.einsum("ts,bgsc->bgtc", self.unmix, samples.float() - mean.float()[:, None])
            return Normal(torch.zeros_like(eta), self.log_std().exp().expand_as(eta)).log_prob(eta).sum(dim=(-1, -2))

    def entropy(self) -> torch.Tensor:
        """Entropy of one trajectory sample (scalar; the std does not depend on the state; log det A = 0)."""
        return (0.5 + 0.5 * math.log(2 * math.pi) + self.log_std()).sum()
