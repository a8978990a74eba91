"""Argument groups and argument types shared by the CLI's subcommands and scripts (no heavy imports: ``cophy
--help`` stays fast)."""

from __future__ import annotations

import argparse
from typing import Optional, Sequence, Tuple

from cophy_agent.config import NAVSIM_LOG_SETS, CoPhyConfig


def parse_camera_hw(text: str) -> Tuple[int, int]:
    """``--camera-hw HxW`` (e.g. ``1080x1920``) as (height, width); an argparse type."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--camera-hw must look like 1080x1920 (height x width), got {text!r}"
        ) from None
    if h <= 0 or w <= 0:
        raise argparse.ArgumentTypeError(f"--camera-hw must be positive, got {text!r}")
    return (h, w)


def parse_split_fractions(text: str) -> Tuple[float, float, float]:
    """``--split-fractions train,val,test`` (e.g. ``0.8,0.1,0.1``) normalised to sum to 1; an argparse type."""
    try:
        parts = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--split-fractions must be three numbers like 0.8,0.1,0.1, got {text!r}"
        ) from None
    if len(parts) != 3 or any(p < 0 for p in parts) or sum(parts) <= 0:
        raise argparse.ArgumentTypeError(f"--split-fractions needs three non-negative numbers, got {text!r}")
    return tuple(p / sum(parts) for p in parts)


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


def navsim_scene_overrides(split: str, logs: str, overrides: Sequence[str], command: str) -> list:
    """``--navsim-override`` values, plus (``logs`` train or val) the export's ``train_logs=[...] val_logs=[...]``
    for a ``synthetic_*`` split of ``cophy synth --navsim-out`` (``$OPENSCENE_DATA_ROOT/cophy_splits.json``) unless
    they are given, as scripts/train_il.sh adds them to run_training.py (NAVSIM's default logs are OpenScene's)."""
    import os
    import sys

    overrides = list(overrides)
    given = any(o.startswith(("train_logs=", "val_logs=")) for o in overrides)
    if logs == "all" or not split.startswith("synthetic_") or given:
        return overrides
    root = os.environ.get("OPENSCENE_DATA_ROOT", "")
    from cophy_agent.synthetic.openscene_export import SPLITS_FILE, log_overrides

    if not os.path.isfile(os.path.join(root, SPLITS_FILE)):
        raise SystemExit(
            f"{command}: --navsim-split {split} reads the synthetic export's logs, but OPENSCENE_DATA_ROOT="
            f"{root!r} has no {SPLITS_FILE}: set it to the folder of `cophy synth --navsim-out`, or pass "
            "--navsim-override train_logs=[...] --navsim-override val_logs=[...]"
        )
    print(f"{command}: train_logs / val_logs from {os.path.join(root, SPLITS_FILE)}", file=sys.stderr)
    return overrides + log_overrides(root).split()


def parse_overrides(pairs: Optional[Sequence[str]]) -> dict:
    """``--set key=value`` pairs (YAML values) as CoPhyConfig overrides; an unknown field is refused by name, and a
    value of another type than the field's default (a string for a number, ...) is refused naming both."""
    import dataclasses

    defaults = {f.name: getattr(CoPhyConfig(), f.name) for f in dataclasses.fields(CoPhyConfig)}
    out = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise ValueError(f"--set expects key=value, got {pair!r}")
        key, value = pair.split("=", 1)
        if key not in defaults:
            raise ValueError(f"--set {key}: not a CoPhyConfig field")
        out[key] = typed_override(key, value, defaults[key])
    return out


def typed_override(key: str, text: str, default):
    """The YAML value ``text`` of field ``key`` checked against the type of its ``default``: a float field also takes
    an integer and YAML 1.1's dotless exponent (``1e-3``, which YAML reads as a string); a tuple field a list."""
    import yaml

    value = yaml.safe_load(text)
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, float):
        if isinstance(value, str):
            try:
                value = float(value)
            except ValueError:
                pass
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(default, str):
        ok = isinstance(value, str)
    elif isinstance(default, tuple):
        ok = isinstance(value, list)
    else:
        ok = True
    if not ok:
        kind = type(default).__name__
        article = "an" if kind[0] in "aeiou" else "a"
        raise ValueError(
            f"--set {key}={text}: {key} is {article} {kind} field (default {default!r}), got "
            f"{type(value).__name__} {value!r}"
            + ("; quote a string that YAML reads otherwise" if isinstance(default, str) else "")
        )
    return value
