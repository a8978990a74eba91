"""The failure census (eval/failures.py) on hand-built scenes: what a plan hits, where, which candidates are safe."""

from __future__ import annotations

import numpy as np
from shapely.geometry import Polygon, box

from cophy_agent.config import CoPhyConfig
from cophy_agent.eval.failures import census_markdown, census_summary, classify_failure
from cophy_agent.eval.metrics import SceneGeometry

CFG = CoPhyConfig.tiny()


def straight(speed: float) -> np.ndarray:
    """8 poses at 0.5 s driving straight ahead at ``speed`` m/s: (8, 3)."""
    t = np.arange(1, 9) * CFG.interval_length
    return np.stack([speed * t, np.zeros(8), np.zeros(8)], axis=1)


def geometry(boxes_per_pose, road: Polygon) -> SceneGeometry:
    geo = SceneGeometry.__new__(SceneGeometry)  # the open-loop checks read only these two
    geo.boxes, geo.drivable = boxes_per_pose, road
    return geo


def tracks(now, poses):
    return {"now": now, "poses": poses}


def test_a_plan_into_a_car_that_is_beyond_the_window_now_is_a_collision_out_of_sight():
    road = box(-10, -5, 80, 5)
    car = box(22, -1, 26, 1)  # the plan's 4th pose (rear axle at 20 m, front at 24 m) meets it, the 3rd does not
    boxes = [[] for _ in range(8)]
    boxes[3] = [car]
    names = [[] for _ in range(8)]
    names[3] = [("car-1", "vehicle")]
    plan, stop = straight(10.0), np.zeros((8, 3))
    far = classify_failure(
        plan, np.stack([plan, stop]), [0, 1], geometry(boxes, road), tracks({"car-1": (45.0, 0.0)}, names), CFG
    )
    assert far["collision"] and not far["off_road"]
    assert far["hit"] == {"pose": 3, "kind": "vehicle", "now": (45.0, 0.0), "in_window_now": False}
    assert (far["safe_rolled"], far["safe_all"], far["rolled"]) == (1, 1, 2)  # the stopped candidate is safe
    near = classify_failure(plan, plan[None], [0], geometry(boxes, road), tracks({"car-1": (25.0, 0.0)}, names), CFG)
    assert near["hit"]["in_window_now"] and (near["safe_rolled"], near["safe_all"]) == (0, 0)
    gone = classify_failure(plan, plan[None], [0], geometry(boxes, road), tracks({}, names), CFG)
    assert gone["hit"]["now"] is None and not gone["hit"]["in_window_now"]  # not logged now: not in sight either


def test_leaving_the_road_beyond_the_window_is_told_from_leaving_it_inside():
    empty = [[] for _ in range(8)]
    plan = straight(10.0)  # rear axle at 5, 10, ..., 40 m
    short = classify_failure(plan, plan[None], [0], geometry(empty, box(-10, -5, 22, 5)), tracks({}, [[]] * 8), CFG)
    assert short["off_road"] and short["off_pose"] == 3 and not short["off_beyond_window"]  # front at 24 m
    far = classify_failure(plan, plan[None], [0], geometry(empty, box(-10, -5, 33, 5)), tracks({}, [[]] * 8), CFG)
    assert far["off_pose"] == 5 and far["off_beyond_window"]  # the 6th pose's front at 34 m, beyond 32 m
    assert (
        classify_failure(plan, plan[None], [0], geometry(empty, box(-10, -5, 80, 5)), tracks({}, [[]] * 8), CFG) is None
    )


def test_the_summary_counts_each_cause_once_and_the_markdown_names_them():
    records = [
        {
            "collision": True,
            "hit": {"pose": 7, "kind": "vehicle", "in_window_now": False},
            "off_road": False,
            "off_pose": None,
            "off_beyond_window": False,
            "safe_rolled": 0,
            "safe_all": 3,
            "rolled": 16,
            "candidates": 64,
        },
        {
            "collision": False,
            "hit": None,
            "off_road": True,
            "off_pose": 5,
            "off_beyond_window": True,
            "safe_rolled": 2,
            "imagined_safe": True,  # the safety check passed over the first candidate and chose one imagined safe
            "walked_past_first": True,
            "safe_all": 9,
            "rolled": 16,
            "candidates": 64,
        },
        {
            "collision": True,
            "hit": {"pose": 2, "kind": "traffic_cone", "in_window_now": True},
            "off_road": True,
            "off_pose": 3,
            "off_beyond_window": False,
            "safe_rolled": 0,
            "safe_all": 0,
            "rolled": 16,
            "candidates": 64,
        },
    ]
    s = census_summary(records)
    assert s == {
        "failing_scenes": 3,
        "collisions": 2,
        "collisions_agent_beyond_window": 1,
        "off_road": 2,
        "off_road_beyond_window": 1,
        "safe_rolled_out": 1,
        "safe_only_not_rolled_out": 1,
        "safe_none": 1,
        "imagined_safe": 1,
        "walked_past_first": 1,
    }
    text = census_markdown(
        {
            "scenes": 50,
            "failures": [{"token": f"t{i}", "family": "f", **r} for i, r in enumerate(records)],
            "summary": s,
        }
    )
    assert "3 of 50 scenes fail: 2 collide (1 with an agent beyond the window now)" in text
    assert "| t1 | f |  | pose 5 (yes) | 2 of 16 / 9 of 64 |" in text
