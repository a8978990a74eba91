"""`cophy bench ablation` on a very small world: rows, RL rows on their IL row, seeds, resume, table, plot."""

from __future__ import annotations

import os

import pytest

from cophy_agent.bench.ablation import run_ablation
from cophy_agent.io_utils import read_json


def test_ablation_trains_each_row_per_seed_resumes_and_writes_table_and_plot(tmp_path):
    out = str(tmp_path / "ablation")
    kwargs = dict(
        scenes=20,
        seeds=[0, 1],
        epochs=1,
        rl_epochs=1,
        rows=["A0", "B3"],
        baselines=("constant_velocity",),
        overrides={"phy_sigma": 0.7},
    )
    result = run_ablation(out, progress=False, **kwargs)
    rows = result["rows"]
    assert set(rows) == {"constant_velocity", "A0", "A2", "B3"}  # B3 brought its IL row A2
    for name, m in rows.items():
        assert 0.0 <= m["pdms"]["mean"] <= 1.0 and m["pdms"]["std"] >= 0.0, name
    assert rows["constant_velocity"]["pdms"]["std"] == 0.0  # nothing trained: identical over seeds
    b3 = read_json(os.path.join(out, "runs", "B3", "seed1", "config.json"))["config"]
    assert b3["stage"] == "rl" and b3["rl_init_checkpoint"].endswith(
        os.path.join("A2", "seed1", "checkpoints", "last.ckpt")
    )
    a0 = read_json(os.path.join(out, "runs", "A0", "seed0", "config.json"))["config"]
    assert a0["w_distill"] == 0.0 and a0["w_co"] == 0.0 and a0["phy_sigma"] == 0.7  # --set reaches every row
    table = open(os.path.join(out, "results.md")).read()
    assert "tiny preset (phy_sigma=0.7)" in table
    assert "A0 physical score only" in table and "B3 A2 + both RL" in table and "+-" in table
    assert os.path.getsize(os.path.join(out, "ablation.png")) > 0
    assert [s["step"] for s in result["steps"]] == ["+ both RL"]  # the one step whose two rows ran
    # a second call finds every (row, seed) done and only re-aggregates
    stamp = os.path.getmtime(os.path.join(out, "runs", "A2", "seed0", "metrics.json"))
    again = run_ablation(out, progress=False, **kwargs)
    assert again["rows"] == rows and os.path.getmtime(os.path.join(out, "runs", "A2", "seed0", "metrics.json")) == stamp
    # resuming with other settings would mix their runs with these: refused, naming what changed
    with pytest.raises(ValueError, match=r"overrides: .*phy_sigma"):
        run_ablation(out, progress=False, **{**kwargs, "overrides": {"phy_sigma": 1.0}})


def test_step_verdicts_pair_seeds_and_need_every_seed_to_agree():
    from cophy_agent.bench.ablation import step_verdicts, verdicts_markdown

    def runs(*pdms):
        return [{"pdms": p, "epdms": p - 0.1} for p in pdms]

    results = {"A0": runs(0.5, 0.6, 0.7), "A1": runs(0.55, 0.62, 0.71), "A2": runs(0.50, 0.65, 0.60)}
    verdicts = {v["step"]: v for v in step_verdicts(results)}
    assert set(verdicts) == {"+ distillation", "+ cognitive score"}  # only steps whose rows ran
    helps = verdicts["+ distillation"]
    assert helps["verdict"] == "helps"
    assert [round(d, 3) for d in helps["pdms"]["deltas"]] == [0.05, 0.02, 0.01]  # paired by seed, not sorted
    assert verdicts["+ cognitive score"]["verdict"] == "unclear"  # -0.05, +0.03, -0.11
    worse = step_verdicts({"A0": runs(0.6, 0.6, 0.6), "A1": runs(0.5, 0.55, 0.59)})[0]
    assert worse["verdict"] == "hurts" and "| + distillation | A0 -> A1 |" in verdicts_markdown([worse])
    # differences within the tolerance are no change, not a "help" on 1e-4
    tiny = step_verdicts({"A0": runs(0.6, 0.6, 0.6), "A1": runs(0.6001, 0.6002, 0.6001)})[0]
    assert tiny["verdict"] == "no change" and tiny["pdms"]["verdict"] == "no change"
    # the scores disagree: PDMS helps on every seed, EPDMS does not move on one -> the step is unclear
    mixed_a1 = [{"pdms": 0.55, "epdms": e} for e in (0.45, 0.45, 0.401)]
    mixed = step_verdicts({"A0": runs(0.5, 0.5, 0.5), "A1": mixed_a1})[0]
    assert mixed["pdms"]["verdict"] == "helps" and mixed["epdms"]["verdict"] == "unclear"
    assert mixed["verdict"] == "unclear" and "): helps" in verdicts_markdown([mixed])
