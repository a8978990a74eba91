"""The decoder skip's motion (``decoder_skip_motion``): its target, the forward splat, the model's use of it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cophy_agent.config import CoPhyConfig
from cophy_agent.data.motion_target import TRACKED, UNTRACKED, AgentMotionTargetBuilder
from cophy_agent.data.targets import cophy_target_builders
from cophy_agent.geometry import local_to_global
from cophy_agent.losses import motion_loss
from cophy_agent.model.cophy import CoPhyModel
from cophy_agent.model.decoder import imagined_skips
from cophy_agent.model.motion import SkipMotion, forward_splat

from .conftest import make_scene, small_config

EGO = np.array([100.0, 50.0, np.pi / 2])
CFG = CoPhyConfig(decoder_lidar_skip=True, lidar_history_frames=2, decoder_skip_motion=True)


def _cell(x, y, cfg=CFG):
    """Motion-grid (row, col) of ego-frame point (x, y)."""
    s = cfg.motion_cell_size
    return int(np.floor((x - cfg.lidar_min_x) / s)), int(np.floor((y - cfg.lidar_min_y) / s))


def _scene(agent_local, names, step=2.5, n=14, current=3):
    """The ego drives straight ``step`` m per frame; ``agent_local(f)`` gives frame f's boxes (N, 7) in the
    *current* ego frame (moved here into frame f's ego frame, as NAVSIM stores them)."""
    ego_local = np.array([[(f - current) * step, 0.0, 0.0] for f in range(n)])
    poses = local_to_global(ego_local, EGO)
    boxes, frame_names = [], []
    for f in range(n):
        local = np.asarray(agent_local(f), dtype=np.float64).reshape(-1, 7)
        moved = local.copy()
        if len(local):
            glob = local_to_global(local[:, [0, 1, 6]], EGO)
            back = (
                np.asarray([[np.cos(poses[f, 2]), np.sin(poses[f, 2])], [-np.sin(poses[f, 2]), np.cos(poses[f, 2])]])
                @ (glob[:, :2] - poses[f, :2]).T
            )
            moved[:, 0], moved[:, 1], moved[:, 6] = back[0], back[1], glob[:, 2] - poses[f, 2]
        boxes.append(moved)
        frame_names.append(names(f))
    return make_scene(poses, boxes, frame_names)


def test_cells_of_a_moving_vehicle_move_with_it_and_the_rest_stays():
    # a 4.5 x 2 m vehicle 10 m ahead, 4 m left, driving forward at 5 m/s (2.5 m a frame) in the current frame
    def agents(f):
        return [[10.0 + 2.5 * (f - 3), 4.0, 0.0, 4.5, 2.0, 1.5, 0.0]]

    t = AgentMotionTargetBuilder(CFG).compute_targets(_scene(agents, lambda f: ["vehicle"]))
    disp, cells = t["agent_displacement"].numpy(), t["agent_motion_cells"].numpy()
    rows, cols = CFG.motion_grid_hw
    assert disp.shape == (CFG.wm_steps, 2, rows, cols) and cells.shape == (CFG.wm_steps, rows, cols)
    r, c = _cell(10.0, 4.0)
    assert (cells[:, r, c] == TRACKED).all()
    np.testing.assert_allclose(disp[:, :, r, c], [[10.0, 0.0], [20.0, 0.0]], atol=1e-4)  # 2 s and 4 s
    far = _cell(-20.0, -20.0)
    assert cells[0][far] == 0 and not disp[:, :, far[0], far[1]].any()
    # the 1 m cells the 4.5 x 2 m box touches (6 x 3 here), no more
    assert 9 <= (cells[0] == TRACKED).sum() <= 21


def test_a_turning_agent_moves_its_cells_rigidly_and_a_vanished_one_is_untracked():
    # agent 0 turns 90 degrees about its own centre by 2 s; agent 1 (a pedestrian) is gone after now
    def agents(f):
        out = [[-8.0, -6.0, 0.0, 4.0, 2.0, 1.5, 0.0 if f <= 3 else np.pi / 2]]
        if f <= 3:
            out.append([12.0, -10.0, 0.0, 0.8, 0.8, 1.7, 0.0])
        return out

    names = lambda f: ["vehicle"] + (["pedestrian"] if f <= 3 else [])  # noqa: E731
    t = AgentMotionTargetBuilder(CFG).compute_targets(_scene(agents, names))
    disp, cells = t["agent_displacement"].numpy(), t["agent_motion_cells"].numpy()
    r, c = _cell(-6.5, -6.0)  # 1.5 m ahead of the centre -> 1.5 m to its left after the turn
    centre_x = CFG.lidar_min_x + (r + 0.5) * CFG.motion_cell_size
    centre_y = CFG.lidar_min_y + (c + 0.5) * CFG.motion_cell_size
    rel = np.array([centre_x + 8.0, centre_y + 6.0])
    expected = np.array([-8.0 - rel[1], -6.0 + rel[0]]) - np.array([centre_x, centre_y])
    np.testing.assert_allclose(disp[0, :, r, c], expected, atol=1e-4)
    pr, pc = _cell(12.0, -10.0)  # a pedestrian smaller than a cell still owns its centre's cell
    assert (cells[:, pr, pc] == UNTRACKED).all()


def test_target_builders_follow_the_switch():
    names = [b.get_unique_name() for b in cophy_target_builders(CFG)]
    assert names == ["cophy_target", "cophy_motion_target"]
    assert [b.get_unique_name() for b in cophy_target_builders(CoPhyConfig())] == ["cophy_target"]


def test_forward_splat_moves_cells_sums_where_they_meet_and_drops_what_leaves():
    feats = torch.zeros(1, 2, 6, 5)
    feats[0, :, 1, 1] = torch.tensor([1.0, 2.0])
    feats[0, :, 3, 1] = torch.tensor([10.0, 20.0])
    disp = torch.zeros(1, 2, 2, 6, 5)  # K = 2
    disp[0, 0, :, 1, 1] = torch.tensor([2.0, 3.0])  # step 1: (1, 1) -> (3, 4) at 1 m cells
    disp[0, 0, :, 3, 1] = torch.tensor([0.0, 3.0])  # step 1: (3, 1) -> (3, 4): the two meet
    disp[0, 1, :, 1, 1] = torch.tensor([9.0, 0.0])  # step 2: off the grid
    out = forward_splat(feats, disp, cell_size=1.0)
    assert out.shape == (1, 2, 2, 6, 5)
    torch.testing.assert_close(out[0, 0, :, 3, 4], torch.tensor([11.0, 22.0]))
    assert out[0, 0].abs().sum() == 33.0  # nothing else
    torch.testing.assert_close(out[0, 1, :, 3, 1], torch.tensor([10.0, 20.0]))  # stayed
    assert out[0, 1].abs().sum() == 30.0  # the other left the grid


def test_motion_switch_needs_the_skip_and_two_sweeps():
    with pytest.raises(ValueError, match="decoder_lidar_skip"):
        CoPhyConfig(decoder_skip_motion=True, lidar_history_frames=2)
    with pytest.raises(ValueError, match="lidar_history_frames >= 2"):
        CoPhyConfig(decoder_skip_motion=True, decoder_lidar_skip=True)


def _model(cfg):
    g = torch.Generator().manual_seed(0)
    protos = torch.cumsum(torch.rand(cfg.num_prototypes, cfg.num_poses, 3, generator=g), dim=1)
    return CoPhyModel(cfg, protos)


def test_imagined_maps_read_the_skip_moved_by_the_motion_head():
    cfg = small_config(decoder_lidar_skip=True, lidar_history_frames=2, decoder_skip_motion=True)
    model = _model(cfg).eval()
    head = model.decoder.motion.head[-1]
    with torch.no_grad():  # every cell moves at 4 m/s in x: 8 m by t_1 = 2 s, 16 m by t_2
        head.bias[0] = 0.4  # x 10 m/s
    lidar = torch.zeros(1, 2, 256, 256)
    lidar[0, :, 140:148, 100:108] = 1.0  # an obstacle at x = 3..5 m
    feats = {"lidar_feature": lidar, "status_feature": torch.zeros(1, 8)}
    out = model.decoder.skip_features(feats)
    skip = out["bev_skip"]  # (1, 1 + K, c, 32, 64)
    assert skip.shape[:2] == (1, 1 + cfg.wm_steps) and out["agent_motion"].shape[1:3] == (cfg.wm_steps, 2)
    torch.testing.assert_close(skip[0, 1, :, 8:24], skip[0, 0, :, 0:16])  # 8 cells forward at t_1
    torch.testing.assert_close(skip[0, 2, :, 16:32], skip[0, 0, :, 0:16])  # 16 cells at t_2
    torch.testing.assert_close(imagined_skips(skip, cfg.wm_steps), skip[:, 1:])


def test_motion_loss_trains_the_head_and_skips_untracked_cells():
    cfg = small_config(decoder_lidar_skip=True, lidar_history_frames=2, decoder_skip_motion=True)
    rows, cols = cfg.motion_grid_hw
    motion = torch.zeros(1, cfg.wm_steps, 2, rows, cols, requires_grad=True)
    target = torch.zeros(1, cfg.wm_steps, 2, rows, cols)
    cells = torch.zeros(1, cfg.wm_steps, rows, cols, dtype=torch.uint8)
    target[0, :, 0, 5, 5] = 4.0
    cells[0, :, 5, 5] = TRACKED
    target[0, :, 0, 9, 9] = 100.0  # unknown: must not count
    cells[0, :, 9, 9] = UNTRACKED
    loss = motion_loss(motion, {"agent_displacement": target, "agent_motion_cells": cells}, cfg)
    background = rows * cols - 2
    expected = cfg.motion_agent_weight * 3.5 / (background + cfg.motion_agent_weight)  # smooth-L1(4) = 3.5
    assert float(loss.detach()) == pytest.approx(expected, rel=1e-5)
    loss.backward()
    assert motion.grad[0, 0, 0, 5, 5] < 0 and motion.grad[0, 0, 0, 9, 9] == 0
    with pytest.raises(KeyError, match="AgentMotionTargetBuilder"):
        motion_loss(motion, {}, cfg)


def test_block_matching_finds_a_moved_blob_and_leaves_a_static_one():
    cfg = small_config(decoder_lidar_skip=True, lidar_history_frames=2, decoder_skip_motion=True)
    motion = SkipMotion(cfg)
    lidar = torch.zeros(1, 2, 256, 256)
    # a 4 x 2 m car (16 x 8 pixels) whose points were 3 m further back one sweep (0.5 s) ago: 6 m/s forward
    lidar[0, 0, 160:176, 40:48] = 0.2
    lidar[0, 1, 148:164, 40:48] = 0.2
    # a wall present in both sweeps
    lidar[0, :, 60:64, 120:200] = 0.2
    match = motion.matched_velocity(lidar, 64, 64)  # (1, 4, 64, 64)
    car, wall = (slice(40, 44), slice(10, 12)), (slice(15, 16), slice(30, 50))
    front = (slice(41, 44), slice(10, 12))  # the rear row also matches a shorter move: block matching's aperture
    torch.testing.assert_close(match[0, 0][front], torch.full((3, 2), 6.0))
    assert ((match[0, 0][car] >= 4.0) & (match[0, 0][car] <= 6.0)).all()
    assert match[0, 1][car].abs().max() == 0
    assert match[0, :2][(slice(None), *wall)].abs().max() == 0 and (match[0, 3][wall] == 1).all()
    assert match[0, :, 0:10, 0:10].abs().max() == 0  # empty cells: nothing
    # the head starts at the match: 6 m/s for 2 s and 4 s
    disp = motion(torch.zeros(1, cfg.decoder_skip_channels, 64, 64), lidar, torch.zeros(1, 8))
    torch.testing.assert_close(disp[0, :, 0, 41, 10], torch.tensor([12.0, 24.0]))
