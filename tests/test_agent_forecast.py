"""Agent foresight (model/agent_forecast.py): detector targets and decoding, motion from two sweeps, the forecast
map, and the imagined collision score reading it."""

from __future__ import annotations

import pytest
import torch

from cophy_agent.config import CoPhyConfig
from cophy_agent.model.agent_forecast import (
    REG_CHANNELS,
    AgentDetector,
    decode_boxes,
    detector_loss,
    detector_targets,
    forecast_occupancy,
    match_velocity,
)
from cophy_agent.rl.rewards import collision_scores


@pytest.fixture(scope="module")
def fcfg() -> CoPhyConfig:
    return CoPhyConfig.tiny(lidar_history_frames=2, agent_forecast=True)


def one_agent_targets(cfg: CoPhyConfig, state, cls: str = "vehicle", batch: int = 1):
    a = cfg.max_agents
    states = torch.zeros(batch, a, 5)
    states[:, 0] = torch.tensor(state)
    labels = torch.zeros(batch, a, dtype=torch.bool)
    labels[:, 0] = True
    classes = torch.zeros(batch, a, dtype=torch.long)
    classes[:, 0] = cfg.bev_class_ids[cls]
    return {"agent_states": states, "agent_labels": labels, "agent_classes": classes}


def face(lidar: torch.Tensor, channel: int, x: float, y0: float, y1: float, cfg: CoPhyConfig) -> None:
    """Mark a line of LiDAR returns at x (metres) from y0 to y1 in one sweep's histogram (B, F, Hl, Wl)."""
    ppm = cfg.lidar_pixels_per_meter
    row = int((x - cfg.lidar_min_x) * ppm)
    lidar[:, channel, row, int((y0 - cfg.lidar_min_y) * ppm) : int((y1 - cfg.lidar_min_y) * ppm)] = 1.0


def test_detector_targets_decode_back_to_the_box(fcfg):
    state = [10.3, -4.6, 0.4, 4.5, 2.0]
    t = detector_targets(one_agent_targets(fcfg, state, "pedestrian"), fcfg, (64, 64))
    channel = fcfg.reward_obstacle_classes.index("pedestrian")
    assert t["mask"][0, 0] and not t["mask"][0, 1:].any()
    assert float(t["heat"][0, channel].max()) == pytest.approx(1.0)
    assert float(t["heat"][0, [i for i in range(3) if i != channel]].max()) == 0.0
    # logits that are the target heat map, regression that is the target at the centre cell
    logits = torch.logit(t["heat"].clamp(1e-4, 1 - 1e-4))
    reg = torch.zeros(1, REG_CHANNELS, 64 * 64)
    reg[0, :, t["cell"][0, 0]] = t["reg"][0, 0]
    boxes = decode_boxes({"agent_heat": logits, "agent_reg": reg.view(1, REG_CHANNELS, 64, 64)}, fcfg)
    assert int(boxes["agent_class_index"][0, 0]) == channel
    assert torch.allclose(boxes["agent_boxes"][0, 0], torch.tensor(state), atol=1e-4)


def test_detector_loss_falls_when_the_detector_fits_one_scene(fcfg):
    torch.manual_seed(0)
    det = AgentDetector(fcfg)
    lidar = torch.zeros(2, 2, 256, 256)
    face(lidar, 0, 7.75, -1.0, 1.0, fcfg)
    targets = one_agent_targets(fcfg, [10.0, 0.0, 0.0, 4.5, 2.0], batch=2)
    opt = torch.optim.Adam(det.parameters(), lr=1e-2)
    first = None
    for _ in range(40):
        loss = detector_loss(det(lidar), targets, fcfg)
        first = float(loss.detach()) if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss) < 0.3 * first


def test_motion_is_the_shift_that_explains_the_previous_sweep(fcfg):
    lidar = torch.zeros(1, 2, 256, 256)
    face(lidar, 0, 7.75, -1.0, 1.0, fcfg)  # the rear face now
    face(lidar, 1, 6.75, -1.0, 1.0, fcfg)  # half a second ago, 1 m behind: 2 m/s forward
    face(lidar, 0, 20.0, 8.0, 12.0, fcfg)  # a wall, in both sweeps
    face(lidar, 1, 20.0, 8.0, 12.0, fcfg)
    boxes = torch.tensor([[[10.0, 0.0, 0.0, 4.5, 2.0], [20.0, 10.0, 1.5708, 4.0, 1.0], [-20.0, -20.0, 0.0, 4.5, 2.0]]])
    v = match_velocity(lidar[:, 0], lidar[:, 1], boxes, fcfg)  # (1, 3, 2)
    assert torch.allclose(v[0, 0], torch.tensor([2.0, 0.0]), atol=1e-4)
    assert torch.allclose(v[0, 1], torch.zeros(2))  # static: no shift explains more than none
    assert torch.allclose(v[0, 2], torch.zeros(2))  # no points: stands still


def test_a_trucks_rear_face_beyond_a_cars_half_length_is_matched(fcfg):
    """A 9 m truck's rear face lies 4.5 m behind its centre: the match window grows with the largest box (a fixed
    7 m window held none of its points and called it standing)."""
    lidar = torch.zeros(1, 2, 256, 256)
    face(lidar, 0, 25.5, -1.0, 1.0, fcfg)  # the rear face now, 4.5 m behind the centre at 30 m
    face(lidar, 1, 19.5, -1.0, 1.0, fcfg)  # half a second ago, 6 m behind: 12 m/s forward
    v = match_velocity(lidar[:, 0], lidar[:, 1], torch.tensor([[[30.0, 0.0, 0.0, 9.0, 2.4]]]), fcfg)
    assert torch.allclose(v[0, 0], torch.tensor([12.0, 0.0]), atol=1e-4)
    # a car in the same batch is matched as before, its points masked to its own box
    face(lidar, 0, 7.75, -1.0, 1.0, fcfg)
    face(lidar, 1, 6.75, -1.0, 1.0, fcfg)
    both = torch.tensor([[[30.0, 0.0, 0.0, 9.0, 2.4], [10.0, 0.0, 0.0, 4.5, 2.0]]])
    v = match_velocity(lidar[:, 0], lidar[:, 1], both, fcfg)
    assert torch.allclose(v[0], torch.tensor([[12.0, 0.0], [2.0, 0.0]]), atol=1e-4)
    # only the kept boxes are matched (the forecast draws no other), each as it is matched among all
    two = torch.cat([lidar, lidar.flip(-1)])  # a second scene: the same returns mirrored, the car at y = 0 too
    v = match_velocity(two[:, 0], two[:, 1], both.expand(2, -1, -1), fcfg, torch.tensor([[True, False], [False, True]]))
    assert torch.allclose(v, torch.tensor([[[12.0, 0.0], [0.0, 0.0]], [[0.0, 0.0], [2.0, 0.0]]]), atol=1e-4)


def test_matching_the_kept_boxes_alone_gives_each_the_velocity_of_matching_them_all(fcfg):
    """``keep``: the kept boxes in two batches (cars, and boxes over 6 m), padded per scene; each gets the velocity
    it gets among every box, the others 0."""
    g = torch.Generator().manual_seed(3)
    lidar = (torch.rand(3, 2, 256, 256, generator=g) > 0.9).float()
    boxes = torch.zeros(3, 12, 5)
    boxes[..., 0] = torch.rand(3, 12, generator=g) * 50 - 25
    boxes[..., 1] = torch.rand(3, 12, generator=g) * 50 - 25
    boxes[..., 2] = torch.rand(3, 12, generator=g) * 6.0
    boxes[..., 3] = torch.tensor([4.5, 9.0, 0.7])[torch.randint(0, 3, (3, 12), generator=g)]
    boxes[..., 4] = 2.0
    keep = torch.rand(3, 12, generator=g) > 0.5
    keep[2] = False  # a scene with no kept box
    every = match_velocity(lidar[:, 0], lidar[:, 1], boxes, fcfg)
    kept = match_velocity(lidar[:, 0], lidar[:, 1], boxes, fcfg, keep)
    assert every[keep].abs().sum() > 0  # the random returns move some boxes
    assert torch.allclose(kept[keep], every[keep], atol=1e-4) and not kept[~keep].any()


def test_a_small_box_moves_across_its_axis_too(fcfg):
    """A pedestrian crossing: its box's axis says little, so a box under 2 m is searched both ways."""
    lidar = torch.zeros(1, 2, 256, 256)
    face(lidar, 0, 15.0, 0.5, 1.0, fcfg)  # now at y = 0.5..1.0
    face(lidar, 1, 15.0, -0.25, 0.25, fcfg)  # 0.75 m to the right half a second ago: 1.5 m/s leftwards
    v = match_velocity(lidar[:, 0], lidar[:, 1], torch.tensor([[[15.0, 0.75, 0.0, 0.7, 0.7]]]), fcfg)
    assert torch.allclose(v[0, 0], torch.tensor([0.0, 1.5]), atol=0.26)


def test_the_forecast_draws_each_box_where_it_will_be(fcfg):
    boxes = torch.tensor([[[10.0, 0.0, 0.0, 4.5, 2.0], [10.0, 8.0, 0.0, 4.5, 2.0]]])
    scores = torch.tensor([[0.9, 0.1]])  # the second under agent_score_threshold
    vehicle = fcfg.reward_obstacle_classes.index("vehicle")
    classes = torch.full((1, 2), vehicle)
    occ = forecast_occupancy(boxes, scores, classes, torch.tensor([[[2.0, 0.0], [0.0, 0.0]]]), fcfg)
    assert occ.shape == (1, fcfg.wm_steps, 3, fcfg.bev_pixel_height, fcfg.bev_pixel_width)
    size = fcfg.bev_pixel_size
    for k, t in enumerate(fcfg.wm_step_times):
        row, col = int((10.0 + 2.0 * t) / size), fcfg.bev_pixel_width // 2
        assert float(occ[0, k, vehicle, row, col]) == pytest.approx(0.9)
        assert float(occ[0, k, vehicle, int(10.0 / size) - 12, col]) == 0.0  # it left where it was
    assert float(occ[0, :, :, :, int((8.0 + 32.0) / size)].max()) == 0.0  # the weak detection draws nothing
    assert float(occ[0, :, [i for i in range(3) if i != vehicle]].max()) == 0.0


def test_imagined_collision_reads_the_forecast(fcfg):
    """A candidate driving into where a forecast agent will be collides in imagination; the same candidate
    without the forecast's agent does not."""
    from cophy_agent.model.cophy import CoPhyModel

    torch.manual_seed(0)
    model = CoPhyModel(fcfg, torch.zeros(fcfg.num_prototypes, fcfg.num_poses, 3)).eval()
    vehicle = fcfg.reward_obstacle_classes.index("vehicle")
    boxes = torch.tensor([[[20.0, 0.0, 0.0, 4.5, 2.0]]])
    occ = forecast_occupancy(boxes, torch.ones(1, 1), torch.full((1, 1), vehicle), torch.zeros(1, 1, 2), fcfg)
    classes = fcfg.num_bev_classes
    probs = torch.zeros(1, 1, fcfg.wm_steps, classes, fcfg.bev_pixel_height, fcfg.bev_pixel_width)
    probs[:, :, :, fcfg.bev_class_ids["road"]] = 1.0
    current = probs[:, 0, 0]
    xs = torch.linspace(2.5, 20.0, fcfg.num_poses)
    straight = torch.stack([xs, torch.zeros_like(xs), torch.zeros_like(xs)], -1)[None, None]  # (1, 1, T, 3)
    seen = model.with_forecast({"agent_forecast": occ, "lidar_feature": torch.zeros(1)}, probs)
    assert float(collision_scores(straight, current, seen, fcfg)[0, 0]) == pytest.approx(1.0)
    assert float(collision_scores(straight, current, probs, fcfg)[0, 0]) == 0.0


def test_agent_forecast_needs_two_sweeps():
    with pytest.raises(ValueError, match="lidar_history_frames >= 2"):
        CoPhyConfig.tiny(lidar_history_frames=1)  # the tiny preset has agent_forecast on
    with pytest.raises(ValueError, match="agent_detector_stride"):
        CoPhyConfig.tiny(agent_forecast=True, lidar_history_frames=2, agent_detector_stride=3)
    with pytest.raises(ValueError, match="agent_long_length"):
        CoPhyConfig.tiny(agent_long_length=0.0)


def test_forecast_recall_and_precision_count_centres_within_the_radius():
    from cophy_agent.eval.imagination import forecast_hits

    pred = torch.tensor([[[10.0, 0.0], [20.0, 5.0], [5.0, 5.0]]])
    keep = torch.tensor([[True, True, False]])  # the third is under the score threshold
    truth = torch.tensor([[[10.5, 0.5], [30.0, 0.0]]])
    labels = torch.tensor([[True, True]])
    agents, found, boxes, right = forecast_hits(pred, keep, truth, labels, 1.5)
    assert (agents, found, boxes, right) == (2.0, 1.0, 2.0, 1.0)


def test_mirroring_moves_the_returns_and_the_box_together(fcfg):
    from cophy_agent.losses import mirrored

    lidar = torch.zeros(2, 2, 256, 256)
    face(lidar, 0, 7.75, 4.0, 6.0, fcfg)  # a car's rear face left of the ego (y = 4..6 m)
    boxes = one_agent_targets(fcfg, [10.0, 5.0, 0.3, 4.5, 2.0], batch=2)
    flipped, moved = mirrored(lidar, boxes, torch.tensor([True, False]))
    cols = torch.nonzero(flipped[0, 0].sum(0)).flatten()
    ys = fcfg.lidar_min_y + (cols.float() + 0.5) / fcfg.lidar_pixels_per_meter
    assert float(ys.min()) > -6.0 and float(ys.max()) < -4.0  # the returns now right of the ego
    assert moved["agent_states"][0, 0].tolist() == pytest.approx([10.0, -5.0, -0.3, 4.5, 2.0])
    assert torch.equal(flipped[1], lidar[1]) and moved["agent_states"][1, 0].tolist() == pytest.approx(
        [10.0, 5.0, 0.3, 4.5, 2.0]
    )
