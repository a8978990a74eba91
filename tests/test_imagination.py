"""World-model foresight metrics on hand-built maps: the collision score of a footprint over a drawn vehicle,
AUROC of perfect / random / inverted scorers, within-scene Spearman, IoU counts, and the metrics end to end."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cophy_agent.eval.imagination import (
    auroc,
    class_iou_counts,
    collision_scores,
    imagination_markdown,
    logged_forecast,
    offroad_scores,
    within_scene_auroc,
    within_scene_spearman,
)
from cophy_agent.losses import world_model_targets
from cophy_agent.rl.rewards import one_hot_maps

from .conftest import make_scene
from .test_rl import CFG, IDS, _road_map, _straight


def _probs(sem: torch.Tensor) -> torch.Tensor:
    return one_hot_maps(sem, CFG)  # (C, H, W)


def test_footprint_over_a_drawn_vehicle_is_a_collision_and_a_clear_lane_is_not():
    sem = _road_map(vehicle_x=14.0)
    current = _probs(_road_map())[None]  # nothing in front now
    future = _probs(sem)[None, None, None].expand(1, 1, CFG.wm_steps, -1, -1, -1)  # (B, S, K, C, H, W)
    hits = collision_scores(_straight(5.0), current, future, CFG)  # reaches x = 20 m through the vehicle
    assert hits.shape == (1, 1) and hits.item() == pytest.approx(1.0)
    beside = _straight(5.0)
    beside[..., 1] = 4.0  # the same speed, one lane to the left all along
    beside = collision_scores(beside, current, future, CFG)
    still = collision_scores(torch.zeros(1, 1, CFG.num_poses, 3), current, future, CFG)
    assert still.item() == 0.0
    assert beside.item() == 0.0
    # a half-certain vehicle gives a half score: the score is the probability, not a thresholded flag
    soft = 0.5 * future + 0.5 * _probs(_road_map())[None, None, None]
    assert collision_scores(_straight(5.0), current, soft, CFG).item() == pytest.approx(0.5)


def test_offroad_score_is_high_off_the_road_and_zero_on_it():
    current = _probs(_road_map(half_width=3.0))[None]
    on_road = offroad_scores(_straight(5.0), current, CFG)
    off_road = offroad_scores(_straight(5.0, lateral=8.0), current, CFG)
    assert on_road.item() == 0.0 and off_road.item() == 1.0


def test_auroc_of_a_perfect_a_random_and_an_inverted_scorer():
    rng = np.random.default_rng(0)
    labels = rng.random(4000) < 0.2
    assert auroc(labels, labels + 0.1 * rng.random(4000)) == 1.0
    assert auroc(labels, rng.random(4000)) == pytest.approx(0.5, abs=0.03)
    assert auroc(labels, -labels.astype(float)) == 0.0
    assert np.isnan(auroc(np.zeros(10, bool), rng.random(10)))  # one class only: undefined, not 0.5


def test_within_scene_metrics_skip_scenes_that_cannot_rank():
    labels = np.array([[1, 0, 0, 1], [0, 0, 0, 0], [1, 0, 1, 0]], dtype=bool)
    scores = np.array([[0.9, 0.1, 0.2, 0.8], [0.5, 0.1, 0.2, 0.3], [0.1, 0.9, 0.2, 0.8]])
    out = within_scene_auroc(labels, scores)
    assert out["scenes"] == 2 and out["mean"] == pytest.approx((1.0 + 0.0) / 2)
    im = np.array([[1.0, 2.0, 3.0], [1.0, 1.0, 1.0], [3.0, 2.0, 1.0]])
    gt = np.array([[0.1, 0.5, 0.9], [0.1, 0.2, 0.3], [0.1, 0.5, 0.9]])
    sp = within_scene_spearman(im, gt)
    assert sp["scenes"] == 2 and sp["mean"] == pytest.approx(0.0)  # +1 and -1; the constant row is skipped


def test_class_iou_counts():
    pred = torch.tensor([[1, 1, 0], [0, 5, 5]])
    target = torch.tensor([[1, 0, 0], [0, 5, 0]])
    np.testing.assert_array_equal(class_iou_counts(pred, target, 1), [1.0, 2.0])
    np.testing.assert_array_equal(class_iou_counts(pred, target, 5), [1.0, 2.0])
    np.testing.assert_array_equal(class_iou_counts(pred, target, 4), [0.0, 0.0])


def test_wm_target_keeps_an_obstacle_under_the_ego_box():
    """M_k^j draws candidate j's ego box, but not over another agent: a colliding candidate's target shows the
    vehicle under its footprint, so the world model can learn to imagine the collision."""
    sem = _road_map(vehicle_x=8.0)  # vehicle rows x in [8, 12) m, |y| < 1 m
    future = sem[None, None].repeat(1, CFG.wm_steps, 1, 1)  # (1, K, H, W)
    cand = _straight(5.0)[0]  # (1, T, 3): at 2 s the rear axle is at x = 10 m, inside the vehicle
    target = world_model_targets(future, cand, CFG)
    step0 = target[0, 0]
    vehicle = sem == IDS["vehicle"]
    assert (step0[vehicle] == IDS["vehicle"]).all()  # the vehicle survives
    assert (step0 == IDS["ego"]).any()  # the rest of the footprint is ego
    # and the reward of the drawn target still sees the collision
    probs = one_hot_maps(target, CFG)[:, None]  # (1, 1, K, C, H, W)
    current = one_hot_maps(_road_map(), CFG)[None]
    assert collision_scores(_straight(5.0), current, probs, CFG).item() == 1.0


def test_imagination_metrics_end_to_end_and_markdown(batch):
    """On a tiny untrained CoPhy over 8 scenes: every metric is present and in range, and the markdown renders."""
    from cophy_agent.agent import CoPhyAgent
    from cophy_agent.eval.imagination import imagination_metrics

    from .conftest import small_config

    torch.manual_seed(0)
    cfg = small_config(vocab_path=batch["vocab"])
    agent = CoPhyAgent(cfg)
    n = batch["features"]["status_feature"].shape[0]
    dataset = [
        ({k: v[i] for k, v in batch["features"].items()}, {k: v[i] for k, v in batch["targets"].items()})
        for i in range(n)
    ]
    out = imagination_metrics(agent, dataset, candidates_per_scene=4, batch_size=3)
    assert out["scenes"] == n and out["candidates_per_scene"] == 4
    for group in ("selected", "random"):
        for values in out["iou"][group].values():
            assert len(values) == cfg.wm_steps and all(np.isnan(v) or 0.0 <= v <= 1.0 for v in values)
    for key in ("collision", "offroad"):
        assert 0.0 <= out[key]["gt_rate"] <= 1.0 and 0.0 <= out[key]["imagined_rate"] <= 1.0
    text = imagination_markdown(out)
    assert "imagined collision vs GT NC = 0" in text and "Spearman" in text
    assert "collision_boxes" not in out and "logged boxes" not in text  # no scenes given
    with pytest.raises(ValueError, match="reads each scene's logged boxes by token"):
        imagination_metrics(agent, dataset, candidates_per_scene=4, scene_loader=object())  # a list has no tokens


def test_logged_forecast_moves_the_agents_in_the_lidar_window_at_their_logged_velocity():
    poses = np.array([[5.0 * f, 0.0, 0.0] for f in range(14)])
    boxes = [
        np.array(
            [
                [10.0, 3.0, 0.8, 4.5, 2.0, 1.6, 0.0],
                [20.0, -5.0, 0.4, 0.5, 0.5, 0.8, 0.0],
                [34.0, 0.0, 0.9, 0.6, 0.6, 1.8, 0.0],
            ]
        )
    ] * 14
    names = [["vehicle", "traffic_cone", "pedestrian"]] * 14  # the pedestrian is beyond the 32 m LiDAR window
    scene = make_scene(poses, boxes, names)
    scene.frames[3].annotations.velocity_3d = np.array([[5.0, 0.0, 0.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    occ = logged_forecast([scene], CFG)  # (1, K, C_obs, H, W) at 2 s and 4 s
    vehicle, static, pedestrian = (
        CFG.reward_obstacle_classes.index(c) for c in ("vehicle", "static_object", "pedestrian")
    )

    def at(x, y):  # BEV pixel of an ego-frame point
        return int(x / CFG.bev_pixel_size), int(y / CFG.bev_pixel_size + CFG.bev_pixel_width / 2)

    assert occ.shape == (1, CFG.wm_steps, 3, CFG.bev_pixel_height, CFG.bev_pixel_width)
    assert occ[0, 0, vehicle][at(20.0, 3.0)] == 1.0 and occ[0, 0, vehicle][at(10.0, 3.0)] == 0.0  # 10 m on at 2 s
    assert occ[0, 1, vehicle][at(30.0, 3.0)] == 1.0  # 20 m on at 4 s
    assert occ[0, :, static][:, at(20.0, -5.0)[0], at(20.0, -5.0)[1]].tolist() == [1.0, 1.0]  # the cone stays
    assert occ[0, :, pedestrian].sum() == 0  # not in the LiDAR window now: not drawn, though it walks into view


def test_forecast_counts_report_the_long_agents_apart():
    """The last row of ``forecast_counts`` counts the detections now against the agents of at least
    ``agent_long_length`` alone: one truck found, one missed; the car found does not count there."""
    from cophy_agent.eval.imagination import forecast_counts, summarize

    k = CFG.wm_steps
    boxes = torch.tensor([[[10.0, 0.0, 0.0, 8.5, 2.5], [20.0, 5.0, 0.0, 4.5, 2.0], [25.0, -8.0, 0.0, 4.5, 2.0]]])
    encoded = {
        "agent_boxes": boxes,  # (1, M, 5)
        "agent_scores": torch.tensor([[0.9, 0.8, 0.1]]),  # the third is under the threshold
        "agent_velocity": torch.zeros(1, 3, 2),
    }
    states = torch.tensor([[[10.5, 0.5, 0.0, 9.0, 2.5], [20.0, 5.0, 0.0, 4.5, 2.0], [25.0, -8.0, 0.0, 10.0, 2.5]]])
    targets = {
        "agent_states": states,  # (1, A, 5): the truck found, the car found, a truck detected under the threshold
        "agent_labels": torch.ones(1, 3, dtype=torch.bool),
        "future_agent_states": states[:, None].expand(1, k, 3, 5),
        "future_agent_labels": torch.ones(1, k, 3, dtype=torch.bool),
    }
    hits = forecast_counts(encoded, targets, CFG)
    assert hits.shape == (k + 2, 4)
    assert tuple(hits[0]) == (3.0, 2.0, 2.0, 2.0)  # every agent now: two of three found, both kept boxes right
    assert tuple(hits[-1][:2]) == (2.0, 1.0)  # the long agents: one of the two trucks found
    arrays = {key: np.zeros((1, 2)) for key in ("coll_score", "coll_gt", "off_score", "off_gt", "phy_im", "phy_gt")}
    arrays["phy_im"], arrays["phy_gt"] = np.array([[0.1, 0.9]]), np.array([[0.2, 0.8]])
    forecast = summarize(arrays, {}, hits, CFG)["forecast"]
    assert forecast["long_agents"] == {"min_length_m": CFG.agent_long_length, "count": 2, "recall_now": 0.5}
    assert len(forecast["recall"]) == k + 1 and forecast["recall"][0] == pytest.approx(2 / 3)
    text = imagination_markdown({**summarize(arrays, {}, hits, CFG), "scenes": 1, "candidates_per_scene": 2})
    assert "agents of 7 m or longer, now: recall 0.50 (2)" in text
