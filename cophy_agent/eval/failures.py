"""Where a planner's plans fail: for each test scene whose plan collides with a logged box or leaves the drivable
area (``eval.metrics``' open-loop checks), what it met, whether that lies beyond the BEV window, and whether a safe
candidate was there to choose.

Per failing scene: the agent hit first (its kind, the pose, and where it is now: inside the LiDAR / BEV window ahead
(0 <= x <= ``lidar_max_x``, |y| <= ``lidar_max_y``) or beyond it, where neither the detector nor the imagined maps
hold it); the first pose off the road and whether the footprint's front is then beyond ``lidar_max_x`` (where the
off-road check reads no map); how many of the rolled-out candidates (the shortlist) and of all N candidates neither
collide nor leave the road.  ``census_summary`` counts them (docs/results.md, "Where the nine base runs fail").
"""

from __future__ import annotations

from collections import Counter
from typing import Dict, List, Mapping, Optional, Sequence

import numpy as np
import torch
from torch.utils.data import DataLoader

from cophy_agent.config import CoPhyConfig
from cophy_agent.eval.metrics import SceneGeometry, footprints


def agent_tracks(scene, cfg: CoPhyConfig) -> Dict[str, object]:
    """The scene's agents for the census: ``now`` track token -> (x, y) in the current ego frame, and ``poses``, per
    future pose the (track token, kind) of each box, in the order of ``SceneGeometry.boxes``."""
    cur = scene.scene_metadata.num_history_frames - 1
    ann = scene.frames[cur].annotations
    now = {tok: (float(b[0]), float(b[1])) for tok, b in zip(ann.track_tokens, np.asarray(ann.boxes).reshape(-1, 7))}
    poses = [
        list(zip(f.annotations.track_tokens, f.annotations.names))
        for f in scene.frames[cur + 1 : cur + 1 + cfg.num_poses]
    ]
    return {"now": now, "poses": poses}


def in_window(xy, cfg: CoPhyConfig) -> bool:
    """Whether a current-frame point (x, y) lies in the window ahead that the BEV maps and the forecast cover."""
    return 0.0 <= xy[0] <= cfg.lidar_max_x and abs(xy[1]) <= cfg.lidar_max_y


def classify_failure(
    traj: np.ndarray,
    candidates: np.ndarray,
    rolled: Sequence[int],
    geo,
    tracks: Mapping[str, object],
    cfg: CoPhyConfig,
) -> Optional[Dict]:
    """One scene's failure record, or None where the plan (T, 3) neither collides nor leaves the road.

    ``candidates`` (N, T, 3), ``rolled`` the rolled-out candidates' indices, ``geo`` a ``SceneGeometry`` (or any
    object with its ``boxes`` per pose, ``drivable`` and ``collides`` / ``off_road``), ``tracks`` from
    ``agent_tracks``."""
    fps = footprints(traj, cfg)
    hit = None
    for k, (fp, boxes) in enumerate(zip(fps, geo.boxes)):
        touched = [i for i, box in enumerate(boxes) if fp.intersects(box)]
        if touched:
            token, kind = tracks["poses"][k][touched[0]]
            now = tracks["now"].get(token)
            hit = {"pose": k, "kind": kind, "now": now, "in_window_now": now is not None and in_window(now, cfg)}
            break
    off = [k for k, fp in enumerate(fps) if not geo.drivable.contains(fp)]
    if hit is None and not off:
        return None
    safe = [not geo.collides(c, cfg) and not geo.off_road(c, cfg) for c in candidates]
    return {
        "collision": hit is not None,
        "hit": hit,
        "off_road": bool(off),
        "off_pose": off[0] if off else None,
        "off_beyond_window": bool(off) and float(traj[off[0], 0]) + cfg.ego_front > cfg.lidar_max_x,
        "safe_rolled": int(sum(safe[j] for j in rolled)),
        "safe_all": int(sum(safe)),
        "rolled": len(rolled),
        "candidates": len(candidates),
    }


@torch.no_grad()
def failure_census(agent, dataset, scene_loader, families: Optional[Mapping[str, str]] = None, batch_size: int = 8):
    """The failure records of a trained CoPhy ``agent`` on a cached ``dataset`` (features, targets with ``token``)
    whose scenes ``scene_loader`` serves: ``{"scenes": n, "failures": [record with token and family], "summary"}``.
    Batched as ``eval.metrics.predict`` plans, so its collisions and departures are the evaluation's.  With the
    safety check (``safety_top_k``) a record also says whether it passed over the order's first candidate
    (``walked_past_first``) and whether the chosen one was imagined safe (``imagined_safe``)."""
    agent.eval()
    cfg = agent.config
    device = next(agent.parameters()).device
    failures: List[Dict] = []
    count = 0
    for features, targets in DataLoader(dataset, batch_size=batch_size, shuffle=False):
        out = agent.model({k: v.to(device) for k, v in features.items()})
        trajs, cands = out["trajectory"].cpu().numpy(), out["candidates"].cpu().numpy()  # (B, T, 3), (B, N, T, 3)
        hazard = out["safety_hazard"].float().cpu().numpy() if "safety_hazard" in out else None  # (B, k), NaN: unread
        rolled = agent.model.rolled(out).cpu().numpy()  # (B, R): the shortlist, or all N
        for i, token in enumerate(targets["token"]):
            count += 1
            scene = scene_loader.get_scene_from_token(token)
            record = classify_failure(
                trajs[i].astype(np.float64),
                cands[i].astype(np.float64),
                rolled[i].tolist(),
                SceneGeometry(scene, cfg),
                agent_tracks(scene, cfg),
                cfg,
            )
            if record is not None:
                if hazard is not None:  # the safety check: passed over the order's first? chose an imagined-safe one?
                    read = hazard[i][~np.isnan(hazard[i])]
                    record["walked_past_first"] = bool(read[0] >= 1.0)
                    record["imagined_safe"] = bool(read.min() < 1.0)
                failures.append({"token": token, "family": (families or {}).get(token, ""), **record})
    if count == 0:
        raise ValueError("failure_census got an empty dataset: pass the tokens of a non-empty split")
    return {"scenes": count, "failures": failures, "summary": census_summary(failures)}


def census_summary(failures: Sequence[Mapping]) -> Dict[str, int]:
    """Counts over failure records: collisions (and those with an agent beyond the window now), departures from the
    road (and those beyond the window), where a safe candidate was (rolled out / only among all N / none), and (with
    the safety check) how often the chosen plan was imagined safe and the check passed over the first candidate."""
    c: Counter = Counter()
    for r in failures:
        c["failing_scenes"] += 1
        if r["collision"]:
            c["collisions"] += 1
            c["collisions_agent_beyond_window"] += not r["hit"]["in_window_now"]
        if r["off_road"]:
            c["off_road"] += 1
            c["off_road_beyond_window"] += bool(r["off_beyond_window"])
        c["imagined_safe"] += bool(r.get("imagined_safe"))
        c["walked_past_first"] += bool(r.get("walked_past_first"))
        key = "safe_rolled_out" if r["safe_rolled"] else ("safe_only_not_rolled_out" if r["safe_all"] else "safe_none")
        c[key] += 1
    keys = ("failing_scenes", "collisions", "collisions_agent_beyond_window", "off_road", "off_road_beyond_window")
    keys += ("safe_rolled_out", "safe_only_not_rolled_out", "safe_none", "imagined_safe", "walked_past_first")
    return {k: int(c[k]) for k in keys}


def census_markdown(result: Mapping) -> str:
    """The census as markdown: one row per failing scene, then the summary."""
    lines = [
        "| scene | family | collision: kind (pose, now at) | off-road: pose (front beyond the window) | "
        "safe candidates: rolled out / all |",
        "|---|---|---|---|---|",
    ]
    for r in result["failures"]:
        hit = r["hit"]
        where = "" if hit is None else "beyond" if not hit["in_window_now"] else "in the window"
        coll = "" if hit is None else f"{hit['kind']} (pose {hit['pose']}, {where})"
        off = "" if not r["off_road"] else f"pose {r['off_pose']} ({'yes' if r['off_beyond_window'] else 'no'})"
        safe = f"{r['safe_rolled']} of {r['rolled']} / {r['safe_all']} of {r['candidates']}"
        lines.append(f"| {r['token']} | {r['family']} | {coll} | {off} | {safe} |")
    s = result["summary"]
    lines.append("")
    lines.append(
        f"{s['failing_scenes']} of {result['scenes']} scenes fail: {s['collisions']} collide "
        f"({s['collisions_agent_beyond_window']} with an agent beyond the window now), {s['off_road']} leave the road "
        f"({s['off_road_beyond_window']} with the front beyond the window); a safe candidate was rolled out in "
        f"{s['safe_rolled_out']}, only among the others in {s['safe_only_not_rolled_out']}, "
        f"nowhere in {s['safe_none']}; the chosen plan was imagined safe in {s['imagined_safe']} (the safety check "
        f"passed over the first candidate in {s['walked_past_first']})."
    )
    return "\n".join(lines)
