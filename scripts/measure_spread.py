"""Measure a change of CoPhy over world seeds x training seeds, paired run by run against the base settings.

One run of ``scripts/measure_foresight.py`` is one draw: on the demo's 500-scene world the training seed alone
(initial weights, batch order) moves CoPhy's proxy PDMS by up to 0.13 and its collision AUROC by 0.06, and the same
command on another CPU trains to other figures (docs/results.md, "How far one run is from the next").  This script
trains the tiny preset with ``--base`` settings and with each ``--variant`` on every (world seed, training seed),
re-measures every trained checkpoint with each ``--eval-variant`` (inference settings only), and prints each run's
figures and the paired differences to the base (mean, std, and in how many runs a figure rose / held / fell):

    python scripts/measure_spread.py OUT --worlds 0 1 2 --train-seeds 0 1 2 \\
        --base wm_candidates=16 wm_explore=8 \\
        --variant low_threshold agent_score_threshold=0.2 \\
        --eval-variant strict safety_collision_threshold=0.3 \\
        --planners transfuser_style ego_status_mlp

``--planners`` trains those baselines on every (world seed, training seed) as `cophy demo` does (the same config
and seed; ``measure_foresight.py --agent``), so that a planner comparison is paired run by run too (their world-model
figures are blank: they have none).
Layout: OUT/worlds/w{S} (``cophy synth``: 500 scenes, 0.8 / 0.1 / 0.1, 270 x 480 cameras unless told),
OUT/runs/{base|VARIANT}/w{S}t{T}/result.json and result_{EVAL}.json, OUT/spread.json (every figure).  The job
resumes: a run whose result file exists is not run again, so a stopped sweep goes on where it stopped, and
``--report-only`` prints what is there.  Runs go one at a time (two on 2 cores take 4x as long each).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
from typing import Dict, List, Optional, Sequence, Tuple

from cophy_agent.baseline_agents import TRAINABLE_AGENTS
from cophy_agent.io_utils import atomic_write_text, read_json

HERE = os.path.dirname(os.path.abspath(__file__))
RERUN = "delete it to measure that run again"
BASELINES = tuple(kind for kind in TRAINABLE_AGENTS if kind != "cophy")

# (key, column label) of the compared figures
FIGURES: Tuple[Tuple[str, str], ...] = (
    ("auroc", "collision AUROC pooled"),
    ("auroc_within", "within scenes"),
    ("collision", "collision"),
    ("off_road", "off-road"),
    ("pdms", "proxy PDMS"),
    ("epdms", "proxy EPDMS"),
    ("spearman", "Spearman R_phy"),
)


def figures(result: Dict) -> Dict[str, float]:
    """The compared figures of one ``measure_foresight.py`` result file (NaN for the world model's of a baseline,
    which has none)."""
    m, nan = result["metrics"], float("nan")
    wm = result.get("world_model")
    return {
        "auroc": wm["collision"]["auroc"] if wm else nan,
        "auroc_within": wm["collision"]["within_scene_auroc"]["mean"] if wm else nan,
        "collision": m["collision"],
        "off_road": m["off_road"],
        "pdms": m["proxy"]["pdms"],
        "epdms": m["proxy"]["epdms"],
        "spearman": wm["spearman_phy"]["mean"] if wm else nan,
    }


def _cell(value: float, fmt: str = ".3f") -> str:
    return "-" if math.isnan(value) else format(value, fmt)


def parse_named(groups: Optional[List[List[str]]], flag: str) -> Dict[str, List[str]]:
    """``--variant NAME K=V ...`` groups -> {NAME: [K=V, ...]}; a clear error for a bad or repeated name."""
    named: Dict[str, List[str]] = {}
    for group in groups or []:
        name, settings = group[0], group[1:]
        if "=" in name or not name.replace("_", "").replace("-", "").isalnum():
            raise SystemExit(
                f"{flag} needs a name first (letters, digits, - or _), then KEY=VALUE settings; got {name!r}"
            )
        if name in named or name == "base":
            raise SystemExit(f"{flag} {name!r}: the name is used twice (or is 'base', the base settings' own)")
        if not settings:
            raise SystemExit(f"{flag} {name}: give at least one KEY=VALUE setting")
        named[name] = settings
    return named


def paired_deltas(rows: Dict[Tuple[str, str], Dict[str, float]], base: str = "base") -> Dict[str, Dict[str, Dict]]:
    """rows {(run id, label): figures} -> {label: {figure: {mean, std, up, same, down, runs}}}, each label's figures
    minus the base's of the same run id (only the run ids both have)."""
    labels = sorted({label for _, label in rows if label != base})
    out: Dict[str, Dict[str, Dict]] = {}
    for label in labels:
        ids = sorted(run for run, lab in rows if lab == label and (run, base) in rows)
        if not ids:
            continue
        out[label] = {}
        for key, _ in FIGURES:
            d = [rows[(run, label)][key] - rows[(run, base)][key] for run in ids]
            if any(math.isnan(x) for x in d):  # a figure one side does not have (a baseline's world model)
                continue
            out[label][key] = {
                "mean": statistics.mean(d),
                "std": statistics.stdev(d) if len(d) > 1 else 0.0,
                "up": sum(x > 1e-9 for x in d),
                "same": sum(abs(x) <= 1e-9 for x in d),
                "down": sum(x < -1e-9 for x in d),
                "runs": len(d),
            }
    return out


def seed_spread(rows: Dict[Tuple[str, str], Dict[str, float]], label: str = "base") -> Dict[str, Dict[str, float]]:
    """For each world, the range (max - min) of ``label``'s figures over its training seeds:
    {world: {figure: range}}."""
    worlds: Dict[str, List[Dict[str, float]]] = {}
    for (run, lab), fig in rows.items():
        if lab == label:
            worlds.setdefault(run.split("t")[0], []).append(fig)
    return {
        w: {key: max(f[key] for f in figs) - min(f[key] for f in figs) for key, _ in FIGURES}
        for w, figs in sorted(worlds.items())
        if len(figs) > 1
    }


def _table(first: str, rows: List[str]) -> List[str]:
    """A markdown table: ``first`` column's header, then one column a compared figure."""
    head = f"| {first} | " + " | ".join(label for _, label in FIGURES) + " |"
    return ["", head, "|---|" + "---|" * len(FIGURES), *rows]


def markdown(rows: Dict[Tuple[str, str], Dict[str, float]], epochs: Dict[Tuple[str, str], str]) -> str:
    """Each run's figures, the paired differences to the base, and the base's spread over training seeds."""
    lines = [
        "| run (world, training seed) | settings | " + " | ".join(label for _, label in FIGURES) + " | epochs |",
        "|---|---|" + "---|" * len(FIGURES) + "---|",
    ]
    for run, label in sorted(rows, key=lambda k: (k[0], k[1] != "base", k[1])):
        fig = rows[(run, label)]
        cells = " | ".join(_cell(fig[key]) for key, _ in FIGURES)
        lines.append(f"| {run} | {label} | {cells} | {epochs.get((run, label), '')} |")
    deltas = [
        f"| {label} | "
        + " | ".join(
            f"{d['mean']:+.3f} +- {d['std']:.3f} ({d['up']} up / {d['same']} same / {d['down']} down)" if d else "-"
            for d in (per.get(key) for key, _ in FIGURES)
        )
        + " |"
        for label, per in paired_deltas(rows).items()
    ]
    if deltas:
        lines += _table("settings - base (paired)", deltas)
    spread = [
        f"| world {world[1:]} | " + " | ".join(f"{per[key]:.3f}" for key, _ in FIGURES) + " |"
        for world, per in seed_spread(rows).items()
    ]
    if spread:
        lines += _table("base: range over training seeds", spread)
    return "\n".join(lines)


def _run(cmd: Sequence[str], log: str) -> None:
    print("$ " + " ".join(cmd), flush=True)
    with open(log, "w") as handle:
        done = subprocess.run(list(cmd), stdout=handle, stderr=subprocess.STDOUT)
    if done.returncode:
        raise SystemExit(f"the command above failed (exit {done.returncode}); its output is in {log}")


def _measured(path: str, cmd: Sequence[str], log: str, report_only: bool) -> Optional[Dict]:
    """The result file ``path``, made first by ``cmd`` (logged to ``log``) where it is missing; None where it is
    missing and ``report_only``."""
    if not report_only and not os.path.exists(path):
        os.makedirs(os.path.dirname(path), exist_ok=True)
        _run(cmd, log)
    return read_json(path, RERUN) if os.path.exists(path) else None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    p.add_argument("out", help="the sweep's folder (worlds, runs, spread.json)")
    p.add_argument("--worlds", type=int, nargs="+", default=[0, 1, 2], help="world seeds (`cophy synth --seed`)")
    p.add_argument("--train-seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds")
    p.add_argument(
        "--base",
        nargs="*",
        default=["wm_candidates=16", "wm_explore=8"],
        metavar="KEY=VALUE",
        help="settings of every run (the demo's CoPhy by default)",
    )
    p.add_argument(
        "--variant",
        nargs="+",
        action="append",
        metavar="NAME KEY=VALUE",
        help="a trained variant: its name, then settings added to --base",
    )
    p.add_argument(
        "--eval-variant",
        nargs="+",
        action="append",
        metavar="NAME KEY=VALUE",
        help="inference settings measured on every trained checkpoint (`measure_foresight.py --eval-only`)",
    )
    p.add_argument(
        "--planners",
        nargs="+",
        default=[],
        choices=list(BASELINES),
        help="baselines trained beside the base on every run (`measure_foresight.py --agent`)",
    )
    p.add_argument("--scenes", type=int, default=500, help="scenes a world")
    p.add_argument("--epochs", type=int, default=8, help="IL epochs")
    p.add_argument("--threads", type=int, default=2, help="torch threads")
    p.add_argument("--intent", action="store_true", help="also measure the intent commands (slower)")
    p.add_argument("--report-only", action="store_true", help="print what OUT holds, run nothing")
    args = p.parse_args(argv)
    variants = {"base": [], **parse_named(args.variant, "--variant")}
    evals = parse_named(args.eval_variant, "--eval-variant")
    overlap = set(evals) & set(variants) | (set(evals) | set(variants)) & set(BASELINES)
    if overlap:
        raise SystemExit(
            f"--variant / --eval-variant names {sorted(overlap)} are used twice or are a baseline's "
            f"({', '.join(BASELINES)}): name them apart"
        )

    measure = [sys.executable, os.path.join(HERE, "measure_foresight.py")]
    rows: Dict[Tuple[str, str], Dict[str, float]] = {}
    epochs: Dict[Tuple[str, str], str] = {}
    for w in args.worlds:
        world = os.path.join(args.out, "worlds", f"w{w}")
        if not args.report_only and not os.path.exists(os.path.join(world, "manifest.json")):
            os.makedirs(os.path.dirname(world), exist_ok=True)
            synth = [sys.executable, "-m", "cophy_agent.cli", "synth", "--out", world, "--scenes", str(args.scenes)]
            synth += ["--seed", str(w), "--split-fractions", "0.8,0.1,0.1", "--camera-hw", "270x480"]
            _run(synth, world + ".log")
        for t in args.train_seeds:
            run_id = f"w{w}t{t}"
            common = ["--seed", str(t), "--epochs", str(args.epochs), "--threads", str(args.threads)]
            common += [] if args.intent else ["--no-intent"]
            for name, settings in variants.items():
                run = os.path.join(args.out, "runs", name, run_id)
                cmd = measure + [world, run] + common + ["--set", *args.base, *settings]
                result = _measured(os.path.join(run, "result.json"), cmd, run + ".log", args.report_only)
                if result is None:
                    continue
                rows[(run_id, name)] = figures(result)
                epochs[(run_id, name)] = f"{result['epochs']} / {result['max_epochs']}"
                for ev, extra in evals.items():
                    cmd = measure + [world, run] + common + ["--eval-only", "--out", f"result_{ev}.json"]
                    cmd += ["--set", *args.base, *settings, *extra]
                    path = os.path.join(run, f"result_{ev}.json")
                    measured = _measured(path, cmd, run + f".{ev}.log", args.report_only)
                    if measured is not None:
                        rows[(run_id, f"{name}+{ev}")] = figures(measured)
                        epochs[(run_id, f"{name}+{ev}")] = epochs[(run_id, name)]
            for kind in args.planners:
                run = os.path.join(args.out, "runs", kind, run_id)
                cmd = measure + [world, run, "--agent", kind] + common + ["--set", *args.base]
                result = _measured(os.path.join(run, "result.json"), cmd, run + ".log", args.report_only)
                if result is not None:
                    rows[(run_id, kind)] = figures(result)
                    epochs[(run_id, kind)] = f"{result['epochs']} / {result['max_epochs']}"
    if not rows:
        print(f"no finished runs under {args.out}", file=sys.stderr)
        return 1
    summary = {
        "base": args.base,
        "variants": variants,
        "eval_variants": evals,
        "planners": args.planners,
        "runs": {f"{run} {label}": fig for (run, label), fig in sorted(rows.items())},
        "paired_deltas": paired_deltas(rows),
        "training_seed_range": seed_spread(rows),
    }
    if not args.report_only:
        atomic_write_text(os.path.join(args.out, "spread.json"), json.dumps(summary, indent=2))
    print(markdown(rows, epochs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
