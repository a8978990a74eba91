"""Draw docs/img/method.png: CoPhy's method in plain words, for the README (the code map is
docs/img/architecture.png, drawn by scripts/draw_architecture.py).

    python scripts/draw_method.py [--out docs/img/method.png]

Only matplotlib. The boxes say what each step does, not which module does it (docs/model.md has the symbols).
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

W, H = 2.1, 1.45  # box size
COL = [0.2 + i * 2.5 for i in range(6)]  # x of the six columns
Y_MAIN, Y_TOP = 2.35, 4.25  # y of the main row and of the cognitive row
SCENE, COGNITIVE, PHYSICAL, CHOICE = "#dbe9f6", "#fdebd0", "#e8f6e0", "#f4e1f0"
# name -> (column, row y, title, lines, colour)
BOXES = {
    "sensors": (0, Y_MAIN, "sensors", ("front cameras, LiDAR,", "ego speed and", "acceleration"), SCENE),
    "encoder": (1, Y_MAIN, "scene encoder", ("fuses them into a", "bird's-eye view", "of the scene"), SCENE),
    "intent": (
        1,
        Y_TOP,
        "driving intent",
        ("learnt from a VLM's", "scene descriptions;", "no VLM when driving"),
        COGNITIVE,
    ),
    "candidates": (
        2,
        Y_MAIN,
        "candidate plans",
        ("a vocabulary of", "expert trajectories,", "refined to this scene"),
        SCENE,
    ),
    "cognitive": (2, Y_TOP, "cognitive score", ("does the plan", "match the intent?"), COGNITIVE),
    "world": (
        3,
        Y_MAIN,
        "world model",
        ("imagines each plan's", "future at 2 s and 4 s:", "road, cars, people"),
        PHYSICAL,
    ),
    "physical": (4, Y_MAIN, "physical score", ("collision?", "on the road?", "progress?"), PHYSICAL),
    "pick": (5, Y_MAIN, "pick one", ("best physical score", "among the plans that", "match the intent"), CHOICE),
}
ARROWS = (
    ("sensors", "encoder"),
    ("encoder", "candidates"),
    ("candidates", "world"),
    ("world", "physical"),
    ("physical", "pick"),
    ("encoder", "intent"),
    ("intent", "cognitive"),
    ("candidates", "cognitive"),
)
TRAINING = (
    (
        "training, stage 1: imitation",
        "follow the expert's drive, learn the intent from the VLM's descriptions, learn to imagine the true future",
    ),
    (
        "training, stage 2: reinforcement learning (GRPO)",
        "reward the candidates on their imagined futures: no collision, on the road, progress, comfort, intent",
    ),
)


def _box(ax, xy: Tuple[float, float], title: str, lines: Sequence[str], color: str) -> None:
    """A rounded box at lower-left ``xy`` with a bold title and plain lines under it."""
    x, y = xy
    ax.add_patch(FancyBboxPatch((x, y), W, H, boxstyle="round,pad=0.02,rounding_size=0.08", fc=color, ec="#444"))
    ax.text(x + W / 2, y + H - 0.14, title, ha="center", va="top", fontsize=10.5, fontweight="bold")
    for i, line in enumerate(lines):
        ax.text(x + W / 2, y + H - 0.52 - 0.26 * i, line, ha="center", va="top", fontsize=8.6)


def _arrow(ax, a: str, b: str) -> None:
    """From box ``a`` to box ``b``: right edge to left edge in a row, top to bottom between rows."""
    (ca, ya), (cb, yb) = BOXES[a][:2], BOXES[b][:2]
    if ya == yb:
        start, end = (COL[ca] + W + 0.03, ya + H / 2), (COL[cb] - 0.03, yb + H / 2)
    elif ca == cb:
        start, end = (COL[ca] + W / 2, ya + H + 0.03), (COL[cb] + W / 2, yb - 0.03)
    else:
        start, end = (COL[ca] + W - 0.2, ya + H + 0.03), (COL[cb] + 0.2, yb - 0.03)
    ax.annotate("", xy=end, xytext=start, arrowprops=dict(arrowstyle="-|>", color="#333", lw=1.3))


def draw(path: str) -> str:
    """Draw the method and save it to ``path``; returns ``path``."""
    fig, ax = plt.subplots(figsize=(15, 6.4))
    ax.set_xlim(0, 14.9)
    ax.set_ylim(0, 6.4)
    ax.axis("off")
    for col, y, title, lines, color in BOXES.values():
        _box(ax, (COL[col], y), title, lines, color)
    for a, b in ARROWS:
        _arrow(ax, a, b)
    # the cognitive score feeds the pick: along the top row, then down into the pick box
    cog, pick = BOXES["cognitive"], BOXES["pick"]
    ax.annotate(
        "",
        xy=(COL[pick[0]] + W / 2, pick[1] + H + 0.03),
        xytext=(COL[cog[0]] + W + 0.03, cog[1] + H / 2),
        arrowprops=dict(arrowstyle="-|>", color="#333", lw=1.3, connectionstyle="angle,angleA=0,angleB=90,rad=0"),
    )
    x_out = COL[pick[0]] + W / 2
    ax.annotate(
        "", xy=(x_out, 1.55), xytext=(x_out, pick[1] - 0.03), arrowprops=dict(arrowstyle="-|>", color="#333", lw=1.3)
    )
    ax.text(x_out, 1.45, "the plan: 8 poses over 4 s", ha="center", va="top", fontsize=9.5, fontweight="bold")
    ax.text(0.2, 6.25, "CoPhy: propose plans, imagine their futures, score them, pick one", fontsize=13.5, va="top")
    for i, (title, detail) in enumerate(TRAINING):
        y = 0.85 - 0.62 * i
        ax.add_patch(
            FancyBboxPatch((0.2, y), 11.3, 0.5, boxstyle="round,pad=0.02,rounding_size=0.08", fc="#eeeeee", ec="#888")
        )
        ax.text(0.35, y + 0.25, title, fontsize=9.2, fontweight="bold", va="center")
        ax.text(4.6, y + 0.25, detail, fontsize=8.6, va="center")
    fig.tight_layout()
    return save(fig, path, dpi=100, reproducible=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=os.path.join("docs", "img", "method.png"), help="PNG to write")
    print(draw(p.parse_args(argv).out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
