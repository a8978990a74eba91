"""Compare the local PDMS / EPDMS proxy with NAVSIM's official scores on an exported synthetic world.

Run it in a NAVSIM environment (it loads the exported test split with NAVSIM's ``SceneLoader``)::

    python scripts/compare_proxy_navsim.py --data OPENSCENE_DATA_ROOT --checkpoint CKPT \\
        --pdms cophy=PDMS.csv --pdms constant_velocity=CV_V11.csv --pdms human=HUMAN_V11.csv \\
        --epdms cophy=EPDMS.csv --epdms constant_velocity=CV_MAIN.csv --epdms human=HUMAN_MAIN.csv \\
        --out OUT_DIR

The planners are the CoPhy checkpoint (tiny preset unless ``--preset paper``; vocabulary from the
checkpoint), NAVSIM's ``ConstantVelocityAgent`` and the logged human trajectory, each planned on NAVSIM's
``AgentInput`` of every test token (the inputs NAVSIM's scorer gave them).  The proxy
(``cophy_agent.eval.proxy_score``) scores the same trajectories twice:

* on NAVSIM's ``Scene`` (nuPlan map read back from the exported GPKG), and
* on the regenerated in-memory synthetic scenes (``SyntheticMap``), from the seed and counts in
  ``cophy_splits.json``; the second scene of a test log starts one frame later, so its record is shifted
  by one frame.  The export translates scenes, but the proxy works in the current ego frame.

``OUT_DIR`` gets ``per_token.csv`` (one row per planner and token: official and proxy sub-scores),
``summary.json`` (means, correlations, sub-score agreement) and ``summary.md`` (the tables).  The proxy is
not the official NAVSIM score: see docs/proxy_score.md.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import inspect
import json
import math
import os
import sys
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence

import numpy as np

from cophy_agent.io_utils import read_json

# official CSV column -> proxy key, for each NAVSIM version
V11_COLUMNS = {
    "no_at_fault_collisions": "nc",
    "drivable_area_compliance": "dac",
    "ego_progress": "ep",
    "time_to_collision_within_bound": "ttc",
    "comfort": "c",
    "driving_direction_compliance": "ddc",
    "score": "pdms",
}
MAIN_COLUMNS = {
    "no_at_fault_collisions": "nc",
    "drivable_area_compliance": "dac",
    "driving_direction_compliance": "ddc",
    "traffic_light_compliance": "tl",
    "ego_progress": "ep",
    "time_to_collision_within_bound": "ttc",
    "lane_keeping": "lk",
    "history_comfort": "hc",
    "two_frame_extended_comfort": "ec",
    "score": "epdms",
}
CONTINUOUS = ("ep", "pdms", "epdms")


def _pairs(items: Sequence[str], flag: str) -> Dict[str, str]:
    out = {}
    for item in items:
        if "=" not in item:
            raise SystemExit(f"{flag} takes PLANNER=CSV, got {item!r}")
        planner, path = item.split("=", 1)
        out[planner] = path
    return out


def read_navsim_csv(path: str, columns: Mapping[str, str]) -> Dict[str, Dict[str, float]]:
    """token -> {proxy key: official value} (NaN where NAVSIM left the cell empty); drops the average row."""
    rows: Dict[str, Dict[str, float]] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            token = row["token"]
            if token.startswith("average"):
                continue
            rows[token] = {
                key: float(row[col]) if row.get(col) not in (None, "") else math.nan for col, key in columns.items()
            }
    return rows


# ----------------------------------------------------------------------------- statistics
def _ranks(x: np.ndarray) -> np.ndarray:
    order = np.argsort(x, kind="mergesort")
    ranks = np.empty(len(x), dtype=np.float64)
    ranks[order] = np.arange(len(x), dtype=np.float64)
    for value in np.unique(x):  # average ranks of ties
        tie = x == value
        ranks[tie] = ranks[tie].mean()
    return ranks


def pearson(a: Sequence[float], b: Sequence[float]) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    keep = np.isfinite(a) & np.isfinite(b)
    a, b = a[keep], b[keep]
    if len(a) < 3 or a.std() == 0 or b.std() == 0:
        return math.nan
    return float(np.corrcoef(a, b)[0, 1])


def spearman(a: Sequence[float], b: Sequence[float]) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    keep = np.isfinite(a) & np.isfinite(b)
    return pearson(_ranks(a[keep]), _ranks(b[keep])) if keep.sum() >= 3 else math.nan


def agreement(official: Sequence[float], proxy: Sequence[float]) -> Dict[str, float]:
    """Sub-score agreement over tokens where NAVSIM gives a value: equal values (binary / 0.5 scores),
    and how often each side alone fails (< 1); continuous scores get their mean absolute difference."""
    o, p = np.asarray(official, dtype=np.float64), np.asarray(proxy, dtype=np.float64)
    keep = np.isfinite(o)
    o, p = o[keep], p[keep]
    return {
        "n": int(len(o)),
        "equal": float(np.mean(np.isclose(o, p))) if len(o) else math.nan,
        "official_fail": int(np.sum(o < 1 - 1e-9)),
        "proxy_fail": int(np.sum(p < 1 - 1e-9)),
        "official_only_fail": int(np.sum((o < 1 - 1e-9) & (p >= 1 - 1e-9))),
        "proxy_only_fail": int(np.sum((p < 1 - 1e-9) & (o >= 1 - 1e-9))),
        "mean_abs_diff": float(np.mean(np.abs(o - p))) if len(o) else math.nan,
        "official_mean": float(np.mean(o)) if len(o) else math.nan,
        "proxy_mean": float(np.mean(p)) if len(p) else math.nan,
    }


# ----------------------------------------------------------------------------- scenes
def navsim_scene_loader(data: str, sensor_config):
    """NAVSIM's SceneLoader on the exported test split (v1.1 and main constructors)."""
    from navsim.common.dataclasses import SceneFilter, SensorConfig
    from navsim.common.dataloader import SceneLoader

    from cophy_agent.synthetic.openscene_export import TEST_SPLIT

    sensor_config = sensor_config if sensor_config is not None else SensorConfig.build_no_sensors()
    scene_filter = SceneFilter(num_history_frames=4, num_future_frames=10, frame_interval=1, has_route=True)
    kwargs = dict(
        data_path=Path(data) / "navsim_logs" / TEST_SPLIT, scene_filter=scene_filter, sensor_config=sensor_config
    )
    blobs = Path(data) / "sensor_blobs" / TEST_SPLIT
    if "original_sensor_path" in inspect.signature(SceneLoader.__init__).parameters:
        kwargs["original_sensor_path"] = blobs
    else:
        kwargs["sensor_blobs_path"] = blobs
    return SceneLoader(**kwargs)


def shifted_record(record, k: int):
    """The record seen from ``k`` frames later (the k-th scene of an exported log with frame_interval 1)."""
    if k == 0:
        return record
    cur = record.num_history_frames - 1
    return dataclasses.replace(
        record,
        token=record.frame_tokens[cur + k],
        frame_tokens=record.frame_tokens[k:],
        timestamps=record.timestamps[k:],
        ego_poses=record.ego_poses[k:],
        ego_velocity=record.ego_velocity[k:],
        ego_acceleration=record.ego_acceleration[k:],
        actor_poses=record.actor_poses[:, k:],
        actor_speeds=record.actor_speeds[:, k:],
    )


class SyntheticTestLoader:
    """The in-memory synthetic scenes of the export's test tokens (``get_scene_from_token``)."""

    def __init__(self, data: str):
        from cophy_agent.config import SyntheticWorldConfig
        from cophy_agent.synthetic.openscene_export import EXTRA_FRAMES, exported_records, read_splits

        splits = read_splits(data)
        self.cfg = SyntheticWorldConfig(camera_hw=tuple(splits["camera_hw"]))
        self.records = {}
        for record in exported_records(self.cfg, int(splits["seed"]), splits["counts"]):
            if record.split == "test":
                for k in range(EXTRA_FRAMES + 1):
                    shifted = shifted_record(record, k)
                    self.records[shifted.token] = shifted
        self.simulation_cfg = self.cfg.replace(num_future_frames=self.cfg.num_future_frames + EXTRA_FRAMES)
        missing = set(splits["tokens"]["test"]) - set(self.records)
        if missing:
            raise ValueError(f"{len(missing)} test tokens of cophy_splits.json were not regenerated")

    @property
    def tokens(self) -> List[str]:
        return list(self.records)

    def get_scene_from_token(self, token: str):
        from cophy_agent.synthetic.world import record_to_scene

        return record_to_scene(self.records[token], self.simulation_cfg)


# ----------------------------------------------------------------------------- planners
def plan_all(loader, tokens: Sequence[str], agent) -> Dict[str, Dict[str, np.ndarray]]:
    """planner -> token -> (8, 3) poses in the current ego frame, planned on NAVSIM's AgentInput."""
    try:
        from navsim.agents.constant_velocity_agent import ConstantVelocityAgent

        cv_agent = ConstantVelocityAgent()
    except ImportError:  # pragma: no cover - the script runs in a NAVSIM environment
        cv_agent = None
    out: Dict[str, Dict[str, np.ndarray]] = {"cophy": {}, "constant_velocity": {}, "human": {}}
    for i, token in enumerate(tokens):
        scene = loader.get_scene_from_token(token)
        agent_input = scene.get_agent_input()
        out["cophy"][token] = np.asarray(agent.compute_trajectory(agent_input).poses, dtype=np.float64)
        if cv_agent is not None:
            out["constant_velocity"][token] = np.asarray(cv_agent.compute_trajectory(agent_input).poses, np.float64)
        else:
            v = float(np.linalg.norm(agent_input.ego_statuses[-1].ego_velocity))
            out["constant_velocity"][token] = np.array([[0.5 * (j + 1) * v, 0.0, 0.0] for j in range(8)])
        out["human"][token] = np.asarray(scene.get_future_trajectory(8).poses, dtype=np.float64)
        print(f"\rplanned {i + 1}/{len(tokens)}", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    return out


def track_plans(predictions: Mapping[str, np.ndarray], metric_cache: str) -> Dict[str, np.ndarray]:
    """token -> the plan as NAVSIM's PDMSimulator (LQR, kinematic bicycle, 10 Hz) drives it from the metric
    cache's ego state, sampled back at 0.5 s, in the current ego frame."""
    import lzma
    import pickle

    from navsim.common.dataclasses import Trajectory
    from navsim.common.dataloader import MetricCacheLoader
    from navsim.evaluate.pdm_score import get_trajectory_as_array, transform_trajectory
    from navsim.planning.simulation.planner.pdm_planner.simulation.pdm_simulator import PDMSimulator
    from navsim.planning.simulation.planner.pdm_planner.utils.pdm_enums import StateIndex
    from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling

    from cophy_agent.geometry import global_to_local

    proposal_sampling = TrajectorySampling(num_poses=40, interval_length=0.1)  # NAVSIM's scoring default
    simulator = PDMSimulator(proposal_sampling)
    sampling = TrajectorySampling(num_poses=8, interval_length=0.5)
    loader = MetricCacheLoader(Path(metric_cache))
    out = {}
    for token, poses in predictions.items():
        with lzma.open(loader.metric_cache_paths[token], "rb") as f:
            cache = pickle.load(f)
        ego = cache.ego_state
        traj = transform_trajectory(Trajectory(np.asarray(poses, dtype=np.float32), sampling), ego)
        states = get_trajectory_as_array(traj, proposal_sampling, ego.time_point)
        sim = simulator.simulate_proposals(states[None], ego)[0]
        sim = sim[5::5, [StateIndex.X, StateIndex.Y, StateIndex.HEADING]]
        out[token] = global_to_local(sim, np.array([ego.rear_axle.x, ego.rear_axle.y, ego.rear_axle.heading]))
    return out


def proxy_rows(predictions: Mapping[str, np.ndarray], loader, cfg) -> Dict[str, Dict[str, float]]:
    from cophy_agent.eval.proxy_score import ProxyGeometry, trajectory_proxy_scores

    return {
        token: trajectory_proxy_scores(traj, ProxyGeometry(loader.get_scene_from_token(token), cfg), cfg)
        for token, traj in predictions.items()
    }


# ----------------------------------------------------------------------------- report
def _fmt(x: float) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.3f}"


def compare(
    official: Mapping[str, Mapping[str, Dict[str, float]]],
    proxy: Mapping[str, Dict[str, Dict[str, float]]],
    subs: Sequence[str],
    total: str,
) -> Dict:
    """official: planner -> token -> values; proxy: planner -> token -> proxy row."""
    out: Dict = {"per_planner": {}, "pooled": {}}
    pooled_o, pooled_p = [], []
    for planner, rows in official.items():
        tokens = [t for t in rows if t in proxy.get(planner, {})]
        o = [rows[t][total] for t in tokens]
        p = [proxy[planner][t][total] for t in tokens]
        pooled_o += o
        pooled_p += p
        entry = {
            "tokens": len(tokens),
            "official": float(np.mean(o)),
            "proxy": float(np.mean(p)),
            "pearson": pearson(o, p),
            "spearman": spearman(o, p),
            "sub": {s: agreement([rows[t][s] for t in tokens], [proxy[planner][t][s] for t in tokens]) for s in subs},
        }
        entry["sub"]["ep"]["pearson"] = pearson(
            [rows[t]["ep"] for t in tokens], [proxy[planner][t]["ep"] for t in tokens]
        )
        out["per_planner"][planner] = entry
    out["pooled"] = {
        "n": len(pooled_o),
        "pearson": pearson(pooled_o, pooled_p),
        "spearman": spearman(pooled_o, pooled_p),
    }
    return out


def markdown(summary: Dict) -> str:
    lines = [
        "| planner | NAVSIM PDMS v1.1 | proxy PDMS | NAVSIM EPDMS main | proxy EPDMS | tokens |",
        "|---|---|---|---|---|---|",
    ]
    v11, main = summary["v11"]["per_planner"], summary["main"]["per_planner"]
    for planner in v11:
        a, b = v11[planner], main.get(planner, {})
        lines.append(
            f"| {planner} | {_fmt(a['official'])} | {_fmt(a['proxy'])} | {_fmt(b.get('official'))} | "
            f"{_fmt(b.get('proxy'))} | {a['tokens']} |"
        )
    lines += [
        "",
        "| planner | PDMS Pearson | PDMS Spearman | EPDMS Pearson | EPDMS Spearman | EP Pearson (v1.1 / main) |",
    ]
    lines.append("|---|---|---|---|---|---|")
    for planner in v11:
        a, b = v11[planner], main.get(planner, {})
        lines.append(
            f"| {planner} | {_fmt(a['pearson'])} | {_fmt(a['spearman'])} | {_fmt(b.get('pearson'))} | "
            f"{_fmt(b.get('spearman'))} | {_fmt(a['sub']['ep']['pearson'])} / {_fmt(b['sub']['ep']['pearson'])} |"
        )
    for version in ("v11", "main"):
        pooled = summary[version]["pooled"]
        lines.append(
            f"| pooled ({version}, {pooled['n']} plans) | "
            + (
                f"{_fmt(pooled['pearson'])} | {_fmt(pooled['spearman'])} | | | |"
                if version == "v11"
                else f"| | {_fmt(pooled['pearson'])} | {_fmt(pooled['spearman'])} | |"
            )
        )
    for version, title in (("v11", "NAVSIM v1.1"), ("main", "NAVSIM main")):
        per = summary[version]["per_planner"]
        subs = list(next(iter(per.values()))["sub"])
        lines += [
            "",
            f"Sub-scores vs {title}: official mean / proxy mean, tokens with equal values "
            "(EP: mean absolute difference)",
            "",
        ]
        lines.append("| planner | " + " | ".join(subs) + " |")
        lines.append("|" + "---|" * (len(subs) + 1))
        for planner, entry in per.items():
            cells = []
            for s in subs:
                a = entry["sub"][s]
                tail = (
                    f"MAD {_fmt(a['mean_abs_diff'])}" if s in CONTINUOUS else f"{round(a['equal'] * a['n'])}/{a['n']}"
                )
                cells.append(f"{_fmt(a['official_mean'])} / {_fmt(a['proxy_mean'])}, {tail}")
            lines.append(f"| {planner} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", required=True, help="OPENSCENE_DATA_ROOT of the export (holds cophy_splits.json)")
    parser.add_argument("--checkpoint", required=True, help="CoPhy checkpoint that NAVSIM scored")
    parser.add_argument("--preset", default="tiny", choices=("tiny", "paper"))
    parser.add_argument("--pdms", action="append", default=[], help="PLANNER=CSV of NAVSIM v1.1 run_pdm_score.py")
    parser.add_argument("--epdms", action="append", default=[], help="PLANNER=CSV of NAVSIM main (one stage)")
    parser.add_argument(
        "--scenes",
        default="both",
        choices=("navsim", "synthetic", "both"),
        help="which scenes the proxy reads (the report uses the first; both: also compares them)",
    )
    parser.add_argument(
        "--metric-cache",
        default="",
        help="NAVSIM metric cache of the test split: also score each plan as NAVSIM's LQR tracker drives it",
    )
    parser.add_argument("--out", required=True, help="output folder")
    args = parser.parse_args(argv)

    from cophy_agent.agent import CoPhyAgent
    from cophy_agent.config import CoPhyConfig

    os.makedirs(args.out, exist_ok=True)
    official_v11 = {p: read_navsim_csv(path, V11_COLUMNS) for p, path in _pairs(args.pdms, "--pdms").items()}
    official_main = {p: read_navsim_csv(path, MAIN_COLUMNS) for p, path in _pairs(args.epdms, "--epdms").items()}
    cfg = CoPhyConfig.preset(args.preset)
    agent = CoPhyAgent(cfg, checkpoint_path=args.checkpoint)  # vocabulary from the checkpoint
    agent.initialize()
    navsim_loader = navsim_scene_loader(args.data, agent.get_sensor_config())
    tokens = sorted(navsim_loader.tokens)
    expected = set(read_json(os.path.join(args.data, "cophy_splits.json"))["tokens"]["test"])
    csv_tokens = {t for rows in list(official_v11.values()) + list(official_main.values()) for t in rows}
    print(
        f"{len(tokens)} NAVSIM test tokens; cophy_splits.json: {len(expected)}; CSVs: {len(csv_tokens)}; "
        f"NAVSIM == export: {set(tokens) == expected}; CSV tokens covered: {csv_tokens <= set(tokens)}",
        file=sys.stderr,
    )
    predictions = plan_all(navsim_loader, tokens, agent)
    np.savez(
        os.path.join(args.out, "predictions.npz"),
        **{f"{p}/{t}": traj for p, per in predictions.items() for t, traj in per.items()},
    )

    sources = {}
    if args.scenes in ("navsim", "both"):
        sources["navsim"] = navsim_scene_loader(args.data, None)
    if args.scenes in ("synthetic", "both"):
        sources["synthetic"] = SyntheticTestLoader(args.data)
    proxies = {
        name: {p: proxy_rows(per, loader, cfg) for p, per in predictions.items()} for name, loader in sources.items()
    }
    primary = next(iter(proxies))
    proxy = proxies[primary]
    tracked = {}
    if args.metric_cache:
        tracked_plans = {p: track_plans(per, args.metric_cache) for p, per in predictions.items()}
        np.savez(
            os.path.join(args.out, "tracked.npz"),
            **{f"{p}/{t}": traj for p, per in tracked_plans.items() for t, traj in per.items()},
        )
        tracked = {p: proxy_rows(per, sources[primary], cfg) for p, per in tracked_plans.items()}

    subs_v11 = ("nc", "dac", "ep", "ttc", "c", "ddc")
    subs_main = ("nc", "dac", "ddc", "tl", "ep", "ttc", "lk", "hc", "ec")
    summary = {
        "proxy_scenes": primary,
        "v11": compare(official_v11, proxy, subs_v11, "pdms"),
        "main": compare(official_main, proxy, subs_main, "epdms"),
    }
    if tracked:  # the proxy on the LQR-tracked plans
        summary["tracked"] = {
            "v11": compare(official_v11, tracked, subs_v11, "pdms"),
            "main": compare(official_main, tracked, subs_main, "epdms"),
        }
    if len(proxies) == 2:  # the proxy on NAVSIM's scenes vs on the in-memory scenes
        a, b = proxies["navsim"], proxies["synthetic"]
        summary["navsim_vs_synthetic_scenes"] = {
            p: {
                k: float(max(abs(a[p][t][k] - b[p][t][k]) for t in a[p]))
                for k in ("pdms", "epdms", "nc", "dac", "ep", "ttc", "c", "ddc", "tl", "lk", "ec")
            }
            for p in a
        }
    with open(os.path.join(args.out, "per_token.csv"), "w", newline="") as f:
        writer = csv.writer(f)
        keys = ["pdms", "epdms", "nc", "dac", "ep", "ttc", "c", "ddc", "tl", "lk", "hc", "ec"]
        writer.writerow(
            ["planner", "token"]
            + [f"v11_{k}" for k in V11_COLUMNS.values()]
            + [f"main_{k}" for k in MAIN_COLUMNS.values()]
            + [f"proxy_{k}" for k in keys]
        )
        for planner, per in proxy.items():
            for token in tokens:
                o1 = official_v11.get(planner, {}).get(token, {})
                o2 = official_main.get(planner, {}).get(token, {})
                writer.writerow(
                    [planner, token]
                    + [o1.get(k, "") for k in V11_COLUMNS.values()]
                    + [o2.get(k, "") for k in MAIN_COLUMNS.values()]
                    + [per[token][k] for k in keys]
                )
    text = markdown(summary)
    if tracked:
        text += "\n\nThe proxy on the plans as NAVSIM's LQR tracker drives them (--metric-cache):\n\n"
        text += markdown(summary["tracked"])
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2, default=float)
    with open(os.path.join(args.out, "summary.md"), "w") as f:
        f.write(text + "\n")
    print(text)
    if "navsim_vs_synthetic_scenes" in summary:
        print("\nmax |proxy on NAVSIM scenes - proxy on in-memory scenes|:")
        print(json.dumps(summary["navsim_vs_synthetic_scenes"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
