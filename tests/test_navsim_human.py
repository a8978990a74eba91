"""The logged human under NAVSIM's own scorer, on exports of several seeds (issue 17 item 5).

NAVSIM's ``human_agent`` replays the logged trajectory; NAVSIM re-simulates it (LQR tracker and bicycle model from
the logged pose, speed and acceleration) and scores it on the exported map, so a human far from perfect means that
the world's scenes and the exported map disagree, or that the world drives in ways NAVSIM's tracker cannot follow.

Without NAVSIM: the exported drivable area (roadblocks and intersections, what NAVSIM's drivable-area check reads)
has no holes between lanes and holds the logged ego box on every frame; lane connectors begin at the stop lines;
lanes carry the scene's cruise speed as their speed limit.  With NAVSIM (v1.1 or main; skipped with a reason
otherwise): per seed, an export of 24 test scenes without sensors (48 test tokens: the test split of a 240-scene
export), NAVSIM's metric caching and the scorer of this environment's version (v2 one-stage EPDMS on main, v1 PDMS
on v1.1); the human's mean over the test tokens must reach 0.95.
"""

from __future__ import annotations

import glob
import subprocess
from pathlib import Path
from typing import Dict, List

import numpy as np
import pytest
from shapely.geometry import Point, Polygon
from shapely.ops import unary_union

from cophy_agent import navsim_api as nav
from cophy_agent.bench.navsim_official import SHORT, NavsimEnv, mean_scores
from cophy_agent.config import SCENARIO_FAMILIES, SyntheticWorldConfig
from cophy_agent.geometry import box_corners
from cophy_agent.synthetic import openscene_export as ox
from cophy_agent.synthetic import roads
from cophy_agent.synthetic.world import SceneRecord, generate_record

from .conftest import navsim_devkit_root, navsim_environ

ROOT = Path(__file__).resolve().parents[1]
needs_navsim = pytest.mark.skipif(
    not nav.NAVSIM_AVAILABLE,
    reason=f"NAVSIM / nuplan-devkit not importable ({nav.NAVSIM_IMPORT_ERROR}); see docs/navsim.md to install them",
)
WORLD = SyntheticWorldConfig(camera_hw=(270, 480), lidar_azimuth_steps=512)
SEEDS = (1, 2, 3)  # seed 1 is the (its 240-scene export has these 24 test scenes)
TEST_SCENES = 24
MIN_SCORE = 0.95


# ----------------------------------------------------------------------------- without NAVSIM
def _placed(seed: int, family: str) -> SceneRecord:
    record = generate_record(WORLD, seed, "test", 0, family=family)
    return ox.place_records([record])[0][0]


def _drivable_area(record: SceneRecord):
    """The union of the exported roadblocks (lane groups) and intersections of one record."""
    tables, _ = ox.map_tables([record], ox._next_fids([record])[record.map_name] + 1)
    return unary_union([row["geometry"] for row in tables["lane_groups_polygons"] + tables["intersections"]])


def _ego_box(record: SceneRecord, frame: int) -> Polygon:
    x, y, heading = record.ego_poses[frame]
    forward = WORLD.ego_rear_axle_to_center  # poses are rear-axle poses
    cx, cy = x + forward * np.cos(heading), y + forward * np.sin(heading)
    return Polygon(box_corners(cx, cy, heading, WORLD.ego_length, WORLD.ego_width)[0])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_exported_drivable_area_has_no_holes_and_holds_the_logged_ego_box(seed):
    """Each lane polygon is sampled along its own centreline, so on curves neighbouring lanes left slivers between
    them (about 1 cm wide): a corner of the ego box in one counted as off the road for NAVSIM (v1.1 DAC 0 for the
    logged human on curved roads).  The junction's pieces between stop lines and junction (moved to the lane
    connectors) stay drivable through the exported intersection."""
    for family in SCENARIO_FAMILIES:
        record = _placed(seed, family)
        drivable = _drivable_area(record)
        parts = getattr(drivable, "geoms", [drivable])
        holes = sum(Polygon(ring).area for part in parts for ring in part.interiors)
        assert holes < 1e-4, f"{family}: {holes:.4f} m^2 of holes in the exported drivable area"
        for frame in range(record.num_frames):
            outside = _ego_box(record, frame).difference(drivable.buffer(1e-6)).area
            assert outside < 1e-6, f"{family}, frame {frame}: {outside:.3f} m^2 of the logged ego box off the road"


def test_lane_connectors_begin_at_the_stop_lines_and_lanes_carry_the_cruise_speed():
    """NAVSIM stops at the start of a red lane connector, as nuPlan's connectors begin at the stop lines; the world's
    lanes reach past the crosswalk to the junction, so PDM-Closed (which normalises ego progress) stopped 5 m
    further than the world's drivers.  PDM-Closed drives at the lane's speed limit: the scene's cruise speed."""
    for family in ("red_light", "green_light", "turn"):
        record = _placed(1, family)
        lanes = ox.build_lane_graph(record, ox._FidCounter(ox._next_fids([record])[record.map_name]))
        stops = [Polygon(e.polygon) for e in record.map_elements if e.layer == roads.STOP_LINE]
        connectors = [lane for lane in lanes if lane.is_connector]
        assert connectors and stops
        for connector in connectors:
            start = Point(connector.centerline[0])
            assert min(stop.distance(start) for stop in stops) < 1e-6, f"{family}: a connector starts off a stop line"
        cut = [lane for lane in lanes if lane.junction_stub is not None]
        assert len(cut) == len(stops)  # every lane into the junction
    for family in SCENARIO_FAMILIES:
        record = _placed(2, family)
        tables, _ = ox.map_tables([record], ox._next_fids([record])[record.map_name] + 1)
        limits = [row["speed_limit_mps"] for row in tables["lanes_polygons"] + tables["lane_connectors"]]
        assert limits and np.allclose(limits, record.facts["cruise"]), family


# ----------------------------------------------------------------------------- with NAVSIM
def _navsim_env() -> NavsimEnv:
    import sys

    return NavsimEnv(str(navsim_devkit_root()), sys.executable)


def _run(args: List[str], env: Dict[str, str], timeout: float = 600) -> None:
    res = subprocess.run(args, env=env, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, f"{' '.join(args)} failed:\n{res.stdout[-3000:]}\n{res.stderr[-6000:]}"


def _worst_tokens(csv_path: str, labels: Dict[str, str], count: int = 6) -> str:
    """The ``count`` lowest-scoring test tokens with their scenario and sub-scores, one per line."""
    import pandas as pd

    frame = pd.read_csv(csv_path)
    frame = frame[frame["token"].isin(labels)].sort_values("score").head(count)
    columns = [c for c in SHORT if c in frame.columns]
    lines = []
    for _, row in frame.iterrows():
        subs = " ".join(f"{SHORT[c]} {float(row[c]):.2f}" for c in columns if not np.isnan(float(row[c])))
        lines.append(f"  {row['token']} ({labels[row['token']]}): score {float(row['score']):.3f}; {subs}")
    return "\n".join(lines)


@needs_navsim
@pytest.mark.parametrize("seed", SEEDS)
def test_the_logged_human_scores_near_perfect_on_every_seed(seed, tmp_path):
    navsim_env = _navsim_env()
    data = tmp_path / "data"
    counts = {"test": TEST_SCENES}
    summary = ox.export_openscene(str(data), WORLD, seed, counts, None, progress=False)
    tokens = summary["tokens"]["test"]
    assert len(tokens) == 2 * TEST_SCENES  # two adjacent scenes per test log
    labels = {
        token: f"scene {record.index}, {record.family}, {record.command}" + (" +1 frame" if k else "")
        for record in ox.exported_records(WORLD, seed, counts)
        for k, token in enumerate(ox.scene_tokens(record))
    }
    env = navsim_environ(data, tmp_path / "exp", navsim_env.root)
    cache = tmp_path / "metric_cache"
    key = "cache.cache_path" if navsim_env.is_v1 else "metric_cache_path"  # v1.1's and main's names
    _run(
        [navsim_env.python, str(navsim_env.scripts / "run_metric_caching.py"), "train_test_split=synthetic_test"]
        + [f"{key}={cache}", "worker=sequential"],
        env,
    )
    scorer = "run_pdm_score.py" if navsim_env.is_v1 else "run_pdm_score_one_stage.py"
    _run(
        [navsim_env.python, str(navsim_env.scripts / scorer), "agent=human_agent", "train_test_split=synthetic_test"]
        + [f"metric_cache_path={cache}", "experiment_name=human", "worker=sequential"],
        env,
    )
    found = glob.glob(str(tmp_path / "exp" / "human" / "*" / "*.csv"))
    assert len(found) == 1, found
    result = mean_scores(found[0], tokens)
    assert result["tokens"] == len(tokens) and result["valid"] == 1.0
    means = ", ".join(f"{SHORT[c]} {result[c]:.3f}" for c in SHORT if c in result and not np.isnan(result[c]))
    assert result["score"] >= MIN_SCORE, (
        f"the logged human scores {navsim_env.label} {result['score']:.3f} < {MIN_SCORE} on seed {seed} "
        f"({len(tokens)} test tokens; {means}); lowest tokens:\n{_worst_tokens(found[0], labels)}"
    )
