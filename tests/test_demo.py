"""`cophy demo` end to end on a very small world: IL, GRPO, evaluation, agreement, intent, report, pictures."""

from __future__ import annotations

import os

import torch

from cophy_agent.cognition.intent import INTENT_COMMANDS
from cophy_agent.demo import budget_stops, run_demo
from cophy_agent.io_utils import read_json


def test_demo_runs_every_stage_and_writes_results_report_and_pictures(tmp_path):
    out = str(tmp_path / "demo")
    run_demo(out, scenes=30, seed=3, camera_hw=(135, 240), minutes=0.6, rl_minutes=0.3, quiet=True)
    results = read_json(os.path.join(out, "results.json"))
    planners = ("expert", "constant_velocity", "ego_status_mlp", "transfuser_style", "cophy", "cophy_rl")
    assert set(planners) | {"intent"} == set(results)
    for name in planners[1:]:
        r = results[name]
        assert r["scenes"] == 3 and 0.0 <= r["gt_reward"]["pdms"] <= 1.0 and 0.0 <= r["proxy"]["pdms"] <= 1.0
    assert results["cophy_rl"]["training"]["trained"] and results["cophy_rl"]["training"]["epochs"] >= 1
    assert set(results["cophy"]["reward_agreement"]) >= {"pearson_phy", "nc_accuracy", "dac_accuracy"}
    wm = results["cophy"]["world_model"]
    assert wm["scenes"] == 3 and set(wm["iou"]["selected"]) == {"vehicle", "pedestrian", "static_object", "road"}
    assert 0.0 <= wm["collision_boxes"]["gt_rate"] <= 1.0  # the collision score against the logged boxes too
    assert wm["collision_logged_forecast"]["gt_rate"] == wm["collision"]["gt_rate"]  # the same labels, another score
    assert set(results["intent"]) == set(INTENT_COMMANDS)
    assert all(0.0 <= v["compliance_with"] <= 1.0 for v in results["intent"].values())
    report = open(os.path.join(out, "report.md")).read()
    assert "Raster driving score" in report and "Intent commands" in report and "rl_changed" in report
    assert "The world model's foresight" in report and "imagination.png" in report
    assert "imagined collision vs the logged boxes at every pose" in report
    assert "the logged agents in place of the forecast" in report
    summary = read_json(os.path.join(out, "summary.json"))
    # the demo's shortlist of 16 is more than this small world's 8 prototypes: every candidate is rolled out
    assert summary["wm_candidates"] == 0 and "rolls out every candidate" in report
    pictures = [os.path.join(out, p) for p in summary["pictures"].values()]
    assert any("rl_changed" in p for p in pictures) and all(os.path.isfile(p) for p in pictures)
    wall = summary["wall_seconds"]
    assert set(wall) == {"world", "priors_cache_vocabulary", "training", "evaluation", "pictures", "total"}
    assert abs(sum(v for k, v in wall.items() if k != "total") - wall["total"]) < 0.5
    assert summary["peak_memory_mib"] > 100 and f"Wall time {wall['total'] / 60:.1f} min" in report
    parts = summary["evaluation_seconds"]
    assert set(parts) == {"planners", "reward_agreement", "world_model", "intent"}
    assert sum(parts.values()) <= wall["evaluation"] + 0.5 and "The evaluation by part: planners" in report
    peaks = [summary["memory_after_phase"][k]["peak_mib"] for k in wall if k != "total"]
    assert peaks == sorted(peaks) and peaks[-1] <= summary["peak_memory_mib"]  # the peak so far never falls
    assert "Peak resident memory by the end of each phase: world" in report
    # what the last digits depend on besides the seed: the CPU kernels and the library versions
    assert summary["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert f"({summary['cpu_capability']} kernels)" in report
    assert torch.__version__.startswith(summary["versions"]["torch"].split("+")[0])
    assert f"torch {summary['versions']['torch']}" in report
    # the budget warning is there exactly when a planner stopped before its epochs
    stops = budget_stops({k: v for k, v in results.items() if k != "intent"})
    assert ("The time budget cut training short" in report) == bool(stops)


def test_budget_stops_names_the_planners_the_budget_cut_short():
    planners = {
        "cophy": {"training": {"trained": True, "epochs": 5, "max_epochs": 8}},
        "ego_status_mlp": {"training": {"trained": True, "epochs": 8, "max_epochs": 8}},
        "constant_velocity": {"training": {"trained": False, "epochs": 0, "max_epochs": 8}},
        "expert": {},
    }
    assert budget_stops(planners) == {"cophy": "5 / 8"}
