"""The s_phy target's hazard maps (data.hazard) and the target they make (losses.phy_target_logits)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cophy_agent.data.hazard import hazard_maps
from cophy_agent.data.targets import CoPhyTargetBuilder
from cophy_agent.losses import phy_target_logits, trajectory_distance
from cophy_agent.rl.rewards import candidate_hazards

from .conftest import lane_element, make_scene, small_config

HAZARD = dict(phy_hazard_weight=3.0)


def _straight(speed: float, lateral: float = 0.0, t: int = 8) -> np.ndarray:
    """Poses (T, 3) at ``speed`` m/s along x, ``lateral`` m to the left, every 0.5 s."""
    x = speed * 0.5 * np.arange(1, t + 1)
    return np.stack([x, np.full(t, lateral), np.zeros(t)], axis=-1)


def _scene(agent_x: float, lane_half_width: float = 2.0, speed: float = 10.0):
    """A straight lane along x (y in +-lane_half_width, x -20..120 m), the ego driving it at ``speed``; one
    parked car whose centre is ``agent_x`` m ahead of the ego's current rear axle, in the lane."""
    w = lane_half_width
    lane = np.array([[-20.0, -w], [120.0, -w], [120.0, w], [-20.0, w]])
    elements = [lane_element("lane", lane, np.array([[-20.0, 0.0], [120.0, 0.0]]))]
    frames = 4 + 8
    ego = [np.array([speed * 0.5 * (f - 3), 0.0, 0.0]) for f in range(frames)]  # now at frame 3: x = 0
    boxes = [[[agent_x - e[0], 0.0, 0.0, 4.5, 2.0, 1.5, 0.0]] for e in ego]  # fixed in the world
    names = [["vehicle"]] * frames
    return make_scene(ego, boxes, names, elements)


def test_hazard_maps_draw_the_road_and_agents_past_the_bev_window():
    cfg = small_config(**HAZARD)
    scene = _scene(agent_x=60.0)
    maps = hazard_maps(scene, cfg)
    rows, cols, size, min_x, min_y = cfg.hazard_grid
    assert maps["hazard_road"].shape == (rows, cols)
    assert maps["hazard_agents"].shape == (cfg.num_poses, rows, cols)
    road = maps["hazard_road"].numpy().astype(bool)
    col = lambda y: int((y - min_y) / size)  # noqa: E731
    row = lambda x: int((x - min_x) / size)  # noqa: E731
    assert road[row(50.0), col(0.0)] and not road[row(50.0), col(5.0)]  # the lane at 50 m, beyond the BEV window
    # the parked car 60 m ahead of the current pose at every time (the frames' ego moves, the car does not)
    for t in range(cfg.num_poses):
        assert maps["hazard_agents"][t, row(60.0), col(0.0)] == 1
        assert maps["hazard_agents"][t, row(50.0), col(0.0)] == 0


def test_candidate_hazards_find_a_collision_beyond_the_window_and_a_departure():
    cfg = small_config(**HAZARD)
    scene = _scene(agent_x=45.0)
    maps = hazard_maps(scene, cfg)
    road, agents = maps["hazard_road"][None], maps["hazard_agents"][None]
    candidates = torch.tensor(
        np.stack(
            [
                _straight(6.0),  # ends at 24 m (front at ~28 m): clear of the car at 45 m
                _straight(11.0),  # reaches 44 m at 4 s: into the car, beyond the 32 m BEV window
                _straight(6.0, lateral=2.0),  # a box 2.3 m wide centred on the lane's edge: half of it out
                _straight(6.0, lateral=0.5),  # 0.35 m in: inside
            ]
        ),
        dtype=torch.float32,
    )[None]  # (1, 4, 8, 3)
    collision, off_road = candidate_hazards(candidates, road, agents, cfg)
    assert collision.tolist() == [[0.0, 1.0, 0.0, 0.0]]
    assert off_road.tolist() == [[0.0, 0.0, 1.0, 0.0]]


def test_candidates_outside_the_grid_are_not_judged():
    cfg = small_config(**HAZARD)
    scene = _scene(agent_x=45.0)
    maps = hazard_maps(scene, cfg)
    far = torch.tensor(_straight(11.0, lateral=50.0), dtype=torch.float32)[None, None]  # 50 m left: off the grid
    collision, off_road = candidate_hazards(far, maps["hazard_road"][None], maps["hazard_agents"][None], cfg)
    assert collision.item() == 0.0 and off_road.item() == 0.0


def test_the_target_moves_mass_from_a_hazardous_candidate_to_a_safe_one():
    scene = _scene(agent_x=45.0)
    expert = torch.tensor(_straight(9.5), dtype=torch.float32)[None]  # (1, 8, 3): its front stops short of the car
    # 10.5 m/s reaches the car at 4 s (mean distance 2.25 m to the expert), 8 m/s does not (3.375 m)
    candidates = torch.tensor(np.stack([_straight(10.5), _straight(8.0)]), dtype=torch.float32)[None]
    dist = trajectory_distance(candidates, expert)
    paper = small_config()
    hazard = small_config(**HAZARD)
    targets = hazard_maps(scene, hazard)
    targets = {k: v[None] for k, v in targets.items()}
    plain = torch.softmax(phy_target_logits(candidates, dist, targets, paper), -1)
    with_hazard = torch.softmax(phy_target_logits(candidates, dist, targets, hazard), -1)
    assert plain[0, 0] > plain[0, 1]  # the colliding candidate is nearer the expert
    assert with_hazard[0, 0] < with_hazard[0, 1]
    assert torch.allclose(
        phy_target_logits(candidates, dist, targets, hazard)[0, 0],
        phy_target_logits(candidates, dist, targets, paper)[0, 0] - 3.0,
    )


def test_the_target_builder_names_and_checks_the_hazard_maps():
    scene = _scene(agent_x=45.0)
    plain, hazard = CoPhyTargetBuilder(small_config()), CoPhyTargetBuilder(small_config(**HAZARD))
    assert plain.get_unique_name() == "cophy_target" and hazard.get_unique_name() == "cophy_target_H"
    assert "hazard_road" not in plain.compute_targets(scene)
    targets = hazard.compute_targets(scene)
    assert targets["hazard_agents"].shape[0] == small_config().num_poses
    with pytest.raises(ValueError, match="hazard maps"):
        phy_target_logits(torch.zeros(1, 2, 8, 3), torch.zeros(1, 2), {}, small_config(**HAZARD))
    with pytest.raises(ValueError, match="phy_hazard_weight"):
        small_config(phy_hazard_weight=-1.0)


def test_il_losses_train_the_scores_to_the_hazard_target(batch, world_cfg):
    """L_phy and L_pre with the hazard maps of the batch's scenes: finite, they reach the scores, and they differ
    from the paper's target where a candidate meets a hazard."""
    from cophy_agent.agent import CoPhyAgent
    from cophy_agent.losses import il_losses
    from cophy_agent.synthetic.world import record_to_scene

    from .conftest import agent_sensors

    cfg = small_config(vocab_path=batch["vocab"], wm_candidates=5, **HAZARD)
    maps = [hazard_maps(record_to_scene(r, world_cfg, agent_sensors(cfg)), cfg) for r in batch["records"]]
    targets = {**batch["targets"], **torch.utils.data.default_collate(maps)}
    agent = CoPhyAgent(cfg).train()
    encoded = agent.forward(batch["features"])
    prior = targets["cognitive_prior"].float()
    plan = agent.model.plan(encoded, agent.planner_condition(prior, encoded["cognitive_vector"]))
    losses = il_losses(cfg, agent.model, encoded, plan, targets, prior)
    assert torch.isfinite(losses["loss_phy"]) and torch.isfinite(losses["loss_pre"])
    losses["loss"].backward()
    assert agent.model.pre_score.head[0].weight.grad.abs().sum() > 0
    candidates = plan["candidates"].detach()
    collision, off_road = candidate_hazards(candidates, targets["hazard_road"], targets["hazard_agents"], cfg)
    assert (collision + off_road).sum() > 0  # untrained candidates: some leave the road or meet an agent
    dist = trajectory_distance(candidates.float(), targets["trajectory"].float())
    paper = phy_target_logits(candidates, dist, targets, cfg.replace(phy_hazard_weight=0.0))
    hazard = phy_target_logits(candidates, dist, targets, cfg)
    torch.testing.assert_close(paper - hazard, cfg.phy_hazard_weight * (collision + off_road))
