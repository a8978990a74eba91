"""The official-score benchmark (``cophy_agent.bench.navsim_official``) and its guard.

Without NAVSIM: the score CSV reader and the table.  With NAVSIM (skipped with a reason otherwise): the docs'
recipe (120 scenes of seed 0, 8 epochs of NAVSIM's ``run_training.py`` at batch 64) through NAVSIM's own
scorer of this environment's version, and CoPhy must score above NAVSIM's constant-velocity agent, so that a
change which breaks the NAVSIM route's few large-batch steps cannot land.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from cophy_agent import navsim_api as nav
from cophy_agent.bench.navsim_official import NavsimEnv, OfficialBenchmark, markdown_table, mean_scores

from .conftest import navsim_devkit_root

needs_navsim = pytest.mark.skipif(
    not nav.NAVSIM_AVAILABLE,
    reason=f"NAVSIM / nuplan-devkit not importable ({nav.NAVSIM_IMPORT_ERROR}); see docs/navsim.md to install them",
)


def test_mean_scores_reads_the_test_tokens_and_ignores_the_average_row(tmp_path):
    path = tmp_path / "score.csv"
    path.write_text(
        ",token,valid,score,no_at_fault_collisions,log_name\n"
        "0,a,True,1.0,1.0,l\n1,b,True,0.5,1.0,l\n2,c,True,0.0,0.0,m\n3,average_all_frames,True,0.1,0.5,\n"
    )
    out = mean_scores(str(path), ["a", "b"])
    assert out == {"tokens": 2, "score": 0.75, "no_at_fault_collisions": 1.0, "valid": 1.0}
    with pytest.raises(ValueError, match="no row for 1 test tokens"):
        mean_scores(str(path), ["a", "zz"])
    table = markdown_table(
        {
            "scores": {"v2 EPDMS": {"cophy_tiny": out}},
            "training": {"cophy_tiny": {"seconds": 12.0}},
            "settings": {"seed": 0, "scenes": {"train": 2}, "epochs": 1, "batch_size": 2, "num_prototypes": 2},
        }
    )
    assert "| cophy_tiny | **0.750** | 1.000 |" in table and "| NC |" in table


def test_the_benchmark_refuses_what_cannot_run(tmp_path):
    with pytest.raises(ValueError, match="not a NAVSIM checkout"):
        OfficialBenchmark(str(tmp_path), [NavsimEnv(str(tmp_path), sys.executable)])
    with pytest.raises(ValueError, match="at least one NAVSIM environment"):
        OfficialBenchmark(str(tmp_path), [])


@needs_navsim
def test_cophy_scores_above_constant_velocity_under_navsim_scorer(tmp_path_factory):
    env = NavsimEnv(str(navsim_devkit_root()), sys.executable)
    bench = OfficialBenchmark(
        str(tmp_path_factory.mktemp("official")),
        [env],
        scenes=120,
        seed=0,
        fractions=(0.8, 0.1, 0.1),
        epochs=8,
        batch_size=64,
        progress=False,
        trained=("cophy_tiny",),
        references=("constant_velocity_agent", "human_agent"),
    )
    result = bench.run()
    table = result["scores"][env.label]
    print(markdown_table(result))
    assert table["human_agent"]["score"] > 0.9, "the logged human must be near perfect on the export"
    cophy, cv = table["cophy_tiny"], table["constant_velocity_agent"]
    assert cophy["tokens"] == cv["tokens"] == 24
    assert cophy["score"] > cv["score"], (
        f"CoPhy {cophy['score']:.3f} below constant velocity {cv['score']:.3f} under NAVSIM's {env.label}"
    )


def test_cophy_overrides_reach_the_scorer_as_well_as_training(tmp_path, monkeypatch):
    """``--set`` changes the agent NAVSIM builds from its yaml: the scorer must build the same one (a shortlist
    switched off in training and on at scoring is another network, and the checkpoint does not load)."""
    from cophy_agent.bench import navsim_official as official

    scripts = tmp_path / "navsim" / "navsim" / "planning" / "script"
    scripts.mkdir(parents=True)
    for name in ("run_training.py", "run_pdm_score_one_stage.py"):
        (scripts / name).write_text("")
    env = NavsimEnv(str(tmp_path / "navsim"), sys.executable)
    bench = OfficialBenchmark(str(tmp_path / "out"), [env], scenes=120, cophy_overrides=["wm_candidates=0"])
    calls = []

    def fake_run(args, environ, log):
        calls.append(args)
        if args[:2] == ["bash", "scripts/train_il.sh"]:
            ckpt = Path(environ["NAVSIM_EXP_ROOT"]) / "il" / "last.ckpt"
            ckpt.parent.mkdir(parents=True, exist_ok=True)
            ckpt.write_text("")
        else:
            csv = Path(environ["NAVSIM_EXP_ROOT"]) / "score_cophy_tiny" / "s.csv"
            csv.parent.mkdir(parents=True, exist_ok=True)
            csv.write_text(",token,valid,score\n0,a,True,1.0\n")

    monkeypatch.setattr(official, "_run", fake_run)
    monkeypatch.setattr(OfficialBenchmark, "metric_cache", lambda self, env: tmp_path / "cache")
    monkeypatch.setattr(OfficialBenchmark, "test_tokens", lambda self: ["a"])
    checkpoint = bench.train("cophy_tiny")
    assert bench.score(env, "cophy_tiny", checkpoint)["score"] == 1.0
    train_args, score_args = calls
    assert "agent.config.wm_candidates=0" in train_args and "agent.config.wm_candidates=0" in score_args
