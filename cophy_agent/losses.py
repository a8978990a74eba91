"""CoPhy's imitation-learning losses; every term is returned separately, weights come from the config."""

from __future__ import annotations

from typing import Dict, Optional, Sequence

import torch
import torch.nn.functional as F

from cophy_agent.cognition.intent import compliance
from cophy_agent.config import CoPhyConfig
from cophy_agent.model.agent_forecast import detector_loss
from cophy_agent.model.cophy import gather_candidates
from cophy_agent.rl.rewards import candidate_hazards, ground_truth_collisions


def focal_loss(logits: torch.Tensor, target: torch.Tensor, gamma: float) -> torch.Tensor:
    """Multi-class focal loss; logits (B, C, H, W), target (B, H, W) class ids.  Computed in fp32 whatever the
    logits' dtype: under CPU bf16 autocast log_softmax stays in bf16 (3 significant digits)."""
    logp = F.log_softmax(logits.float(), dim=1)
    logp_t = logp.gather(1, target.long()[:, None]).squeeze(1)  # (B, H, W)
    return (-((1.0 - logp_t.exp()) ** gamma) * logp_t).mean()


def soft_cross_entropy(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean over rows of the cross-entropy of logits (B, n) to a distribution target (B, n)."""
    return -(target * F.log_softmax(logits, dim=-1)).sum(-1).mean()


def trajectory_distance(candidates: torch.Tensor, expert: torch.Tensor) -> torch.Tensor:
    """Mean L2 (m) over poses between candidates (B, N, T, 3) and the expert (B, T, 3) -> (B, N)."""
    return (candidates[..., :2] - expert[:, None, :, :2]).norm(dim=-1).mean(-1)


def nearest_prototype(prototypes: torch.Tensor, expert: torch.Tensor) -> torch.Tensor:
    """The prototype (B,) of ``prototypes`` (N, T, 3) nearest each expert trajectory (B, T, 3): L_traj's candidate."""
    return trajectory_distance(prototypes[None].expand(expert.shape[0], -1, -1, -1), expert.to(prototypes)).argmin(1)


def ego_box_mask(poses: torch.Tensor, cfg: CoPhyConfig) -> torch.Tensor:
    """Pixels of the BEV grid covered by the ego footprint at rear-axle poses (B, 3) -> bool (B, H, W)."""
    h, w, size = cfg.bev_pixel_height, cfg.bev_pixel_width, cfg.bev_pixel_size
    xs = (torch.arange(h, device=poses.device, dtype=poses.dtype) + 0.5) * size  # row centres: x
    ys = (torch.arange(w, device=poses.device, dtype=poses.dtype) + 0.5 - w / 2) * size  # col centres: y
    gx, gy = torch.meshgrid(xs, ys, indexing="ij")  # (H, W)
    c, s = torch.cos(poses[:, 2])[:, None, None], torch.sin(poses[:, 2])[:, None, None]
    cx = poses[:, 0, None, None] + c * cfg.ego_rear_axle_to_center
    cy = poses[:, 1, None, None] + s * cfg.ego_rear_axle_to_center
    dx, dy = gx[None] - cx, gy[None] - cy
    along = c * dx + s * dy
    across = -s * dx + c * dy
    return (along.abs() <= cfg.ego_length / 2) & (across.abs() <= cfg.ego_width / 2)


def world_model_targets(future_maps: torch.Tensor, candidate: torch.Tensor, cfg: CoPhyConfig) -> torch.Tensor:
    """M_k^j: the future maps (B, K, H, W) with candidate j's ego box (B, T, 3) drawn at its pose at each t_k.

    The box is drawn under the obstacles (``reward_obstacle_classes``): where candidate j would overlap another
    agent, the target keeps that agent, so a colliding candidate's imagined map can show the collision that
    R_NC reads (drawn over them, every imagined footprint was clear by construction)."""
    out = future_maps.clone().long()
    ids = cfg.bev_class_ids
    obstacle = torch.zeros_like(out, dtype=torch.bool)
    for name in cfg.reward_obstacle_classes:
        obstacle |= out == ids[name]
    for k, offset in enumerate(cfg.future_frame_offsets()):
        pose = candidate[:, offset - 1]  # pose index of time t_k
        out[:, k][ego_box_mask(pose, cfg) & ~obstacle[:, k]] = ids["ego"]
    return out


def mirrored(lidar: torch.Tensor, boxes: Dict[str, torch.Tensor], flip: torch.Tensor):
    """The LiDAR sweeps (B, F, Hl, Wl) and agent boxes of the samples ``flip`` (B,) mirrored left-right (y -> -y,
    heading -> -heading; the histogram's columns run over a y range symmetric about 0)."""
    lidar = torch.where(flip[:, None, None, None], lidar.flip(-1), lidar)
    states = boxes["agent_states"].clone()
    states[..., 1] = torch.where(flip[:, None], -states[..., 1], states[..., 1])
    states[..., 2] = torch.where(flip[:, None], -states[..., 2], states[..., 2])
    return lidar, {**boxes, "agent_states": states}


def agent_detector_loss(model, encoded: Dict[str, torch.Tensor], targets: Dict, cfg: CoPhyConfig) -> torch.Tensor:
    """L_det on the batch's LiDAR sweeps; in training half the samples, drawn at random, mirrored left-right
    (the detector saw 400-800 scenes: its loss on validation stopped falling while the training loss still did)."""
    lidar = encoded["lidar_feature"].float()
    boxes = {k: targets[k].to(lidar.device) for k in ("agent_states", "agent_labels", "agent_classes")}
    if "agent_heat" in encoded and not model.training:  # evaluation: the outputs encode() already made
        return detector_loss(encoded, boxes, cfg)
    if model.training:
        lidar, boxes = mirrored(lidar, boxes, torch.rand(lidar.shape[0], device=lidar.device) < 0.5)
    return detector_loss(model.agent_detector(lidar), boxes, cfg)


def command_loss(
    scorer, candidates: torch.Tensor, expert: torch.Tensor, commands: Sequence[str], vectors: torch.Tensor, cfg
) -> torch.Tensor:
    """L_cmd: for each intent command q (its text's vector, ``vectors`` (Q, cognitive_dim)), the InfoNCE of
    s_co(., q) / co_temperature with every candidate that complies with q (relative to the expert,
    ``cognition.intent.compliance``) as a positive: -log sum_{complying} softmax_N.  Candidates (B, N, T, 3),
    expert (B, T, 3); pairs (sample, command) with no complying or no other candidate do not count."""
    ok = torch.stack([compliance(q, candidates, expert[:, None], cfg) for q in commands], dim=1)  # (B, Q, N)
    counted = ok.any(dim=2) & ~ok.all(dim=2)  # (B, Q)
    if not counted.any():
        return candidates.new_zeros(())
    traj = scorer.embed_trajectories(candidates)  # (B, N, P)
    cmd = scorer.embed_cognition(vectors.to(traj))  # (Q, P)
    logits = torch.einsum("bnp,qp->bqn", traj, cmd) / cfg.co_temperature  # (B, Q, N)
    logp = F.log_softmax(logits, dim=2)
    # a finite fill: the rows where none complies are dropped below, and -inf there would give NaN gradients
    nll = -torch.logsumexp(logp.masked_fill(~ok, -1e9), dim=2)  # (B, Q)
    return nll[counted].mean()


def cognitive_loss(scorer, scored, expert, prior, dist, cfg: CoPhyConfig) -> torch.Tensor:
    """L_co: InfoNCE of s_co under the teacher's C (``prior`` (B, cognitive_dim)), the expert (B, T, 3) positive and
    the ``co_num_negatives`` candidates farthest from it (by ``dist`` (B, N)) of ``scored`` (B, N, T, 3) negative."""
    rows = torch.arange(scored.shape[0], device=scored.device)
    anchor = scorer.embed_cognition(prior)  # (B, P), fp32
    far = dist.topk(cfg.co_num_negatives, dim=1).indices  # (B, n_neg)
    negatives = scored[rows[:, None], far]  # (B, n_neg, T, 3)
    embedded = scorer.embed_trajectories(torch.cat([expert[:, None], negatives], dim=1))  # (B, 1 + n_neg, P)
    logits = (embedded * anchor[:, None]).sum(-1) / cfg.co_temperature
    return F.cross_entropy(logits, torch.zeros(len(rows), dtype=torch.long, device=logits.device))


def phy_target_logits(candidates: torch.Tensor, dist: torch.Tensor, targets: Dict, cfg: CoPhyConfig) -> torch.Tensor:
    """The s_phy target's logits (B, N): -d / sigma (the paper's exp(-d), sharpened by ``phy_sigma``), and with
    ``phy_hazard_weight`` > 0 minus the weight for each hazard (collision, off the road) the candidate (B, N, T, 3)
    meets on the targets' hazard maps (``data.hazard``)."""
    logits = -dist / cfg.phy_sigma
    if cfg.phy_hazard_weight <= 0:
        return logits
    if "hazard_road" not in targets:
        raise ValueError(
            "phy_hazard_weight > 0 needs the hazard maps in the targets (the target builder cophy_target_H): "
            "cache the scenes with this config"
        )
    collision, off_road = candidate_hazards(candidates, targets["hazard_road"], targets["hazard_agents"], cfg)
    return logits - cfg.phy_hazard_weight * (collision + off_road)


def world_model_loss(model, encoded: Dict[str, torch.Tensor], plan: Dict, targets: Dict, cfg) -> torch.Tensor:
    """L_WM: the focal loss of one random rolled-out candidate's imagined maps per sample against the future maps
    with its ego box drawn at its poses (``world_model_targets``), at every imagined step."""
    candidates = plan["candidates"].float()  # (B, N, T, 3)
    b, m = plan["wm_states"].shape[:2]  # R = N without a shortlist
    slot = torch.randint(0, m, (b,), device=candidates.device)  # a random place in the rollout
    imagined = model.decode_candidates(plan["wm_states"], slot, encoded.get("bev_skip"))  # (B, K, C, H, W)
    rows = torch.arange(b, device=candidates.device)
    chosen = candidates[rows, model.rolled(plan)[rows, slot]].detach()  # (B, T, 3)
    wm_target = world_model_targets(targets["future_bev_semantic_maps"].to(candidates.device), chosen, cfg)
    return focal_loss(imagined.flatten(0, 1), wm_target.flatten(0, 1), cfg.focal_gamma)


def collision_probe_loss(model, plan: Dict, targets: Dict, cfg: CoPhyConfig) -> torch.Tensor:
    """L_coll: binary cross-entropy of the collision probe's logits against the collision on the ground-truth maps
    (``rl.rewards.ground_truth_collisions``) of ``collision_probe_candidates`` rolled-out candidates a sample, drawn
    by the probe's own generator (``CollisionProbe.draw``: the global RNG, and so the planner's training, untouched)."""
    slots = model.collision_probe.draw(plan["collision_logits"].shape, cfg.collision_probe_candidates)  # (B, k)
    slots = slots.to(plan["collision_logits"].device)
    chosen = gather_candidates(plan["candidates"].detach().float(), model.rolled(plan).gather(1, slots))  # (B, k, T, 3)
    labels = ground_truth_collisions(chosen, targets, cfg)  # (B, k)
    return F.binary_cross_entropy_with_logits(plan["collision_logits"].float().gather(1, slots), labels)


def il_losses(
    cfg: CoPhyConfig,
    model,
    encoded: Dict[str, torch.Tensor],
    plan: Dict,
    targets: Dict,
    prior: torch.Tensor,
    commands: Optional[Dict[str, torch.Tensor]] = None,
) -> Dict[str, torch.Tensor]:
    """All IL terms and their weighted sum ``loss``.  ``plan`` was computed with C = ``prior``.  ``commands``
    (command text -> its vector (cognitive_dim,)) enables L_cmd where ``w_cmd`` > 0.

    Every term is computed in fp32 from the network's outputs (which autocast may give in bf16 / fp16): the
    logits are cast before log-softmax, the trajectories before distances and the ego-box raster."""
    candidates = plan["candidates"].float()  # (B, N, T, 3)
    expert = targets["trajectory"].to(candidates)  # (B, T, 3)
    prior = prior.float()

    refiner = refiner_terms(model, plan, targets)  # L_traj [, L_kin]
    l_traj = refiner["traj"]

    # L_distill = 1 - cos(BE(B0), C)
    l_distill = (1.0 - F.cosine_similarity(encoded["cognitive_vector"].float(), prior, dim=-1)).mean()

    # L_phy: soft cross-entropy to softmax(-d / sigma), over the world model's shortlist where there is one;
    # L_pre: the pre-score that makes the shortlist, to the same target over all N
    dist = trajectory_distance(candidates.detach(), expert)  # (B, N)
    target_logits = phy_target_logits(candidates.detach(), dist, targets, cfg)  # (B, N)
    target_phy = F.softmax(target_logits, dim=-1)
    logits_phy, target_rolled = plan["s_phy_logits"].float(), target_phy
    if "rolled" in plan:  # the target renormalised over the shortlist
        logits_phy = logits_phy.gather(1, plan["rolled"])  # (B, R)
        target_rolled = F.softmax(target_logits.gather(1, plan["rolled"]), dim=-1)
    l_phy = soft_cross_entropy(logits_phy, target_rolled)

    scorer = model.cognitive_scorer
    scored = candidates.detach()  # the scorers do not move the refiner
    l_co = cognitive_loss(scorer, scored, expert, prior, dist, cfg)
    l_wm = world_model_loss(model, encoded, plan, targets, cfg)

    # current-map auxiliary loss on the decoded B0
    l_map = focal_loss(encoded["bev_semantic_map"], targets["bev_semantic_map"].to(candidates.device), cfg.focal_gamma)

    terms = {"traj": l_traj, "distill": l_distill, "phy": l_phy, "co": l_co, "wm": l_wm, "map": l_map}
    if "pre_logits" in plan:
        terms["pre"] = soft_cross_entropy(plan["pre_logits"].float(), target_phy)
    if "collision_logits" in plan:  # L_coll (collision_probe): the probe on collision_probe_candidates a sample
        terms["coll"] = collision_probe_loss(model, plan, targets, cfg)
    if getattr(model, "agent_detector", None) is not None:  # L_det: the agent detector of agent_forecast
        terms["det"] = agent_detector_loss(model, encoded, targets, cfg)
    if cfg.w_cmd > 0:  # L_cmd: s_co under each intent command ranks the complying candidates first
        if not commands:
            raise ValueError("w_cmd > 0 needs the intent commands' vectors (il_losses(..., commands=...))")
        terms["cmd"] = command_loss(scorer, scored, expert, list(commands), torch.stack(list(commands.values())), cfg)
    if "kin" in refiner:
        terms["kin"] = refiner["kin"]
    weights = {
        "traj": cfg.w_traj,
        "distill": cfg.w_distill,
        "phy": cfg.w_phy,
        "co": cfg.w_co,
        "wm": cfg.w_wm,
        "map": cfg.w_map,
        "kin": cfg.w_kin,
        "det": cfg.w_det,
        "cmd": cfg.w_cmd,
        "pre": cfg.w_pre,
        "coll": 1.0,  # only the probe's own parameters receive it: no weight to trade against the others
    }
    out = {f"loss_{k}": v for k, v in terms.items()}
    out["loss"] = sum(weights[k] * v for k, v in terms.items())
    return out


def refiner_terms(model, plan: Dict, targets: Dict) -> Dict[str, torch.Tensor]:
    """The IL terms that reach the refiner: ``traj``, L1 of the expert-nearest prototype's candidate to the expert,
    and with ``refiner_kinematic_prior`` ``kin``, L1 of T_kin to the expert (fp32)."""
    candidates = plan["candidates"].float()  # (B, N, T, 3)
    expert = targets["trajectory"].to(candidates)  # (B, T, 3)
    rows = torch.arange(candidates.shape[0], device=candidates.device)
    terms = {"traj": F.l1_loss(candidates[rows, nearest_prototype(model.prototypes, expert)], expert)}
    if "kinematic_trajectory" in plan:  # L_kin: the refiner's kinematic prior regresses the expert
        terms["kin"] = F.l1_loss(plan["kinematic_trajectory"].float(), expert)
    return terms


def anchor_losses(cfg: CoPhyConfig, model, plan: Dict, targets: Dict) -> Dict[str, torch.Tensor]:
    """The RL stage's L_IL anchor: w_traj L_traj, the one IL term that reaches the refiner's trainable parameters
    (the refiner but its frozen kinematic prior; ``refiner_terms``).  Every other IL term reads frozen modules and
    detached candidates only, so its gradient there is zero: it is not computed (the world model's, the detector's
    and the decoder's losses were a tenth of a GRPO step's time)."""
    traj = refiner_terms(model, plan, targets)["traj"]
    return {"loss_traj": traj, "loss": cfg.w_traj * traj}
