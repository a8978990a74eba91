"""The paper's ablation table on the synthetic world (``cophy bench ablation``).

Rows (paper, NAVSIM v1 PDMS: A0 87.1, A1 88.6, A2 88.9, B1 90.2, B2 90.7, B3 91.4; K=1 90.8, K=2 91.4, K=4 91.2):

* A0 physical score only: no distillation, no cognitive score (psi off);
* A1 + distillation (L_distill);
* A2 + cognitive score (L_co, psi calibrated on val): the full IL stage;
* B1 A2 + cognitive RL (GRPO with R_co only), B2 A2 + physical RL (R_phy only), B3 A2 + both;
* K1 / K4: A2 with K = 1 / 4 world-model steps (A2 is K = 2);
* the baselines (constant velocity, ego-status MLP, TransFuser-style) on the same data and epochs.

Every row is trained for each seed (one world, the seed changes initialisation and batches) and scored on
the test split with the local PDMS / EPDMS proxy, the raster driving score and L2; the table reports mean and
spread (sample std over seeds).  Resumable: a finished (row, seed) is skipped when its ``metrics.json`` exists.
"""

from __future__ import annotations

import json
import os
import time
from typing import Dict, List, Optional, Sequence

import numpy as np

from cophy_agent.config import CoPhyConfig, SyntheticWorldConfig
from cophy_agent.io_utils import atomic_write_text, describe_changes, read_json
from cophy_agent.synthetic.splits import small_world_prototypes, split_counts

NO_FILTER = -1.01  # psi below every cosine: the cognitive score never filters

# row -> IL overrides, whether psi is calibrated, the IL row it starts from (RL rows) and RL overrides
ROWS: Dict[str, Dict] = {
    "A0": {"il": {"w_distill": 0.0, "w_co": 0.0, "selection_threshold": NO_FILTER}, "calibrate": False},
    "A1": {"il": {"w_co": 0.0, "selection_threshold": NO_FILTER}, "calibrate": False},
    "A2": {"il": {}, "calibrate": True},
    "B1": {"base": "A2", "rl": {"r_w_nc": 0.0, "r_w_dac": 0.0, "r_w_ep": 0.0, "r_w_ttc": 0.0, "r_w_comf": 0.0}},
    "B2": {"base": "A2", "rl": {"r_w_co": 0.0}},
    "B3": {"base": "A2", "rl": {}},
    "K1": {"il": {"wm_steps": 1}, "calibrate": True},
    "K4": {"il": {"wm_steps": 4}, "calibrate": True},
}
BASELINES = ("constant_velocity", "ego_status_mlp", "transfuser_style")
LABELS = {
    "A0": "A0 physical score only",
    "A1": "A1 + distillation",
    "A2": "A2 + cognitive score (K=2)",
    "B1": "B1 A2 + cognitive RL",
    "B2": "B2 A2 + physical RL",
    "B3": "B3 A2 + both RL",
    "K1": "K=1",
    "K4": "K=4",
    "constant_velocity": "constant velocity",
    "ego_status_mlp": "ego-status MLP",
    "transfuser_style": "TransFuser-style",
}
TABLE_KEYS = ("pdms", "epdms", "nc", "dac", "ep", "ttc", "c", "ddc", "tl", "lk", "ec")
# (step, from row, to row): what each ablation step adds
STEPS = (
    ("+ distillation", "A0", "A1"),
    ("+ cognitive score", "A1", "A2"),
    ("+ cognitive RL", "A2", "B1"),
    ("+ physical RL", "A2", "B2"),
    ("+ both RL", "A2", "B3"),
    ("K = 1 -> 2", "K1", "A2"),
    ("K = 4 -> 2", "K4", "A2"),
)


def _flatten(metrics: Dict) -> Dict[str, float]:
    """The numbers the table shows: proxy sub-scores, raster PDMS, L2 and collision rate."""
    out = {k: float(metrics["proxy"][k]) for k in TABLE_KEYS}
    out["raster_pdms"] = float(metrics["gt_reward"]["pdms"])
    out["l2_3s"] = float(metrics["l2_3s"])
    out["collision"] = float(metrics["collision"])
    return out


def run_ablation(
    out: str,
    scenes: int = 200,
    seeds: Sequence[int] = (0, 1, 2),
    epochs: int = 3,
    rl_epochs: int = 1,
    batch_size: int = 4,
    rows: Optional[Sequence[str]] = None,
    baselines: Sequence[str] = BASELINES,
    world_seed: int = 0,
    camera_hw=(135, 240),
    progress: bool = True,
    overrides: Optional[Dict] = None,
    workers: int = 1,
) -> Dict:
    """Train and score every (row, seed); write ``out/results.json``, ``out/results.md`` and ``out/ablation.png``.
    ``overrides``: CoPhyConfig fields set on the tiny preset for every row (``cophy bench ablation --set``);
    ``workers``: processes writing the world (the same scenes whatever the number)."""
    from cophy_agent.data.features import CoPhyFeatureBuilder
    from cophy_agent.synthetic.storage import SyntheticDataset, write_dataset

    rows = rows_with_bases(rows)
    counts = split_counts(scenes, (0.8, 0.1, 0.1))
    base_values = dict(
        num_prototypes=small_world_prototypes(counts["train"]),
        max_epochs=epochs,
        batch_size=batch_size,  # small batches: more updates for the same compute at this budget
        rl_max_epochs=rl_epochs,
        rl_lr=3e-4,
    )
    base_cfg = CoPhyConfig.tiny(**{**base_values, **(overrides or {})})  # --set wins over the budget's values
    check_settings(
        out,
        {
            "scenes": scenes,
            "epochs": epochs,
            "rl_epochs": rl_epochs,
            "batch_size": batch_size,
            "world_seed": world_seed,
            "camera_hw": list(camera_hw),
            "overrides": dict(overrides or {}),
        },
    )
    data_dir = os.path.join(out, "data")
    write_dataset(
        data_dir,
        SyntheticWorldConfig(camera_hw=tuple(camera_hw)),
        world_seed,
        counts,
        CoPhyFeatureBuilder(base_cfg).sensor_config(),
        progress=progress,
        workers=workers,
    )
    data = SyntheticDataset(data_dir)
    results: Dict[str, List[Dict]] = {}
    t_start = time.perf_counter()
    for seed in seeds:
        for name in list(baselines) + rows:
            done = _run_row(out, name, seed, data, base_cfg, progress)
            results.setdefault(name, []).append(_flatten(read_json(done)))
    summary = summarise_seeds(results)
    meta = {
        "scenes": counts,
        "seeds": list(seeds),
        "epochs": epochs,
        "rl_epochs": rl_epochs,
        "batch_size": batch_size,
        "world_seed": world_seed,
        "overrides": dict(overrides or {}),
        # this call's wall time: runs finished by an earlier call (resumed) are not counted again
        "seconds_this_call": round(time.perf_counter() - t_start, 1),
    }
    verdicts = step_verdicts(results)
    atomic_write_text(
        os.path.join(out, "results.json"),
        json.dumps({"meta": meta, "rows": summary, "steps": verdicts, "per_seed": results}, indent=2),
    )
    atomic_write_text(os.path.join(out, "results.md"), results_markdown(summary, meta, verdicts))
    plot_ablation(summary, os.path.join(out, "ablation.png"))
    return {"meta": meta, "rows": summary, "steps": verdicts}


def rows_with_bases(rows: Optional[Sequence[str]]) -> List[str]:
    """The rows to run (default: all of ``ROWS``), each RL row's IL row inserted before it where missing; an
    unknown row raises."""
    rows = list(rows or ROWS)
    unknown = [r for r in rows if r not in ROWS]
    if unknown:
        raise ValueError(f"unknown ablation rows {unknown}; known: {list(ROWS)}")
    for r in rows:  # RL rows need their IL row
        base = ROWS[r].get("base")
        if base and base not in rows:
            rows.insert(rows.index(r), base)
    return rows


def _run_row(out: str, name: str, seed: int, data, base_cfg: CoPhyConfig, progress: bool) -> str:
    """Train row (or baseline) ``name`` with ``seed`` into ``out/runs/<name>/seed<seed>`` and score it on the test
    split, unless its ``metrics.json`` exists (a resumed ablation); returns that file."""
    from cophy_agent.training.pipeline import evaluate_agent, prepare, train_planner

    run_dir = os.path.join(out, "runs", name, f"seed{seed}")
    done = os.path.join(run_dir, "metrics.json")
    if os.path.isfile(done):
        return done
    spec = ROWS.get(name, {})
    if "base" in spec:
        il_ckpt = os.path.join(out, "runs", spec["base"], f"seed{seed}", "checkpoints", "last.ckpt")
        cfg = base_cfg.replace(stage="rl", rl_init_checkpoint=il_ckpt, **spec["rl"])
    else:
        cfg = base_cfg.replace(**spec.get("il", {}))
    prepared = prepare(data, cfg, data.splits, progress=progress)
    kind = name if name in BASELINES else "cophy"
    info = train_planner(
        kind, data, cfg, run_dir, prepared, seed=seed, progress=progress, calibrate=spec.get("calibrate", True)
    )
    metrics = evaluate_agent(info["agent"], data, "test", prepared["cache_dir"])
    metrics.pop("per_family", None)
    atomic_write_text(done, json.dumps(metrics, indent=2))
    return done


def summarise_seeds(results: Dict[str, List[Dict]]) -> Dict[str, Dict[str, Dict[str, float]]]:
    """Row -> key -> mean and sample std (ddof 1; 0 for a single seed) over the rows' per-seed numbers."""
    return {
        name: {
            key: {"mean": float(np.mean([r[key] for r in runs])), "std": float(np.std([r[key] for r in runs], ddof=1))}
            if len(runs) > 1
            else {"mean": runs[0][key], "std": 0.0}
            for key in runs[0]
        }
        for name, runs in results.items()
    }


# a paired difference this small (half a PDMS point) counts as no change: RL rows that barely move the plans
# would otherwise "help" or "hurt" on differences of 1e-4
VERDICT_TOLERANCE = 0.005


def _verdict(deltas: Sequence[float], tol: float) -> str:
    signs = {1 if d > tol else -1 if d < -tol else 0 for d in deltas}
    if len(signs) > 1:
        return "unclear"
    return {1: "helps", -1: "hurts", 0: "no change"}[signs.pop()]


def step_verdicts(
    results: Dict[str, List[Dict]], keys: Sequence[str] = ("pdms", "epdms"), tol: float = VERDICT_TOLERANCE
) -> List[Dict]:
    """Paired per-seed differences (to row - from row) of each ablation step whose rows ran.

    Per key: ``helps`` / ``hurts`` when every seed moves the same way by more than ``tol``, ``no change`` when
    no seed moves by more than ``tol``, ``unclear`` otherwise (three seeds cannot separate smaller effects from
    the seed's own spread).  The step's ``verdict`` is the keys' common verdict, ``unclear`` when they differ."""
    out = []
    for step, a, b in STEPS:
        if a not in results or b not in results:
            continue
        row = {"step": step, "from": a, "to": b}
        for key in keys:
            deltas = [rb[key] - ra[key] for ra, rb in zip(results[a], results[b])]  # one per seed
            row[key] = {"deltas": deltas, "mean": float(np.mean(deltas)), "verdict": _verdict(deltas, tol)}
        per_key = {row[key]["verdict"] for key in keys}
        row["verdict"] = per_key.pop() if len(per_key) == 1 else "unclear"
        out.append(row)
    return out


def verdicts_markdown(verdicts: List[Dict]) -> str:
    lines = [
        "| step | rows | PDMS delta per seed | EPDMS delta per seed | verdict |",
        "|---|---|---|---|---|",
    ]
    for v in verdicts:
        cells = [
            ", ".join(f"{d:+.3f}" for d in v[k]["deltas"]) + f" (mean {v[k]['mean']:+.3f}): {v[k]['verdict']}"
            for k in ("pdms", "epdms")
        ]
        lines.append(f"| {v['step']} | {v['from']} -> {v['to']} | {cells[0]} | {cells[1]} | {v['verdict']} |")
    return "\n".join(lines) + "\n"


def check_settings(out: str, settings: Dict) -> None:
    """A resumed ablation must keep its budget and overrides (finished runs are reused): ``out/settings.json``
    holds those of the first call; a different one raises."""
    path = os.path.join(out, "settings.json")
    if os.path.isfile(path):
        detail = describe_changes(read_json(path), settings)
        if detail:
            raise ValueError(
                f"{out} was run with other settings ({detail}); its finished runs would be mixed with new ones: "
                "use another --out, or the first call's settings"
            )
        return
    os.makedirs(out, exist_ok=True)
    atomic_write_text(path, json.dumps(settings, indent=2))


def overrides_text(overrides: Optional[Dict]) -> str:
    """`` (k=v, ...)`` for the markdown header, empty without overrides."""
    if not overrides:
        return ""
    return " (" + ", ".join(f"{k}={json.dumps(v)}" for k, v in sorted(overrides.items())) + ")"


def results_markdown(summary: Dict, meta: Dict, verdicts: Optional[List[Dict]] = None) -> str:
    """The ablation table: mean +- std over seeds of every proxy sub-score, raster PDMS, L2 3 s, collisions."""
    keys = TABLE_KEYS + ("raster_pdms", "l2_3s", "collision")
    lines = [
        f"Synthetic world (world seed {meta['world_seed']}, {meta['scenes']['train']} train / {meta['scenes']['test']}"
        f" test scenes), tiny preset{overrides_text(meta.get('overrides'))},"
        f" {meta['epochs']} IL epochs (+{meta['rl_epochs']} RL) at batch"
        f" {meta.get('batch_size', 16)}, seeds {meta['seeds']};"
        " mean +- std over seeds. PDMS / EPDMS and their sub-scores are the local proxy from ground-truth geometry,"
        " not the official NAVSIM score.",
        "",
        "| row | " + " | ".join(keys) + " |",
        "|" + "---|" * (len(keys) + 1),
    ]
    for name, m in summary.items():
        cells = [f"{m[k]['mean']:.3f} +- {m[k]['std']:.3f}" for k in keys]
        lines.append(f"| {LABELS.get(name, name)} | " + " | ".join(cells) + " |")
    if verdicts:
        rule = (
            f"helps / hurts: every seed moves the score the same way by more than {VERDICT_TOLERANCE}; no change: no"
            " seed moves it by more; the step's verdict needs both scores to agree"
        )
        lines += ["", f"Each step, paired by seed ({rule}):", ""]
        lines.append(verdicts_markdown(verdicts))
    return "\n".join(lines) + "\n"


def plot_ablation(summary: Dict, path: str) -> str:
    """Bars with error bars (std over seeds) of the proxy PDMS and EPDMS per row."""
    from cophy_agent import viz

    plt = viz.plt
    names = list(summary)
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(max(6.0, 0.7 * len(names) + 2), 3.4))
    for i, key in enumerate(("pdms", "epdms")):
        means = [summary[n][key]["mean"] for n in names]
        stds = [summary[n][key]["std"] for n in names]
        ax.bar(x + (i - 0.5) * 0.38, means, 0.38, yerr=stds, capsize=3, label=f"{key.upper()} (local proxy)")
    ax.set_xticks(x)
    ax.set_xticklabels([LABELS.get(n, n) for n in names], rotation=30, ha="right", fontsize=7)
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7)
    ax.set_title("ablation on the synthetic world (mean +- std over seeds)", fontsize=9)
    fig.tight_layout()
    return viz.save(fig, path)
