"""Draw docs/img/architecture.png: the map of docs/architecture.md (data -> builders -> model blocks -> losses ->
stages -> agent adapter -> NAVSIM, the two training routes, the four scorers).

    python scripts/draw_architecture.py [--out docs/img/architecture.png]

Only matplotlib; the boxes' texts name the modules they stand for, so a rename shows here as a stale name.
"""

from __future__ import annotations

import argparse
import os
from typing import Sequence, Tuple

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyBboxPatch  # noqa: E402

from cophy_agent.viz import save  # noqa: E402

# (title, module lines) of the main chain, left to right
CHAIN = (
    ("data", ("synthetic/ (world, storage,", "openscene_export)", "or OpenScene logs", "via navsim_api/")),
    ("builders", ("data/features.py", "data/targets.py", "data/prior_target.py", "data/cache.py, dataset.py")),
    (
        "model blocks",
        ("model/encoder, cognition,", "trajectory, world_model,", "decoder, scoring,", "selection -> cophy.py"),
    ),
    ("losses", ("losses.py (IL terms)", "rl/rewards.py +", "rl/grpo.py (GRPO)")),
    ("stages", ("IL: stage=il", "psi on val (cophy train):", "training/calibrate.py", "RL: stage=rl, refiner")),
    ("agent adapter", ("agent.py: CoPhyAgent", "(NAVSIM AbstractAgent)", "baseline_agents.py")),
    ("NAVSIM", ("run_training.py", "run_pdm_score*.py", "submission pickle", "(agent=cophy)")),
)
# side inputs of the builders / model: (title, lines, the chain box they feed)
INPUTS = (
    ("vocabulary", ("data/vocabulary.py", "T_p (N, 8, 3)", "cophy vocab"), 2),
    ("teacher priors", ("cognition/ prior store", "token -> C", "cophy priors"), 1),
)
ROUTES = (
    (
        "cophy train / demo / bench (synthetic world)",
        "cli.py -> training/pipeline.py: prepare (priors, cache, vocab) -> train_planner -> training/train.py fit",
    ),
    (
        "NAVSIM's run_training.py agent=cophy (OpenScene or export)",
        "scripts/train_il.sh, scripts/train_rl.sh -> NAVSIM's Lightning loop -> CoPhyAgent.compute_loss",
    ),
)
SCORERS = (
    (
        "raster reward",
        ("rl/rewards.py", "NC DAC EP TTC comf on BEV maps", "imagined: the GRPO reward", "ground truth: gt_reward"),
    ),
    (
        "open-loop metrics",
        (
            "eval/metrics.py",
            "L2 1/2/3 s, collision, off-road",
            "vs GT boxes and map polygons",
            "cophy eval, demo, bench",
        ),
    ),
    (
        "local PDMS / EPDMS proxy",
        ("eval/proxy_score.py", "sub-scores from GT geometry", "not the official score", "cophy eval, demo, bench"),
    ),
    (
        "NAVSIM's official scorer",
        (
            "scripts/eval_pdms_v1.sh (v1.1)",
            "scripts/eval_epdms_v2.sh (main)",
            "PDM scorer on a metric cache",
            "scripts/bench_navsim.py",
        ),
    ),
)
CHAIN_COLOR, INPUT_COLOR, ROUTE_COLOR, SCORER_COLOR = "#dbe9f6", "#fdebd0", "#e8f6e0", "#f4e1f0"


def _box(ax, xy: Tuple[float, float], wh: Tuple[float, float], title: str, lines: Sequence[str], color: str) -> None:
    """A rounded box at lower-left ``xy`` of size ``wh`` with a bold title and smaller lines under it."""
    (x, y), (w, h) = xy, wh
    ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.02,rounding_size=0.08", fc=color, ec="#444"))
    ax.text(x + w / 2, y + h - 0.16, title, ha="center", va="top", fontsize=10, fontweight="bold")
    for i, line in enumerate(lines):
        ax.text(x + w / 2, y + h - 0.5 - 0.24 * i, line, ha="center", va="top", fontsize=7.2, family="monospace")


def _arrow(ax, start: Tuple[float, float], end: Tuple[float, float], style: str = "-|>") -> None:
    ax.annotate("", xy=end, xytext=start, arrowprops=dict(arrowstyle=style, color="#333", lw=1.2))


def draw(path: str) -> str:
    """Draw the map and save it to ``path``; returns ``path``."""
    fig, ax = plt.subplots(figsize=(16, 8.2))
    ax.set_xlim(0, 16)
    ax.set_ylim(0, 8.2)
    ax.axis("off")
    w, h, gap, y_chain = 2.0, 1.55, 0.27, 4.3
    xs = [0.2 + i * (w + gap) for i in range(len(CHAIN))]
    for x, (title, lines) in zip(xs, CHAIN):
        _box(ax, (x, y_chain), (w, h), title, lines, CHAIN_COLOR)
    for a, b in zip(xs[:-1], xs[1:]):
        _arrow(ax, (a + w + 0.02, y_chain + h / 2), (b - 0.02, y_chain + h / 2))
    for i, (title, lines, target) in enumerate(INPUTS):
        x = xs[target] if target == 2 else xs[target] - 0.9
        _box(ax, (x + 0.25 * i, 6.35), (1.9, 1.25), title, lines, INPUT_COLOR)
        _arrow(ax, (x + 0.25 * i + 0.95, 6.33), (xs[target] + w / 2, y_chain + h + 0.03))
    ax.text(0.2, 8.0, "cophy-agent: where each part lives", fontsize=13, fontweight="bold", va="top")
    # the two training routes
    ax.text(0.2, 3.95, "training routes", fontsize=10, fontweight="bold", va="top")
    for i, (title, detail) in enumerate(ROUTES):
        y = 3.2 - 0.62 * i
        ax.add_patch(
            FancyBboxPatch((0.2, y), 15.6, 0.5, boxstyle="round,pad=0.02,rounding_size=0.08", fc=ROUTE_COLOR, ec="#444")
        )
        ax.text(0.35, y + 0.25, title, fontsize=9, fontweight="bold", va="center")
        ax.text(6.2, y + 0.25, detail, fontsize=7.6, family="monospace", va="center")
    # the scorers
    ax.text(0.2, 1.85, "scorers (which is which: docs/architecture.md)", fontsize=10, fontweight="bold", va="top")
    sw = 3.75
    for i, (title, lines) in enumerate(SCORERS):
        _box(ax, (0.2 + i * (sw + 0.2), 0.1), (sw, 1.45), title, lines, SCORER_COLOR)
    fig.tight_layout()
    return save(fig, path, dpi=110, reproducible=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=os.path.join("docs", "img", "architecture.png"), help="PNG to write")
    print(draw(p.parse_args(argv).out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
