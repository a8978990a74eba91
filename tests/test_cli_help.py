"""The CLI explains itself: every argument of every subcommand has a help text, and --help shows the defaults."""

from __future__ import annotations

import argparse
import os

import pytest

from cophy_agent.cli import build_parser


def _subcommands():
    parser = build_parser()
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return action.choices


def test_every_argument_of_every_subcommand_has_help():
    missing = [
        f"cophy {name} {'/'.join(a.option_strings) or a.dest}"
        for name, sub in _subcommands().items()
        for a in sub._actions
        if not isinstance(a, argparse._HelpAction) and not a.help
    ]
    assert not missing, f"arguments without help: {missing}"


@pytest.mark.parametrize("name", sorted(_subcommands()))
def test_help_renders_with_defaults(name):
    sub = _subcommands()[name]
    text = sub.format_help()  # a stray % in a help text fails here
    defaults = [a for a in sub._actions if a.option_strings and a.default not in (None, False, argparse.SUPPRESS)]
    if defaults:
        assert "(default: " in text


def test_one_name_per_idea_and_the_old_spellings_still_parse():
    parser = build_parser()
    for flag in ("--cache", "--cache-dir"):
        assert parser.parse_args(["cache", "--data", "d", flag, "c"]).cache_dir == "c"
    for flag, rl in (("--max-minutes", "--rl-max-minutes"), ("--minutes", "--rl-minutes")):
        args = parser.parse_args(["demo", flag, "3", rl, "1"])
        assert (args.minutes, args.rl_minutes) == (3.0, 1.0)


def test_set_values_are_checked_against_the_field_types():
    from cophy_agent.cli_common import parse_overrides

    got = parse_overrides(
        ["lr=1e-3", "max_epochs=3", "agent_forecast=false", "image_token_grid=[2, 8]", "command=slow down", "rl_lr=2"]
    )
    assert got == {
        "lr": 0.001,  # YAML 1.1 reads a dotless exponent as a string
        "max_epochs": 3,
        "agent_forecast": False,
        "image_token_grid": [2, 8],
        "command": "slow down",
        "rl_lr": 2.0,
    }
    for bad, match in (
        ("max_epochs=2.5", "max_epochs is an int field"),
        ("lr=fast", "lr is a float field .* got str 'fast'"),
        ("agent_forecast=1", "is a bool field"),
        ("command=12", "quote a string"),
        ("d_modle=3", "not a CoPhyConfig field"),
    ):
        with pytest.raises(ValueError, match=match):
            parse_overrides([bad])


def test_bench_ablation_passes_the_world_seed_and_training_seeds(monkeypatch, tmp_path):
    """``cophy bench ablation --world-seed`` reaches run_ablation (the default is world seed 0)."""
    import cophy_agent.bench.ablation as ablation
    from cophy_agent.cli import main

    calls = []

    def fake_run(out, **kwargs):
        calls.append(kwargs)
        with open(os.path.join(out, "results.md"), "w") as f:
            f.write("table")
        return {"meta": {}}

    monkeypatch.setattr(ablation, "run_ablation", fake_run)
    out = str(tmp_path)
    assert main(["bench", "ablation", "--out", out, "--world-seed", "3", "--seeds", "0", "4", "--quiet"]) == 0
    assert main(["bench", "ablation", "--out", out, "--quiet"]) == 0
    assert calls[0]["world_seed"] == 3 and calls[0]["seeds"] == [0, 4]
    assert calls[1]["world_seed"] == 0 and calls[1]["seeds"] == [0, 1, 2]
