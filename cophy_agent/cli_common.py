"""Argument groups shared by the CLI's subcommands (no heavy imports: ``cophy --help`` stays fast)."""

from __future__ import annotations

from cophy_agent.config import NAVSIM_LOG_SETS


def add_scene_arguments(parser, what: str, logs_default: str) -> None:
    """``--navsim-split``, ``--navsim-logs`` and ``--navsim-override`` (the arguments of ``training_scene_loader``)
    on an argparse ``parser``; ``what`` says what the command reads from the scenes."""
    parser.add_argument(
        "--navsim-split",
        help=f"NAVSIM's train_test_split (navtrain, synthetic_trainval, ...): {what} through NAVSIM's SceneLoader, "
        "scenes selected as run_training.py selects them (needs NAVSIM and OPENSCENE_DATA_ROOT)",
    )
    parser.add_argument(
        "--navsim-logs",
        choices=NAVSIM_LOG_SETS,
        default=logs_default,
        help="with --navsim-split: the split's scenes in the config's train_logs, val_logs or all of them",
    )
    parser.add_argument(
        "--navsim-override",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="with --navsim-split: a Hydra override of NAVSIM's training config (a scene filter, train_logs=[...])",
    )
