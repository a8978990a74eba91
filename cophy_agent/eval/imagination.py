"""How well the world model foresees: imagined vs ground-truth maps, collisions and rewards of CoPhy's candidates.

For each scene, the selected candidate and ``candidates_per_scene - 1`` random others are rolled out by the
world model (the plan's own rollout) and their K imagined maps decoded.  Against the ground truth:

* **map IoU** per class (vehicle, pedestrian, static object, road) and imagined step, of the imagined argmax
  map vs the world-model target M_k^j (``losses.world_model_targets``: the future scene in the current ego
  frame with candidate j's ego box), separately for the selected and for the random candidates;
* **imagined collision score vs ground-truth NC**: the score is the highest obstacle probability under the ego
  footprint over the plan's poses (``collision_scores``, the soft form of R_NC, what the safety check reads); its
  AUROC against the ground-truth collision label (R_NC on the ground-truth maps = 0), pooled over every candidate
  of every scene, and the mean of the within-scene AUROCs where a scene has both colliding and free candidates;
  with ``collision_probe`` the same for the probe's probability (what the imagined states know, read by a trained
  probe, against what the decoder draws);
* **imagined drivable score vs ground-truth DAC** likewise (lowest drivable probability under the shrunk
  footprint on the decoded current map);
* with the scenes (``scene_loader``) and ``agent_forecast``, the collision AUROC once more with the **logged
  agents in place of the forecast** (``logged_forecast``: the boxes of the agents inside the LiDAR window now,
  moved at their logged velocity, drawn as the forecast draws its boxes): what a perfect detector and motion
  estimate would give the same decoded maps, the ceiling of the forecast's part (docs/results.md);
* **within-scene Spearman** of imagined vs ground-truth R_phy (selection and GRPO rank candidates inside a
  scene), averaged over scenes whose rewards are not constant.
"""

from __future__ import annotations

from typing import Dict, Sequence

import numpy as np
import torch
from scipy.stats import spearmanr
from sklearn.metrics import roc_auc_score
from torch.utils.data import DataLoader
from tqdm import tqdm

from cophy_agent.data.features import status_velocity
from cophy_agent.eval.metrics import SceneGeometry
from cophy_agent.eval.rewards_eval import scoring_config, to_device
from cophy_agent.losses import world_model_targets
from cophy_agent.model.agent_forecast import forecast_occupancy, with_occupancy
from cophy_agent.model.cophy import gather_candidates
from cophy_agent.rl.rewards import (
    bev_pixel_index,
    collision_scores,
    ground_truth_rewards,
    offroad_scores,
    physical_rewards,
)

IOU_CLASSES: Sequence[str] = ("vehicle", "pedestrian", "static_object", "road")


# ----------------------------------------------------------------------------- building blocks
def class_iou_counts(pred: torch.Tensor, target: torch.Tensor, class_id: int) -> np.ndarray:
    """Intersection and union pixel counts of one class: class-id maps pred, target (..., H, W) -> (2,)."""
    p, t = pred == class_id, target == class_id
    return np.array([float((p & t).sum()), float((p | t).sum())])


def auroc(labels: np.ndarray, scores: np.ndarray) -> float:
    """Area under the ROC curve of ``scores`` for binary ``labels``; NaN when only one class is present."""
    labels = np.asarray(labels).astype(bool)
    if labels.all() or not labels.any():
        return float("nan")
    return float(roc_auc_score(labels, np.asarray(scores, dtype=np.float64)))


def within_scene_auroc(labels: np.ndarray, scores: np.ndarray) -> Dict[str, float]:
    """Mean AUROC over scenes (rows of (scenes, candidates) arrays) that have both classes, and how many do."""
    values = [auroc(lab, sc) for lab, sc in zip(labels, scores)]
    values = [v for v in values if np.isfinite(v)]
    return {"mean": float(np.mean(values)) if values else float("nan"), "scenes": len(values)}


def within_scene_spearman(imagined: np.ndarray, truth: np.ndarray) -> Dict[str, float]:
    """Mean Spearman correlation over scenes (rows of (scenes, candidates) arrays) where neither side is
    constant, and how many such scenes there are."""
    values = []
    for a, b in zip(imagined, truth):
        if np.ptp(a) > 0 and np.ptp(b) > 0:
            values.append(float(spearmanr(a, b).statistic))
    return {"mean": float(np.mean(values)) if values else float("nan"), "scenes": len(values)}


def forecast_hits(pred: torch.Tensor, keep: torch.Tensor, truth: torch.Tensor, labels: torch.Tensor, radius: float):
    """Centre matching of forecast boxes and true agents at one time: pred (B, M, 2) with keep (B, M), truth
    (B, A, 2) with labels (B, A), both in the BEV map's forward window -> counts (true agents, of them with a
    forecast centre within ``radius`` m, forecast boxes, of them with a true agent within ``radius``) as (4,)."""
    d = (pred[:, :, None] - truth[:, None]).norm(dim=-1)  # (B, M, A)
    pair = keep[:, :, None] & labels[:, None] & (d <= radius)
    return np.array(
        [float(labels.sum()), float(pair.any(1).sum()), float(keep.sum()), float(pair.any(2).sum())], dtype=np.float64
    )


def forecast_counts(encoded: Dict, targets: Dict, cfg, radius: float = 1.5) -> np.ndarray:
    """``forecast_hits`` now (the detections) and at every t_k (the boxes moved by their measured motion) against
    ``agent_states`` / ``future_agent_states``, and last the detections now against the agents at least
    ``agent_long_length`` long alone: (K + 2, 4)."""
    boxes, velocity = encoded["agent_boxes"], encoded["agent_velocity"]  # (B, M, 5), (B, M, 2)
    keep = encoded["agent_scores"] >= cfg.agent_score_threshold
    rows = []
    times = (0.0,) + tuple(cfg.wm_step_times)

    def inside(xy: torch.Tensor) -> torch.Tensor:  # points (..., 2) inside the BEV map's window -> bool (...)
        return bev_pixel_index(xy, cfg)[1]

    for k, t in enumerate(times):
        pred = boxes[..., :2] + velocity * t
        if k == 0:
            truth, labels = targets["agent_states"][..., :2], targets["agent_labels"].bool()
        else:
            truth, labels = targets["future_agent_states"][:, k - 1, :, :2], targets["future_agent_labels"][:, k - 1]
        rows.append(forecast_hits(pred, keep & inside(pred), truth, labels.bool() & inside(truth), radius))
    truth, labels = targets["agent_states"], targets["agent_labels"].bool()
    long = labels & inside(truth[..., :2]) & (truth[..., 3] >= cfg.agent_long_length)
    rows.append(forecast_hits(boxes[..., :2], keep & inside(boxes[..., :2]), truth[..., :2], long, radius))
    return np.stack(rows)


# ----------------------------------------------------------------------------- the evaluation
def box_collisions(traj: torch.Tensor, scenes: Sequence, cfg) -> np.ndarray:
    """Whether each trajectory (B, k, T, 3) of the ``scenes`` (B,) meets a logged box at any pose (the open-loop
    collision rate's test, ``eval.metrics.SceneGeometry``) -> bool (B, k)."""
    poses = traj.detach().double().cpu().numpy()
    out = np.zeros(poses.shape[:2], dtype=bool)
    for i, scene in enumerate(scenes):
        geo = SceneGeometry(scene, cfg)
        out[i] = [geo.collides(p, cfg) for p in poses[i]]
    return out


def logged_forecast(scenes: Sequence, cfg) -> torch.Tensor:
    """The forecast occupancy (B, K, C_obs, H, W) that exact detections and motion would give: each scene's
    logged agents of the obstacle classes whose centre lies inside the LiDAR window now (what the detector can
    see), moved at their logged velocity (``Annotations.velocity_3d``, current ego frame) and drawn at score 1
    by ``forecast_occupancy``."""
    names_of = cfg.agent_class_names
    kind = {name: c for c, label in enumerate(cfg.reward_obstacle_classes) for name in names_of[label]}
    rows = []
    for scene in scenes:
        ann = scene.frames[scene.scene_metadata.num_history_frames - 1].annotations
        boxes = np.asarray(ann.boxes, dtype=np.float64).reshape(-1, 7)
        velocity = np.asarray(ann.velocity_3d, dtype=np.float64).reshape(-1, 3)[:, :2]
        keep = [
            i
            for i, name in enumerate(ann.names)
            if name in kind
            and cfg.lidar_min_x <= boxes[i, 0] <= cfg.lidar_max_x
            and cfg.lidar_min_y <= boxes[i, 1] <= cfg.lidar_max_y
        ]
        rows.append((boxes[keep][:, [0, 1, 6, 3, 4]], velocity[keep], [kind[ann.names[i]] for i in keep]))
    m = max(1, max(len(r[2]) for r in rows))
    boxes = torch.zeros(len(rows), m, 5)
    velocity = torch.zeros(len(rows), m, 2)
    classes = torch.zeros(len(rows), m, dtype=torch.long)
    scores = torch.zeros(len(rows), m)
    for b, (box, vel, cls) in enumerate(rows):
        n = len(cls)
        boxes[b, :n], velocity[b, :n] = torch.from_numpy(box).float(), torch.from_numpy(vel).float()
        classes[b, :n], scores[b, :n] = torch.tensor(cls, dtype=torch.long), 1.0
    return forecast_occupancy(boxes, scores, classes, velocity, cfg)


def scored_candidates(selected: torch.Tensor, n: int, k: int, gen: torch.Generator) -> torch.Tensor:
    """The candidates a scene is measured on (B, k): the selected one (B,) first, then k - 1 random others."""
    others = []
    for chosen in selected:
        perm = torch.randperm(n, generator=gen).to(selected.device)
        others.append(perm[perm != chosen][: k - 1])
    return torch.cat([selected[:, None], torch.stack(others)], dim=1)


def add_iou_counts(counts: Dict[str, np.ndarray], probs, traj, future, ids, cfg) -> None:
    """Add the imagined argmax vs M_k^j (the future scene with candidate j's ego box) intersection / union counts
    of candidates ``traj`` (B, k, T, 3) with imagined probabilities (B, k, K, C, H, W) to ``counts`` (group ->
    (classes, K, 2)): the first candidate is the selected one, the rest random."""
    pred_ids = probs.argmax(dim=3)  # (B, k, K, H, W)
    for j in range(traj.shape[1]):
        target = world_model_targets(future, traj[:, j], cfg)  # (B, K, H, W)
        group = counts["selected" if j == 0 else "random"]
        for c, cid in enumerate(ids):
            for step in range(cfg.wm_steps):
                group[c, step] += class_iou_counts(pred_ids[:, j, step], target[:, step], cid)


def summarize(arr: Dict[str, np.ndarray], counts: Dict[str, np.ndarray], hits: np.ndarray, cfg) -> Dict:
    """The JSON-ready result of ``imagination_metrics`` from its per-candidate rows (scenes, k), IoU counts
    and forecast hit counts."""
    tau = cfg.reward_prob_threshold

    def binary(score_key: str, gt_key: str) -> Dict[str, float]:
        return {
            "auroc": auroc(arr[gt_key].ravel(), arr[score_key].ravel()),
            "within_scene_auroc": within_scene_auroc(arr[gt_key], arr[score_key]),
            "gt_rate": float(arr[gt_key].mean()),
            "imagined_rate": float((arr[score_key] >= tau).mean()),
        }

    phy_im, phy_gt = arr["phy_im"].ravel(), arr["phy_gt"].ravel()
    pearson = float(np.corrcoef(phy_im, phy_gt)[0, 1]) if phy_im.std() > 0 and phy_gt.std() > 0 else float("nan")
    iou = {
        group: {
            name: [float(c[i, s, 0] / c[i, s, 1]) if c[i, s, 1] > 0 else float("nan") for s in range(cfg.wm_steps)]
            for i, name in enumerate(IOU_CLASSES)
        }
        for group, c in counts.items()
    }
    forecast = {}
    if hits[:-1, 0].sum() > 0:  # recall: true agents with a forecast centre within 1.5 m; precision: the converse
        long = hits[-1]  # the detections now against the long agents alone (forecast_counts)
        forecast = {
            "times": [0.0] + list(cfg.wm_step_times),
            "recall": [float(h[1] / h[0]) if h[0] else float("nan") for h in hits[:-1]],
            "precision": [float(h[3] / h[2]) if h[2] else float("nan") for h in hits[:-1]],
            "radius_m": 1.5,
            "long_agents": {
                "min_length_m": cfg.agent_long_length,
                "count": int(long[0]),
                "recall_now": float(long[1] / long[0]) if long[0] else float("nan"),
            },
        }
    boxes = {"collision_boxes": binary("coll_score", "coll_box")} if "coll_box" in arr else {}
    if "coll_logged" in arr:
        boxes["collision_logged_forecast"] = binary("coll_logged", "coll_gt")
    if "coll_probe" in arr:  # collision_probe: what the imagined states know of the same collisions
        boxes["collision_probe"] = binary("coll_probe", "coll_gt")
    return {
        **({"forecast": forecast} if forecast else {}),
        **boxes,
        "iou": iou,
        "collision": binary("coll_score", "coll_gt"),
        "offroad": binary("off_score", "off_gt"),
        "spearman_phy": within_scene_spearman(arr["phy_im"], arr["phy_gt"]),
        "pearson_phy": pearson,
        "scenes": int(arr["phy_gt"].shape[0]),
        "candidates_per_scene": int(arr["phy_gt"].shape[1]),
        "step_times": list(cfg.wm_step_times),
    }


@torch.no_grad()
def imagination_metrics(
    agent,
    dataset,
    candidates_per_scene: int = 16,
    batch_size: int = 8,
    seed: int = 0,
    progress: bool = False,
    scene_loader=None,
) -> Dict:
    """World-model foresight metrics of a trained CoPhy ``agent`` on a cached ``dataset`` (see the module
    docstring).  Returns a JSON-ready dict: ``iou`` (group -> class -> per-step list), ``collision`` and
    ``offroad`` (pooled and within-scene AUROC, imagined and ground-truth rates at the reward threshold),
    ``spearman_phy`` (within-scene), ``pearson_phy`` (pooled) and counts.  With ``scene_loader`` (the scenes of
    ``dataset.tokens``) also ``collision_boxes``: the collision score against the logged boxes at every pose
    (``eval.metrics``, as the open-loop collision rate counts them) instead of the ground-truth maps of t_1..t_K."""
    agent.eval()
    cfg, model = scoring_config(agent.config), agent.model
    device = next(agent.parameters()).device
    gen = torch.Generator().manual_seed(seed)
    ids = [cfg.bev_class_ids[c] for c in IOU_CLASSES]
    counts = {g: np.zeros((len(IOU_CLASSES), cfg.wm_steps, 2)) for g in ("selected", "random")}
    rows: Dict[str, list] = {k: [] for k in ("coll_score", "coll_gt", "off_score", "off_gt", "phy_im", "phy_gt")}
    if scene_loader is not None:
        if len(getattr(dataset, "tokens", ())) != len(dataset):
            raise ValueError(
                "imagination_metrics(scene_loader=...) reads each scene's logged boxes by token: pass a cached "
                "dataset with its tokens (data.dataset.cached_dataset), or no scene_loader"
            )
        rows["coll_box"] = []
        if model.agent_detector is not None:
            rows["coll_logged"] = []
        tokens = iter(dataset.tokens)  # the loader below keeps their order
    hits = np.zeros((cfg.wm_steps + 2, 4))  # agent_forecast: counts now, at every t_k, and now for long agents
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False)
    for features, targets in tqdm(loader, desc="imagination", unit="batch", disable=not progress):
        features, targets = to_device(features, device), to_device(targets, device)
        out = model(features, decode_imagined=False)
        cands, rolled = out["candidates"], model.rolled(out)  # (B, N, T, 3), (B, R): the rolled-out ones
        m = rolled.shape[1]
        slots = scored_candidates(model.slots(out, out["selected_index"]), m, min(candidates_per_scene, m), gen)
        index = rolled.gather(1, slots)  # (B, k) candidates, at places ``slots`` of the rollout
        traj = gather_candidates(cands, index)  # (B, k, T, 3)

        decoded = model.decode_candidates(out["wm_states"], slots, out.get("bev_skip")).softmax(dim=3)
        probs = model.with_forecast(out, decoded)  # (B, k, K, C, H, W)
        if "agent_forecast" in out:
            hits += forecast_counts(out, targets, cfg)
        current = out["bev_semantic_map"].softmax(dim=1)  # (B, C, H, W)
        velocity = status_velocity(features["status_feature"])
        add_iou_counts(counts, probs, traj, targets["future_bev_semantic_maps"], ids, cfg)

        gt = ground_truth_rewards(traj, targets, velocity, cfg)
        imagined = physical_rewards(traj, current, probs, velocity, cfg)
        rows["coll_score"].append(collision_scores(traj, current, probs, cfg).cpu().numpy())
        probe = model.probe_probability(out, index)  # (B, k) with collision_probe
        if probe is not None:
            rows.setdefault("coll_probe", []).append(probe.cpu().numpy())
        rows["coll_gt"].append((gt["nc"] < 0.5).cpu().numpy())
        rows["off_score"].append(offroad_scores(traj, current, cfg).cpu().numpy())
        rows["off_gt"].append((gt["dac"] < 0.5).cpu().numpy())
        rows["phy_im"].append(imagined["phy"].cpu().numpy())
        rows["phy_gt"].append(gt["phy"].cpu().numpy())
        if scene_loader is not None:
            scenes = [scene_loader.get_scene_from_token(next(tokens)) for _ in range(len(traj))]
            rows["coll_box"].append(box_collisions(traj, scenes, cfg))
            if "coll_logged" in rows:
                logged = with_occupancy(decoded, logged_forecast(scenes, cfg).to(decoded.device), cfg)
                rows["coll_logged"].append(collision_scores(traj, current, logged, cfg).cpu().numpy())
    return summarize({key: np.concatenate(v, axis=0) for key, v in rows.items()}, counts, hits, cfg)


def imagination_markdown(result: Dict) -> str:
    """The metrics as markdown tables (IoU per class and step; collision / off-road AUROC; Spearman)."""
    steps = [f"t={t:g}s" for t in result["step_times"]]
    lines = ["| candidates | class | " + " | ".join(steps) + " |", "|---|---|" + "---|" * len(steps)]
    for group, classes in result["iou"].items():
        for name, values in classes.items():
            lines.append(f"| {group} | {name} | " + " | ".join(f"{v:.3f}" for v in values) + " |")
    lines += [
        "",
        "| check | AUROC pooled | AUROC within scene (scenes) | GT rate | imagined rate |",
        "|---|---|---|---|---|",
    ]
    for key, label in (
        ("collision", "imagined collision vs GT NC = 0"),
        ("collision_probe", "the collision probe on the imagined states vs GT NC = 0 (a measurement)"),
        ("collision_boxes", "imagined collision vs the logged boxes at every pose"),
        ("collision_logged_forecast", "the same with the logged agents in place of the forecast (its ceiling)"),
        ("offroad", "imagined off-road vs GT DAC = 0"),
    ):
        if key not in result:
            continue
        r = result[key]
        ws = r["within_scene_auroc"]
        lines.append(
            f"| {label} | {r['auroc']:.3f} | {ws['mean']:.3f} ({ws['scenes']}) | {r['gt_rate']:.3f} | "
            f"{r['imagined_rate']:.3f} |"
        )
    if "forecast" in result:
        f = result["forecast"]
        lines += [
            "",
            f"Agent forecast (centres within {f['radius_m']:g} m, BEV window): "
            + ", ".join(
                f"t={t:g}s recall {r:.2f} / precision {p:.2f}"
                for t, r, p in zip(f["times"], f["recall"], f["precision"])
            )
            + f"; agents of {f['long_agents']['min_length_m']:g} m or longer, now: recall "
            + f"{f['long_agents']['recall_now']:.2f} ({f['long_agents']['count']}).",
        ]
    sp = result["spearman_phy"]
    lines += [
        "",
        f"R_phy imagined vs ground truth: within-scene Spearman {sp['mean']:.3f} over {sp['scenes']} scenes, "
        f"pooled Pearson {result['pearson_phy']:.3f} ({result['scenes']} scenes x "
        f"{result['candidates_per_scene']} candidates).",
    ]
    return "\n".join(lines)


@torch.no_grad()
def scene_imagination(agent, features: Dict, targets: Dict, count: int = 4) -> Dict[str, np.ndarray]:
    """For one scene (unbatched features / targets): the selected candidate and ``count - 1`` others, the most
    hazardous of them on ground truth first, with their ground-truth M_k^j and imagined maps (class ids), for
    ``viz.imagination_figure``.  Returns truth / imagined (k, K, H, W), trajectories (k, T, 3), labels."""
    cfg, model = scoring_config(agent.config), agent.model
    agent.eval()
    f = {k: v[None] for k, v in features.items() if torch.is_tensor(v)}
    t = {k: (v[None] if torch.is_tensor(v) else [v]) for k, v in targets.items()}
    out = model(f, decode_imagined=False)
    cands = out["candidates"]  # (1, N, T, 3)
    gt = ground_truth_rewards(cands, t, status_velocity(f["status_feature"]), cfg)
    selected = int(out["selected_index"][0])
    pool = set(model.rolled(out)[0].tolist())  # candidates with a rollout (all N without a shortlist)
    colliding = [int(i) for i in torch.nonzero(gt["nc"][0] < 0.5).flatten() if int(i) != selected and int(i) in pool]
    rest = [int(i) for i in gt["phy"][0].argsort(descending=True) if int(i) in pool - {selected} - set(colliding)]
    picked = ([selected] + colliding[:1] + rest)[:count]
    index = torch.tensor(picked)[None]  # (1, k)
    logits = model.decode_candidates(out["wm_states"], model.slots(out, index), out.get("bev_skip"))
    imagined = model.with_forecast(out, logits.softmax(dim=3))[0].argmax(dim=2)  # (k, K, H, W)
    traj = cands[0, index[0]]  # (k, T, 3)
    truth = torch.cat(
        [world_model_targets(t["future_bev_semantic_maps"], traj[j : j + 1], cfg) for j in range(len(picked))]
    )
    labels = []
    for i in picked:
        kind = "selected" if i == selected else ("colliding" if i in colliding else "candidate")
        labels.append(f"{kind} #{i} (NC {gt['nc'][0, i]:.0f})")
    return {
        "truth": truth.numpy(),
        "imagined": imagined.numpy(),
        "trajectories": traj.numpy(),
        "labels": labels,
        "colliding": bool(colliding),
    }


def example_scene(agent, dataset, count: int = 4) -> Dict[str, np.ndarray]:
    """``scene_imagination`` of the first scene of ``dataset`` where some candidate collides on ground truth (the
    first scene when none does): the picture grid of ``cophy demo`` and ``scripts/eval_imagination.py``."""
    first = None
    for i in range(len(dataset)):
        scene = scene_imagination(agent, *dataset[i], count=count)
        if scene["colliding"]:
            return scene
        if first is None:
            first = scene
    return first
