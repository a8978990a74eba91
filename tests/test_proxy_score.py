"""The local PDMS / EPDMS proxy (ground-truth geometry, not the official NAVSIM score) on hand-built scenes,
on the expert of every synthetic scenario family, and through `cophy eval --proxy`."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cophy_agent.cli import main as cli_main
from cophy_agent.config import CoPhyConfig
from cophy_agent.eval import proxy_score as ps
from cophy_agent.geometry import local_to_global
from cophy_agent.synthetic import roads
from cophy_agent.synthetic.world import record_to_scene

from .conftest import lane_element, make_scene

EGO = np.array([10.0, 20.0, 0.3])
FRAMES = 14  # 4 history + 10 future, 2.5 m per frame (5 m/s)


def _to_global(points_local: np.ndarray) -> np.ndarray:
    pts = np.asarray(points_local, dtype=np.float64)
    return local_to_global(np.c_[pts, np.zeros(len(pts))], EGO)[:, :2]


def _lane(element_id, y0, y1, x0=-20.0, x1=80.0, reverse=False, layer=roads.LANE):
    """A lane between y0 and y1 (current ego frame) from x0 to x1, centreline along +x (or -x)."""
    poly = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    xs = np.linspace(x0, x1, 11)
    centre = np.c_[xs, np.full_like(xs, 0.5 * (y0 + y1))]
    if reverse:
        centre = centre[::-1]
    if layer == roads.LANE:
        return lane_element(element_id, _to_global(poly), _to_global(centre))
    return roads.MapElement(element_id, layer, _to_global(poly), _to_global(centre))


def _scene(elements=None, box_at=None, box_speed=0.0, red=None):
    """Ego drives +x at 5 m/s in its current frame; a straight lane along it unless ``elements`` are given;
    optionally a vehicle at ``box_at`` (current frame) moving +x at ``box_speed``; ``red``: connector id -> is_red."""
    local = np.array([[(f - 3) * 2.5, 0.0, 0.0] for f in range(FRAMES)])
    poses = local_to_global(local, EGO)
    boxes = [np.zeros((0, 7)) for _ in range(FRAMES)]
    names = [[] for _ in range(FRAMES)]
    if box_at is not None:
        for f in range(FRAMES):
            x = box_at[0] + box_speed * (f - 3) * 0.5 - local[f, 0]
            boxes[f] = np.array([[x, box_at[1], 0.8, 4.5, 2.0, 1.6, 0.0]])
            names[f] = ["vehicle"]
    elements = [_lane("1", -1.75, 1.75)] if elements is None else elements
    scene = make_scene(poses, boxes, names, elements=elements)
    for frame in scene.frames:
        frame.annotations.velocity_3d[:, 0] = box_speed
        if red is not None:
            frame.traffic_lights = sorted(red.items())
    return scene


@pytest.fixture(scope="module")
def cfg():
    return CoPhyConfig()


def _score(scene, traj, cfg):
    geo = ps.ProxyGeometry(scene, cfg)
    return ps.trajectory_proxy_scores(geo.expert if traj is None else traj, geo, cfg)


def test_expert_on_a_clear_lane_scores_one(cfg):
    s = _score(_scene(), None, cfg)
    for key in ps.SUB_SCORES:
        assert s[key] == 1.0, key
    assert s["pdms"] == pytest.approx(1.0) and s["epdms"] == pytest.approx(1.0)
    assert s["progress"] == pytest.approx(20.0) and s["expert_progress"] == pytest.approx(20.0)
    assert s["d_min"] == float("inf")


def test_driving_into_a_parked_vehicle_gives_zero(cfg):
    s = _score(_scene(box_at=(12.0, 0.0)), None, cfg)
    assert s["nc"] == 0.0 and s["pdms"] == 0.0 and s["epdms"] == 0.0
    assert s["d_min"] == 0.0


def test_static_objects_halve_nc(cfg):
    scene = _scene(box_at=(12.0, 0.0))
    for frame in scene.frames:
        frame.annotations.names = ["traffic_cone"] * len(frame.annotations.names)
    assert _score(scene, None, cfg)["nc"] == 0.5


def test_leaving_the_lane_fails_dac_and_lane_keeping(cfg):
    geo = ps.ProxyGeometry(_scene(), cfg)
    off = geo.expert.copy()
    off[:, 1] += 3.0
    s = ps.trajectory_proxy_scores(off, geo, cfg)
    assert s["dac"] == 0.0 and s["pdms"] == 0.0 and s["lk"] == 0.0
    inside = geo.expert.copy()
    inside[:, 1] += 0.8  # still on the lane, but 0.8 m off its centreline for 4 s
    s = ps.trajectory_proxy_scores(inside, geo, cfg)
    assert s["dac"] == 1.0 and s["lk"] == 0.0 and s["pdms"] == pytest.approx(1.0) and s["epdms"] < 1.0
    brief = geo.expert.copy()
    brief[2:5, 1] += 0.8  # 1.5 s off the centreline: allowed
    assert ps.trajectory_proxy_scores(brief, geo, cfg)["lk"] == 1.0


def test_lane_keeping_is_ignored_in_intersections(cfg):
    square = np.array([[-20.0, -3.0], [80.0, -3.0], [80.0, 3.0], [-20.0, 3.0]])
    junction = roads.MapElement("9", roads.INTERSECTION, _to_global(square))
    geo = ps.ProxyGeometry(_scene([_lane("1", -1.75, 1.75), junction]), cfg)
    inside = geo.expert.copy()
    inside[:, 1] += 0.8
    assert ps.trajectory_proxy_scores(inside, geo, cfg)["lk"] == 1.0


def _junction_scene(is_red):
    lane = _lane("1", -1.75, 1.75, x0=-20.0, x1=15.0)
    connector = _lane("c1", -1.75, 1.75, x0=15.0, x1=40.0, layer=roads.LANE_CONNECTOR)
    out = _lane("2", -1.75, 1.75, x0=40.0, x1=80.0)
    return _scene([lane, connector, out], red={"c1": is_red})


def test_running_a_red_light_fails_tl(cfg):
    s = _score(_junction_scene(True), None, cfg)  # the front bumper passes x = 15 m
    assert s["tl"] == 0.0 and s["epdms"] == 0.0
    assert s["nc"] == 1.0 and s["dac"] == 1.0 and s["pdms"] == pytest.approx(1.0)  # v1 has no light term
    assert _score(_junction_scene(False), None, cfg)["tl"] == 1.0
    geo = ps.ProxyGeometry(_junction_scene(True), cfg)
    stop = geo.expert.copy()
    stop[:, 0] = np.minimum(stop[:, 0], 8.0)  # stops with the bumper before the connector
    assert ps.trajectory_proxy_scores(stop, geo, cfg)["tl"] == 1.0


def test_driving_against_the_lane_direction_fails_ddc(cfg):
    s = _score(_scene([_lane("1", -1.75, 1.75, reverse=True)]), None, cfg)
    assert s["ddc"] == 0.0 and s["epdms"] == 0.0 and s["dac"] == 1.0
    two_way = _scene([_lane("1", -1.75, 1.75), _lane("2", 1.75, 5.25, reverse=True)])
    geo = ps.ProxyGeometry(two_way, cfg)
    assert ps.trajectory_proxy_scores(geo.expert, geo, cfg)["ddc"] == 1.0
    oncoming = geo.expert.copy()
    oncoming[:, 1] += 3.5  # on the centreline of the opposite lane
    s = ps.trajectory_proxy_scores(oncoming, geo, cfg)
    assert s["ddc"] == 0.0 and s["dac"] == 1.0 and s["lk"] == 1.0
    oncoming[:7, 1] = 0.0  # only the last pose (4.3 m) against the traffic: half
    assert ps.trajectory_proxy_scores(oncoming, geo, cfg)["ddc"] == 0.5


def test_standing_still_makes_no_progress(cfg):
    s = _score(_scene(), np.zeros((8, 3)), cfg)
    assert s["ep"] == 0.0 and s["progress"] == 0.0
    assert s["c"] == 0.0  # stopping dead from 5 m/s is not comfortable
    assert s["pdms"] <= 5.0 / 12.0 + 1e-9
    geo = ps.ProxyGeometry(_scene(), cfg)
    half = geo.expert.copy()
    half[:, 0] *= 0.5
    assert ps.trajectory_proxy_scores(half, geo, cfg)["ep"] == pytest.approx(0.5)
    faster = geo.expert.copy()
    faster[:, 0] *= 1.2
    assert ps.trajectory_proxy_scores(faster, geo, cfg)["ep"] == 1.0


def test_closing_in_on_a_vehicle_fails_ttc(cfg):
    front = cfg.ego_rear_axle_to_center + cfg.ego_length / 2
    close = 20.0 + front + 3.0 + 2.25  # parked so that the final gap is 3 m at 5 m/s
    s = _score(_scene(box_at=(close, 0.0)), None, cfg)
    assert s["nc"] == 1.0 and s["ttc"] == 0.0 and s["pdms"] == pytest.approx(7.0 / 12.0)
    assert 2.9 < s["d_min"] < 3.1 and s["raster_ttc"] < 0.5
    far = 20.0 + front + 8.0 + 2.25
    assert _score(_scene(box_at=(far, 0.0)), None, cfg)["ttc"] == 1.0
    # a vehicle ahead as fast as the ego: no closing in
    assert _score(_scene(box_at=(close, 0.0), box_speed=5.0), None, cfg)["ttc"] == 1.0


def test_harsh_acceleration_fails_comfort(cfg):
    t = np.arange(1, 9) * 0.5
    harsh = np.c_[5.0 * t + 2.0 * t**2, np.zeros(8), np.zeros(8)]  # 4 m/s^2
    s = _score(_scene(), harsh, cfg)
    assert s["c"] == 0.0 and s["hc"] == 0.0 and s["ec"] == 0.0
    assert s["pdms"] == pytest.approx(10.0 / 12.0)
    mild = np.c_[5.0 * t + 0.25 * t**2, np.zeros(8), np.zeros(8)]  # 0.5 m/s^2
    s = _score(_scene(), mild, cfg)
    assert s["c"] == 1.0 and s["ec"] == 1.0


def test_aggregates_and_errors(cfg):
    s = {k: 1.0 for k in ps.SUB_SCORES}
    s.update(ep=0.5, ttc=0.0, lk=0.0)
    assert ps.pdms(s) == pytest.approx((2.5 + 0 + 2) / 12)
    assert ps.epdms(s) == pytest.approx((0 + 2.5 + 0 + 2 + 2) / 16)
    geo = ps.ProxyGeometry(_scene(), cfg)
    with pytest.raises(ValueError, match=r"\(8, 3\)"):
        ps.trajectory_proxy_scores(np.zeros((6, 3)), geo, cfg)

    class Loader:
        def __init__(self, scenes):
            self.scenes = scenes

        def get_scene_from_token(self, token):
            return self.scenes[token]

    loader = Loader({"clear": _scene(), "blocked": _scene(box_at=(12.0, 0.0))})
    preds = {t: np.asarray(s.get_future_trajectory(8).poses) for t, s in loader.scenes.items()}
    out = ps.proxy_scores(preds, loader, cfg, families={"clear": "a", "blocked": "b"})
    assert out["scenes"] == 2 and out["nc"] == 0.5 and out["pdms"] == pytest.approx(0.5)
    assert "not the official NAVSIM score" in out["note"]
    assert out["per_family"]["b"]["pdms"] == 0.0 and out["per_family"]["a"]["pdms"] == pytest.approx(1.0)
    assert "| planner |" in ps.proxy_table({"expert": {"proxy": out}})


def test_synthetic_experts_obey_the_rules(family_records, world_cfg, cfg):
    for family, record in family_records.items():
        scene = record_to_scene(record, world_cfg)
        s = _score(scene, None, cfg)
        assert s["nc"] == 1.0 and s["dac"] == 1.0 and s["tl"] == 1.0 and s["ddc"] == 1.0, family
        assert s["ep"] == 1.0, family
    # the red-light scene's expert stops; driving on at the current speed runs the light
    scene = record_to_scene(family_records["red_light"], world_cfg)
    geo = ps.ProxyGeometry(scene, cfg)
    run = np.c_[np.linspace(7.5, 60.0, 8), np.zeros(8), np.zeros(8)]
    assert ps.traffic_light_compliance(run, geo, cfg) == 0.0


def test_cophy_eval_proxy_flag(tmp_path, monkeypatch, capsys):
    import cophy_agent.training.pipeline as pipeline

    data = str(tmp_path / "data")
    assert cli_main(["synth", "--out", data, "--scenes", "10", "--seed", "3", "--sensors", "none", "--quiet"]) == 0
    # the expert needs no cache: skip priors / cache / vocabulary building
    monkeypatch.setattr(pipeline, "prepare", lambda *a, **k: {"cache_dir": str(tmp_path / "cache")})
    capsys.readouterr()
    assert cli_main(["eval", "--data", data, "--split", "train", "--expert", "--proxy", "--json", "--quiet"]) == 0
    result = json.loads(capsys.readouterr().out)["expert"]
    proxy = result["proxy"]
    assert proxy["scenes"] == result["scenes"] > 0
    assert proxy["nc"] == 1.0 and proxy["dac"] == 1.0 and proxy["tl"] == 1.0 and 0.9 < proxy["pdms"] <= 1.0
    assert "per_family" in proxy and "not the official NAVSIM score" in proxy["note"]
    assert cli_main(["eval", "--data", data, "--split", "train", "--expert", "--proxy", "--quiet"]) == 0
    assert "local PDMS / EPDMS proxy" in capsys.readouterr().out
