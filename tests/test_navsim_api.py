"""The NAVSIM layer: flag, stand-in behaviour that the builders and agent rely on."""

from __future__ import annotations

import numpy as np
import pytest

from cophy_agent import navsim_api as nav
from cophy_agent.navsim_api import standins


def test_backend_flag_matches_import():
    try:
        import navsim  # noqa: F401

        has_navsim = True
    except ImportError:
        has_navsim = False
    forced = nav._FORCE
    assert nav.NAVSIM_AVAILABLE == (has_navsim and not forced)
    assert nav.backend() == ("navsim" if nav.NAVSIM_AVAILABLE else "standins")


def test_trajectory_sampling_derives_the_missing_value():
    ts = standins.TrajectorySampling(time_horizon=4, interval_length=0.5)
    assert ts.num_poses == 8 and ts.step_time == 0.5
    assert standins.TrajectorySampling(num_poses=8, interval_length=0.5).time_horizon == 4.0
    with pytest.raises(ValueError, match="two of"):
        standins.TrajectorySampling(num_poses=8)
    with pytest.raises(ValueError, match="inconsistent"):
        standins.TrajectorySampling(num_poses=8, time_horizon=3.0, interval_length=0.5)


def test_trajectory_validates_shape_against_sampling():
    standins.Trajectory(np.zeros((8, 3), np.float32))
    with pytest.raises(ValueError, match=r"\(T, 3\)"):
        standins.Trajectory(np.zeros((8, 2), np.float32))
    with pytest.raises(ValueError, match="sampling says 8"):
        standins.Trajectory(np.zeros((6, 3), np.float32))


def test_sensor_config_iterations():
    sc = standins.SensorConfig(
        cam_f0=[3],
        cam_l0=False,
        cam_l1=False,
        cam_l2=False,
        cam_r0=[0, 3],
        cam_r1=False,
        cam_r2=False,
        cam_b0=True,
        lidar_pc=[3],
    )
    assert sc.get_sensors_at_iteration(3) == ["cam_f0", "cam_r0", "cam_b0", "lidar_pc"]
    assert sc.get_sensors_at_iteration(0) == ["cam_r0", "cam_b0"]
    assert standins.SensorConfig.build_no_sensors().get_sensors_at_iteration(0) == []
    assert len(standins.SensorConfig.build_all_sensors().get_sensors_at_iteration(5)) == 9


def test_semantic_map_layer_values_are_nuplans():
    L = standins.SemanticMapLayer
    assert (L.LANE, L.INTERSECTION, L.STOP_LINE, L.CROSSWALK, L.LANE_CONNECTOR, L.WALKWAYS, L.ROADBLOCK) == (
        0,
        1,
        2,
        4,
        11,
        14,
        17,
    )
    assert L.deserialize("lane_connector") is L.LANE_CONNECTOR


def test_annotations_reject_mismatched_lengths():
    with pytest.raises(ValueError, match="names"):
        standins.Annotations(
            boxes=np.zeros((2, 7)),
            names=["vehicle"],
            velocity_3d=np.zeros((2, 3)),
            instance_tokens=["a", "b"],
            track_tokens=["a", "b"],
        )


def test_init_abstract_agent_sets_sampling_for_both_signatures():
    class Agent(nav.AbstractAgent):
        def __init__(self):
            nav.init_abstract_agent(self, nav.TrajectorySampling(time_horizon=4, interval_length=0.5))

        def name(self):
            return "a"

        def get_sensor_config(self):
            return nav.SensorConfig.build_no_sensors()

        def initialize(self):
            pass

    agent = Agent()
    assert agent._trajectory_sampling.num_poses == 8
    assert agent.requires_scene is False
