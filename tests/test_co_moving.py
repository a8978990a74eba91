"""The co-moving check of a command (``command_co_moving``, model/co_moving.py): a command may not put the ego,
relative to the plain choice, on LiDAR returns that moved forward between the last two sweeps."""

from __future__ import annotations

import pytest
import torch

from cophy_agent.config import CoPhyConfig
from cophy_agent.model.co_moving import cluster_speeds, co_moving_clear, forward_gaps, moving_returns, with_bodies

from .conftest import plans_under, small_config


def draw(hist: torch.Tensor, cfg: CoPhyConfig, x0: float, x1: float, y: float, value: float = 1.0) -> None:
    """Returns along a line from (x0, y) to (x1, y) in a LiDAR histogram (H, W) (rows along x from lidar_min_x)."""
    ppm = cfg.lidar_pixels_per_meter
    col = int((y - cfg.lidar_min_y) * ppm)
    hist[int((x0 - cfg.lidar_min_x) * ppm) : int((x1 - cfg.lidar_min_x) * ppm), col] = value


def sweeps(cfg: CoPhyConfig, rear: float = -4.0, front: float = 4.0, y: float = -2.5, moved: float = 6.0):
    """(1, 2, H, W): a truck's near face alongside on the right (by default y = -2.5 m, x from -4 to 4 m now, 6 m
    further back in the previous sweep: 12 m/s, near the plans' 10 m/s) and a wall on the left (y = 3.5 m) in both
    sweeps."""
    lidar = torch.zeros(1, 2, *cfg.lidar_hw)
    draw(lidar[0, 0], cfg, rear, front, y)
    draw(lidar[0, 1], cfg, rear - moved, front - moved, y)
    for sweep in (0, 1):
        draw(lidar[0, sweep], cfg, -20.0, 20.0, 3.5)
    return lidar


def plan(cfg: CoPhyConfig, lateral: float = 0.0, start: float = 0.0, speed: float = 10.0) -> torch.Tensor:
    """A plan (T, 3) at ``speed`` m/s that moves ``lateral`` m sideways between ``start`` s and 2 s after it."""
    t = torch.arange(1, cfg.num_poses + 1) * cfg.interval_length
    y = lateral * ((t - start) / 2.0).clamp(0.0, 1.0)
    return torch.stack([speed * t, y, torch.zeros_like(t)], dim=-1)


def test_moving_returns_keep_what_moved_forward_and_drop_what_the_previous_sweep_has_at_the_same_place():
    cfg = CoPhyConfig.tiny()
    moving = moving_returns(sweeps(cfg), cfg)[0]  # (H, W)
    ppm = cfg.lidar_pixels_per_meter
    row = lambda x: int((x - cfg.lidar_min_x) * ppm)  # noqa: E731
    col = lambda y: int((y - cfg.lidar_min_y) * ppm)  # noqa: E731
    assert moving[:, col(3.5)].sum() == 0  # the wall: in both sweeps
    assert moving[row(2.0), col(-2.5)] == 1.0  # the truck's front: no return within 0.75 m before
    assert moving[row(-2.0) + 1, col(-2.5)] == 0  # its back: the previous sweep's front is within 0.75 m
    # an oncoming car (its previous returns 6 m ahead of the current ones) does not go the ego's way
    lidar = sweeps(cfg)
    draw(lidar[0, 0], cfg, 10.0, 14.0, -6.0)
    draw(lidar[0, 1], cfg, 16.0, 20.0, -6.0)
    assert moving_returns(lidar, cfg)[0, :, col(-6.0)].sum() == 0
    assert torch.equal(moving_returns(lidar, cfg)[0, :, col(-2.5)], moving[:, col(-2.5)])
    with pytest.raises(ValueError, match="lidar_history_frames >= 2"):
        moving_returns(sweeps(cfg)[:, :1], cfg)


def test_a_candidate_is_blocked_only_where_it_moves_onto_moving_returns_relative_to_the_reference_in_time():
    cfg = CoPhyConfig.tiny(command_co_moving_pace="reference")  # the traffic at the reference's pace alone
    reference = plan(cfg)[None, None]  # (1, 1, T, 3)
    candidates = torch.stack(
        [
            plan(cfg),  # the reference itself: nothing moves relative to the traffic
            plan(cfg, -3.5),  # a lane change to the right, into the truck that keeps pace
            plan(cfg, 3.5),  # to the left, onto the wall: static, the imagined maps' business
            plan(cfg, -3.5, start=3.0),  # to the right, but only after the 3 s horizon
            plan(cfg, -3.5) + torch.tensor([8.0, 0.0, 0.0]),  # to the right, 8 m ahead of the truck's front
        ]
    )[None]  # (1, 5, T, 3)
    clear = co_moving_clear(candidates, reference, sweeps(cfg), cfg)
    assert clear.tolist() == [[True, False, True, True, True]]
    longer = co_moving_clear(candidates, reference, sweeps(cfg), cfg.replace(command_co_moving_horizon=4.0))
    assert longer.tolist() == [[True, False, True, False, True]]
    # a truck 0.5 m further back than now in the previous sweep is standing still at this tolerance
    still = sweeps(cfg)
    still[0, 1, :, int((-2.5 - cfg.lidar_min_y) * cfg.lidar_pixels_per_meter)] = 0
    draw(still[0, 1], cfg, -4.5, 3.5, -2.5)
    assert co_moving_clear(candidates, reference, still, cfg).all()


def slower_truck(cfg: CoPhyConfig) -> torch.Tensor:
    """(1, 2, H, W): a 9 m truck's near face on the right (y = -3.5 m, x from -6 to 3 m now) that drove 5 m since the
    previous sweep (10 m/s), and the wall of ``sweeps``."""
    return sweeps(cfg, rear=-6.0, front=3.0, y=-3.5, moved=5.0)


def test_a_moving_cluster_keeps_the_speed_of_its_front_and_carries_its_body_behind_it():
    cfg = CoPhyConfig.tiny()
    lidar = slower_truck(cfg)
    gaps = forward_gaps(lidar, cfg)[0]  # (H, W) m
    ppm = cfg.lidar_pixels_per_meter
    row = lambda x: int((x - cfg.lidar_min_x) * ppm)  # noqa: E731
    col = int((-3.5 - cfg.lidar_min_y) * ppm)
    assert gaps[row(2.9), col] == pytest.approx(5.0, abs=0.3)  # the front: the previous front 5 m back
    assert 0 < gaps[row(-1.0), col] < 1.5  # just ahead of the previous front: a short gap
    assert gaps[row(-3.0), col] == 0 and gaps[:, int((3.5 - cfg.lidar_min_y) * ppm)].sum() == 0  # body, wall
    speed = cluster_speeds(forward_gaps(lidar, cfg), cfg)[0]
    moved = gaps > 0
    assert torch.allclose(speed[moved], torch.full_like(speed[moved], float(gaps.max()) / cfg.interval_length))
    bodies, body_speed = with_bodies(moving_returns(lidar, cfg), speed[None], lidar[:, 0], cfg)
    assert bodies[0, row(-5.9), col] == 1.0 and body_speed[0, row(-5.9), col] == speed[moved].max()  # the rear
    assert bodies[0, :, int((3.5 - cfg.lidar_min_y) * ppm)].sum() == 0  # the wall stays where it is
    front_only = cfg.replace(command_co_moving_length=0.0)
    alone, _ = with_bodies(moving_returns(lidar, cfg), speed[None], lidar[:, 0], front_only)
    assert alone[0, row(-5.9), col] == 0


def test_measured_pace_sees_a_slower_truck_that_a_slowing_lane_change_falls_back_onto():
    """The reference drives at 14 m/s; the truck behind on the right at 10 m/s does not keep that pace.  A right lane
    change at 6 m/s meets it after 2 s (the truck's body passes the ego's lane); relative to the reference the
    candidate falls back past the truck's place before it is in its lane, so only the measured pace sees it."""
    cfg = CoPhyConfig.tiny()
    reference = plan(cfg, speed=14.0)[None, None]  # (1, 1, T, 3)
    candidates = torch.stack(
        [plan(cfg, -3.5, start=0.5, speed=6.0), plan(cfg, -3.5, speed=18.0), plan(cfg, speed=6.0)]
    )[None]  # (1, 3, T, 3): slow into the truck's lane, fast ahead of it, slow in the ego's own lane
    lidar = slower_truck(cfg)
    clear = {p: co_moving_clear(candidates, reference, lidar, cfg.replace(command_co_moving_pace=p)) for p in PACES}
    assert clear["reference"].tolist() == [[True, True, True]]
    assert clear["measured"].tolist() == [[False, True, True]]
    assert clear["both"].tolist() == [[False, True, True]]
    front_only = cfg.replace(command_co_moving_pace="measured", command_co_moving_length=0.0)
    assert co_moving_clear(candidates, reference, lidar, front_only).all()  # the truck's front is past by then
    # the truck alongside of ``sweeps`` (12 m/s) keeps near the 10 m/s reference: every pace blocks the lane change
    keeping = torch.stack([plan(cfg), plan(cfg, -3.5)])[None]
    for p in PACES:
        check = cfg.replace(command_co_moving_pace=p)
        assert co_moving_clear(keeping, plan(cfg)[None, None], sweeps(cfg), check).tolist() == [[True, False]]


PACES = ("reference", "measured", "both")


def test_a_commanded_plan_takes_a_candidate_clear_of_the_traffic_alongside(batch):
    """The command's plan holds the plain choice moved 3.5 m to the right (even candidates, an even one first by
    s_co and s_phy) or left as it is (odd ones), everything imagined safe (the thresholds and the margin at their
    most), a truck keeping pace on the right: without
    the co-moving check the command takes a candidate into the truck, with it one that stays."""
    from cophy_agent.agent import CoPhyAgent

    torch.manual_seed(0)
    cfg = small_config(vocab_path=batch["vocab"], safety_top_k=4, command_top_k=3)
    agent = CoPhyAgent(cfg).eval()
    features = {k: v[:2] for k, v in batch["features"].items()}
    model = agent.model
    lidar = sweeps(agent.config).repeat(2, 1, 1, 1)  # (2, 2, H, W)
    real_plan, real_encode = model.plan, model.encode
    with torch.no_grad():
        plain = agent(features)

    def encode(f):  # the hand-built two sweeps in place of the batch's one
        return {**real_encode(f), "lidar_feature": lidar}

    def commanded(encoded, c, keep=None, command=False):
        out = real_plan(encoded, c, keep, command)
        if command:
            n = out["candidates"].shape[1]
            right = torch.where(torch.arange(n) % 2 == 0, -3.5, 0.0)[None, :, None]  # (1, N, 1)
            moved = plain["trajectory"][:, None].repeat(1, n, 1, 1)  # (B, N, T, 3)
            moved[..., 1] = moved[..., 1] + right * torch.linspace(0.25, 1.0, moved.shape[2])
            rank = torch.linspace(1.0, 0.0, n)[None].repeat(moved.shape[0], 1)  # candidate 0 (even) first
            out = {**out, "candidates": moved, "s_co": rank, "s_phy": rank.softmax(dim=1)}
        return out

    base = cfg.replace(
        safety_collision_threshold=1.0, safety_offroad_threshold=1.0, command_safety_margin=1.0, lidar_history_frames=2
    )  # everything imagined safe
    configs = {on: base.replace(command_co_moving=on) for on in (False, True)}
    chosen = plans_under(agent, features, "change lanes to the right", configs, plan=commanded, encode=encode)
    assert not chosen[False]["command_declined"].any() and (chosen[False]["selected_index"] == 0).all()
    assert not chosen[True]["command_declined"].any() and (chosen[True]["selected_index"] % 2 == 1).all()


def test_co_moving_fields_are_checked():
    with pytest.raises(ValueError, match="command_co_moving_horizon"):
        CoPhyConfig.tiny(command_co_moving_horizon=0.0)
    with pytest.raises(ValueError, match="command_co_moving_tolerance"):
        CoPhyConfig.tiny(command_co_moving_tolerance=-1.0)
    with pytest.raises(ValueError, match="command_co_moving_pace"):
        CoPhyConfig.tiny(command_co_moving_pace="guessed")
    with pytest.raises(ValueError, match="command_co_moving_length"):
        CoPhyConfig.tiny(command_co_moving_length=-1.0)
    with pytest.raises(ValueError, match="command_co_moving_min_value"):
        CoPhyConfig.tiny(command_co_moving_min_value=0.0)
    with pytest.raises(ValueError, match="use_lidar"):
        CoPhyConfig.tiny(method="paper", command_co_moving=True, use_lidar=False)
    with pytest.raises(ValueError, match="lidar_history_frames >= 2"):
        CoPhyConfig.tiny(method="paper", command_co_moving=True)
