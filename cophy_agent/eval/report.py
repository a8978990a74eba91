"""Markdown tables of planner metrics."""

from __future__ import annotations

from typing import Dict

COLUMNS = (
    ("l2_1s", "L2 1s (m)"),
    ("l2_2s", "L2 2s (m)"),
    ("l2_3s", "L2 3s (m)"),
    ("l2_avg", "L2 avg (m)"),
    ("collision", "collision rate"),
    ("off_road", "off-road rate"),
    ("scenes", "scenes"),
)


def metrics_table(results: Dict[str, Dict]) -> str:
    """One row per planner."""
    head = "| planner | " + " | ".join(name for _, name in COLUMNS) + " |"
    lines = [head, "|" + "---|" * (len(COLUMNS) + 1)]
    for planner, m in results.items():
        cells = []
        for key, _ in COLUMNS:
            value = m.get(key)
            cells.append("" if value is None else (f"{value:d}" if isinstance(value, int) else f"{value:.3f}"))
        lines.append(f"| {planner} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def family_table(results: Dict[str, Dict], metric: str) -> str:
    """``metric`` per scenario family (rows) and planner (columns)."""
    planners = [p for p in results if "per_family" in results[p]]
    families = sorted({f for p in planners for f in results[p]["per_family"]})
    lines = ["| family | " + " | ".join(planners) + " |", "|" + "---|" * (len(planners) + 1)]
    for fam in families:
        row = [f"{results[p]['per_family'].get(fam, {}).get(metric, float('nan')):.3f}" for p in planners]
        lines.append(f"| {fam} | " + " | ".join(row) + " |")
    return "\n".join(lines)


REWARD_COLUMNS = ("pdms", "phy", "nc", "dac", "ep", "ttc", "comf")


def reward_table(results: Dict[str, Dict]) -> str:
    """The raster driving score (rewards on ground-truth maps) per planner that has a ``gt_reward`` entry."""
    lines = [
        "| planner | raster PDMS | R_phy | R_NC | R_DAC | R_EP | R_TTC | R_comf | L2 3s (m) |",
        "|" + "---|" * (len(REWARD_COLUMNS) + 2),
    ]
    for planner, m in results.items():
        r = m.get("gt_reward") if isinstance(m, dict) else None
        if r:
            cells = [f"{r[k]:.3f}" for k in REWARD_COLUMNS]
            lines.append(f"| {planner} | " + " | ".join(cells) + f" | {m.get('l2_3s', float('nan')):.3f} |")
    return "\n".join(lines)


def agreement_table(results: Dict[str, Dict]) -> str:
    """Imagined-map vs ground-truth-map rewards of the candidates, per planner with a ``reward_agreement``."""
    keys = ("pearson_phy", "spearman_phy", "nc_accuracy", "dac_accuracy", "gt_nc_rate", "gt_dac_rate")
    lines = ["| planner | " + " | ".join(keys) + " | trajectories |", "|" + "---|" * (len(keys) + 2)]
    for planner, m in results.items():
        a = m.get("reward_agreement") if isinstance(m, dict) else None
        if a:
            lines.append(f"| {planner} | " + " | ".join(f"{a[k]:.3f}" for k in keys) + f" | {a['trajectories']} |")
    return "\n".join(lines)


def intent_table(report: Dict[str, Dict]) -> str:
    """Compliance and collision rates with and without each command (and how often the safety check declined
    it, where the report has it)."""
    lines = [
        "| command | compliance with | without | collision with | without | plan changed | declined | scenes |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for command, r in report.items():
        declined = f"{r['declined']:.2f}" if "declined" in r else "-"
        lines.append(
            f"| {command} | {r['compliance_with']:.2f} | {r['compliance_without']:.2f} | {r['collision_with']:.2f} | "
            f"{r['collision_without']:.2f} | {r['plan_changed']:.2f} | {declined} | {r['scenes']} |"
        )
    return "\n".join(lines)
