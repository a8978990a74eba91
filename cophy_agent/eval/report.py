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
