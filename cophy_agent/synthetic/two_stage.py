"""NAVSIM v2's two-stage (pseudo-simulation) split of the synthetic world: second-stage scenes in NAVSIM's layout.

NAVSIM main scores a two-stage split with ``run_pdm_score.py``: every first-stage scene (a logged scene) has
follow-up scenes that start 4 s later from states a different first-stage plan would have reached, and each
follow-up's score is weighted by how close its start is to where the agent's own plan ended.  NAVSIM ships them
for ``navhard_two_stage`` as ``synthetic_scene_pickles`` (one pickle per scene) with their sensor blobs, rendered by
a neural renderer; the synthetic world renders any ego state, so it writes its own.

For every test log (two first-stage scenes 0.5 s apart: ``prev`` at log frame 3 and ``now`` at frame 4) and every
:data:`VARIANTS` entry, the ego drives a *variant* of the logged expert's run from the ``now`` frame on: offset
sideways from the route (a smooth ramp over the 4 s, back to the route over the 4 s after) or falling behind the
expert along the route (slower through the first stage, then at the expert's speed, that far back).  The other
agents keep their logged (scripted) tracks; NAVSIM's second stage simulates them reactively anyway.  Two
synthetic scenes are cut from each variant run, as NAVSIM's mapping pairs them: ``now`` 4 s after frame 4 (log
frame 12) and ``prev`` 0.5 s earlier (frame 11), for the two-frame comfort term.  A variant whose ego box meets
another agent's box or leaves the drivable area (lanes, lane connectors, intersections) in any frame of its scenes
is left out for that log.

Written under the export root ``DIR`` (NAVSIM main's default ``synthetic_scenes_path`` / ``synthetic_sensor_path``,
so no path override is needed)::

    DIR/navhard_two_stage/synthetic_scene_pickles/<token>.pkl      one synthetic scene (NAVSIM's Scene.load_from_disk)
    DIR/navhard_two_stage/sensor_blobs/<log>/CAM_*/<frame token>.jpg, .../MergedPointCloud/<frame token>.pcd
    DIR/navhard_two_stage/synthetic_scenes_attributes.csv         token, first-stage token, variant, start pose
    DIR/cophy_navsim_configs/train_test_split/synthetic_two_stage_tokens/export.yaml
        the export's tokens for the packaged ``train_test_split=synthetic_two_stage`` config: the first-stage tokens,
        ``reactive_synthetic_initial_tokens`` and ``reactive_all_mapping``; the Hydra search-path plugin finds it
        under ``$OPENSCENE_DATA_ROOT``

A synthetic scene pickle holds what NAVSIM's ``Scene.save_to_disk`` writes: ``scene_metadata`` (with
``corresponding_original_scene``, the log frame at the same time, and ``corresponding_original_initial_token``, the
first-stage scene), ``frames`` (4 history frames, then 8 future frames: the variant run's future, which lets
NAVSIM's ``human_agent`` drive the second stage too; NAVSIM's own scenes keep only the history and put the future
of the other agents in ``extended_detections_tracks``, which is ``None`` here) and the two ``extended_*`` fields.
Tokens have :data:`SYNTHETIC_TOKEN_LENGTH` = 17 characters: NAVSIM's metric caching tells synthetic scenes by it.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import math
import os
import pickle
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import yaml
from shapely.geometry import LineString, Point, Polygon
from shapely.ops import unary_union

from cophy_agent.config import SyntheticWorldConfig
from cophy_agent.io_utils import atomic_write_bytes, atomic_write_text
from cophy_agent.navsim_configs import EXPORT_CONFIG_FOLDER
from cophy_agent.synthetic import roads, sensors
from cophy_agent.synthetic.blobs import LIDAR_FOLDER, camera_folder, encode_jpeg, encode_pcd
from cophy_agent.synthetic.paths import Path
from cophy_agent.synthetic.world import SceneRecord, frame_annotations, render_frame_sensors

TWO_STAGE_SPLIT = "synthetic_two_stage"  # the packaged train_test_split config
SYNTHETIC_ROOT = "navhard_two_stage"  # NAVSIM main's default_dataset_paths folder of synthetic scenes
SCENES_FOLDER = "synthetic_scene_pickles"
BLOBS_FOLDER = "sensor_blobs"
ATTRIBUTES_FILE = "synthetic_scenes_attributes.csv"
HYDRA_CONFIG_FOLDER = EXPORT_CONFIG_FOLDER  # under OPENSCENE_DATA_ROOT; hydra_plugins/cophy_searchpath adds it
TOKENS_GROUP = "synthetic_two_stage_tokens"  # train_test_split/<group>/<option>.yaml, merged into the split
TOKENS_OPTION = "export"
STAGE_FRAMES = 8  # a stage's horizon: 4 s at 2 Hz
SYNTHETIC_TOKEN_LENGTH = 17  # NAVSIM's MetricCacheProcessor: len(token) == 17 is a synthetic scene
NOW_FRAME_OFFSET = 1  # the `now` first-stage scene is one frame after the `prev` one (the log's current frame)
# log frames past the first scene's current frame that the second stage needs: the `now` scene's 4 s, then the
# follow-up's own 4 s of future
FUTURE_FRAMES_NEEDED = NOW_FRAME_OFFSET + 2 * STAGE_FRAMES
_LATERAL_RAMP_PER_METRE = 15.0  # a lateral offset d is reached over at least 15 d metres of travel (<= 5.7 deg)
_DRIVABLE_TOL = 0.05  # metres: the drivable area is grown by this much before the ego box is checked against it


@dataclasses.dataclass(frozen=True)
class Variant:
    """How a follow-up's ego run departs from the logged expert's from the ``now`` frame on.

    ``lateral``: metres to the left of the route (negative: right) at the end of the first stage, reached over the
    first stage and given back over the next 4 s; ``behind``: metres along the route the ego falls behind the expert
    over the first stage (a slower plan: it brakes a little, then keeps the expert's speed that far back).  Both
    ramps are smoothsteps, so the speed and heading change without a jump.
    """

    name: str
    lateral: float = 0.0
    behind: float = 0.0


VARIANTS: Tuple[Variant, ...] = (
    Variant("expert"),
    Variant("left_0.5m", lateral=0.5),
    Variant("right_0.5m", lateral=-0.5),
    Variant("behind_1m", behind=1.0),
    Variant("behind_3m", behind=3.0),
)


def synthetic_token(record: SceneRecord, variant: Variant, frame: int) -> str:
    """The 17-character token of log frame ``frame`` of ``variant``'s run in ``record``'s log."""
    digest = hashlib.sha1(f"two-stage:{record.token}:{variant.name}:{frame}".encode()).hexdigest()
    return digest[:SYNTHETIC_TOKEN_LENGTH]


def first_stage_frames(record: SceneRecord) -> Tuple[int, int]:
    """Log frames of the ``prev`` and ``now`` first-stage scenes (the two scenes of a test log)."""
    prev = record.num_history_frames - 1
    return prev, prev + NOW_FRAME_OFFSET


# ----------------------------------------------------------------------------- the variant run
def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _smoothstep_slope(x: np.ndarray) -> np.ndarray:
    inside = (x > 0.0) & (x < 1.0)
    return np.where(inside, 6.0 * x * (1.0 - x), 0.0)


def _smoothstep_curvature(x: np.ndarray) -> np.ndarray:
    inside = (x > 0.0) & (x < 1.0)
    return np.where(inside, 6.0 - 12.0 * x, 0.0)


def variant_record(record: SceneRecord, variant: Variant, start_frame: int) -> SceneRecord:
    """``record`` with the ego driving ``variant``'s run from ``start_frame`` on (frames before it unchanged).

    The record needs ``start_frame + 2 * STAGE_FRAMES`` frames: the first-stage ramp ends at ``start_frame + 8``
    and a lateral offset returns to the route by ``start_frame + 16``.  Frame tokens become synthetic tokens.
    """
    end, last = start_frame + STAGE_FRAMES, start_frame + 2 * STAGE_FRAMES
    if record.num_frames <= last:
        raise ValueError(
            f"scene {record.token} has {record.num_frames} frames; the second stage from frame {start_frame} needs "
            f"{last + 1} (simulate the test records with num_future_frames >= {FUTURE_FRAMES_NEEDED})"
        )
    tokens = [synthetic_token(record, variant, k) for k in range(record.num_frames)]
    if variant.lateral == 0.0 and variant.behind == 0.0:
        return dataclasses.replace(record, frame_tokens=tokens)  # the logged expert's run, as logged
    route = Path(record.route)
    line = LineString(route.points)
    times = (np.asarray(record.timestamps, dtype=np.float64) - record.timestamps[0]) * 1e-6  # (F,) seconds
    f = np.arange(start_frame, record.num_frames)  # (N,) the frames that change
    s = np.array([line.project(Point(p[:2])) for p in record.ego_poses[f]])  # (N,) the expert on its route
    speed = record.ego_velocity[f, 0].astype(np.float64)  # (N,)
    accel = record.ego_acceleration[f, 0].astype(np.float64)  # (N,)
    poses = record.ego_poses.copy()
    velocity = record.ego_velocity.copy()
    acceleration = record.ego_acceleration.copy()
    duration = times[end] - times[start_frame]
    x = (times[f] - times[start_frame]) / duration  # (N,) 0 -> 1 over the first stage
    if variant.behind > 0.0:
        # s' = s - D w(t): w' and w'' give the speed and acceleration changes; D is capped so the ego never rolls
        # backwards (a slow expert leaves little room to fall behind)
        rate = _smoothstep_slope(x) / duration  # (N,) w'(t)
        room = np.min(np.where(rate > 0, speed / np.maximum(rate, 1e-9), np.inf))
        behind = min(variant.behind, float(room))
        s_var = s - behind * _smoothstep(x)
        speed = speed - behind * rate
        accel = accel - behind * _smoothstep_curvature(x) / duration**2
    else:
        s_var = s
    offset, slope = np.zeros_like(s_var), np.zeros_like(s_var)
    if variant.lateral != 0.0:
        s_a, s_b, s_c = s_var[0], s_var[end - start_frame], s_var[last - start_frame]
        size = math.copysign(min(abs(variant.lateral), (s_b - s_a) / _LATERAL_RAMP_PER_METRE), variant.lateral)
        ramp = max(s_b - s_a, 1e-6)
        back = max(s_c - s_b, _LATERAL_RAMP_PER_METRE * abs(size), 1e-6)
        rising = s_var <= s_b
        x_up, x_down = (s_var - s_a) / ramp, (s_var - s_b) / back
        offset = np.where(rising, size * _smoothstep(x_up), size * (1.0 - _smoothstep(x_down)))
        slope = np.where(rising, size * _smoothstep_slope(x_up) / ramp, -size * _smoothstep_slope(x_down) / back)
    base = route.pose(s_var)  # (N, 3)
    normal = np.stack([-np.sin(base[:, 2]), np.cos(base[:, 2])], axis=-1)  # (N, 2) left of the route
    poses[f, :2] = base[:, :2] + offset[:, None] * normal
    poses[f, 2] = base[:, 2] + np.arctan(slope)
    kappa = route.curvature(s_var)
    velocity[f] = np.stack([speed, np.zeros_like(speed)], axis=-1)
    acceleration[f] = np.stack([accel, speed**2 * kappa], axis=-1)
    # the run departs after the start frame (both ramps are 0 there): keep that frame bit for bit as logged
    poses[start_frame] = record.ego_poses[start_frame]
    velocity[start_frame] = record.ego_velocity[start_frame]
    acceleration[start_frame] = record.ego_acceleration[start_frame]
    return dataclasses.replace(
        record, ego_poses=poses, ego_velocity=velocity, ego_acceleration=acceleration, frame_tokens=tokens
    )


# ----------------------------------------------------------------------------- admissibility
_CORNERS = ((1, 1), (1, -1), (-1, -1), (-1, 1))  # front-left, front-right, rear-right, rear-left (unit box)


def _box(x: float, y: float, heading: float, length: float, width: float) -> Polygon:
    """The footprint of a box centred at (x, y) with its length along ``heading``."""
    c, s = math.cos(heading), math.sin(heading)
    return Polygon([(x + c * dx * length / 2 - s * dy * width / 2, y + s * dx * length / 2 + c * dy * width / 2)
                    for dx, dy in _CORNERS])  # fmt: skip


def ego_box(pose: np.ndarray, cfg: SyntheticWorldConfig) -> Polygon:
    """The ego's footprint at a rear-axle pose (3,)."""
    x, y, h = (float(v) for v in pose)
    cx, cy = x + cfg.ego_rear_axle_to_center * math.cos(h), y + cfg.ego_rear_axle_to_center * math.sin(h)
    return _box(cx, cy, h, cfg.ego_length, cfg.ego_width)


def drivable_area(record: SceneRecord):
    """Union of the record's lanes, lane connectors and intersections (shapely), grown by ``_DRIVABLE_TOL``."""
    layers = (roads.LANE, roads.LANE_CONNECTOR, roads.INTERSECTION)
    polygons = [Polygon(e.polygon).buffer(0) for e in record.map_elements if e.layer in layers]
    return unary_union(polygons).buffer(_DRIVABLE_TOL)


def inadmissible_reason(
    run: SceneRecord, frames: Sequence[int], cfg: SyntheticWorldConfig, drivable=None
) -> Optional[str]:
    """Why ``run``'s ego may not start a follow-up: a collision or leaving the road at one of ``frames``; else None."""
    drivable = drivable if drivable is not None else drivable_area(run)
    for f in frames:
        box = ego_box(run.ego_poses[f], cfg)
        if not drivable.contains(box):
            return f"ego box off the drivable area at log frame {f}"
        for i, name in enumerate(run.actor_names):
            x, y, h = run.actor_poses[i, f]
            length, width, _ = run.actor_sizes[i]
            if box.intersects(_box(float(x), float(y), float(h), float(length), float(width))):
                return f"ego box meets {name} {run.actor_tracks[i][:8]} at log frame {f}"
    return None


# ----------------------------------------------------------------------------- writing
def _scene_frames(
    run: SceneRecord,
    current: int,
    cfg: SyntheticWorldConfig,
    roadblock_ids: List[str],
    sensor_config,
    blob_root: str,
    written: set,
) -> List[dict]:
    """The frame dicts of the synthetic scene whose current frame is log frame ``current`` (NAVSIM's
    ``Scene.save_to_disk`` layout); renders the sensors ``sensor_config`` asks for into ``blob_root``, each
    (frame token, sensor) once: ``written`` holds the pairs already on disk (the two scenes of a run share frames)."""
    rig = sensors.camera_rig(cfg)
    lights = [(int(cid), bool(red)) for cid, red in sorted(run.light_states.items())]
    first = current - (run.num_history_frames - 1)
    frames = []
    for i, f in enumerate(range(first, current + STAGE_FRAMES + 1)):
        token = run.frame_tokens[f]
        names = sensor_config.get_sensors_at_iteration(i) if sensor_config is not None else []
        missing = [name for name in names if (token, name) not in written]
        cameras, lidar = render_frame_sensors(run, f, missing, cfg)
        written.update((token, name) for name in missing)
        camera_dict = {}
        for name in sensors.CAMERA_NAMES:
            if name not in names:
                camera_dict[name] = {}
                continue
            spec = rig[name]
            rel = f"{run.log_name}/{camera_folder(name)}/{token}.jpg"
            camera_dict[name] = {
                "data_path": rel,
                "sensor2lidar_rotation": spec.sensor2lidar_rotation,
                "sensor2lidar_translation": spec.sensor2lidar_translation,
                "cam_intrinsic": spec.intrinsics,
                "distortion": spec.distortion,
            }
            if name in missing:
                jpg = encode_jpeg(getattr(cameras, name).image, name, f"synthetic frame {token}")
                atomic_write_bytes(os.path.join(blob_root, rel), jpg)
        lidar_rel = None
        if "lidar_pc" in names:
            lidar_rel = f"{run.log_name}/{LIDAR_FOLDER}/{token}.pcd"
            if "lidar_pc" in missing:
                atomic_write_bytes(os.path.join(blob_root, lidar_rel), encode_pcd(lidar.lidar_pc))
        annotations = frame_annotations(run, f, cfg)
        frames.append(
            {
                "token": token,
                "timestamp": int(run.timestamps[f]),
                "roadblock_ids": list(roadblock_ids),
                "traffic_lights": lights,
                "annotations": {
                    "boxes": np.asarray(annotations.boxes, dtype=np.float64),
                    "names": list(annotations.names),
                    "velocity_3d": np.asarray(annotations.velocity_3d, dtype=np.float64),
                    "instance_tokens": list(annotations.instance_tokens),
                    "track_tokens": list(annotations.track_tokens),
                },
                "ego_status": {
                    "ego_pose": run.ego_poses[f].astype(np.float64),
                    "ego_velocity": run.ego_velocity[f].astype(np.float32),
                    "ego_acceleration": run.ego_acceleration[f].astype(np.float32),
                    "driving_command": run.driving_command.astype(np.int64),
                    "in_global_frame": True,
                },
                "lidar_path": lidar_rel,
                "camera_dict": camera_dict,
            }
        )
    return frames


def scene_dict(run: SceneRecord, original: SceneRecord, current: int, first_stage_token: str, frames) -> dict:
    """The pickled dict of one synthetic scene (the keys NAVSIM's ``Scene.load_from_disk`` reads)."""
    token = run.frame_tokens[current]
    return {
        "scene_metadata": {
            "log_name": run.log_name,
            "scene_token": token,  # NAVSIM names the file by it and uses the file's stem as the token
            "map_name": run.map_name,
            "initial_token": token,
            "num_history_frames": run.num_history_frames,
            "num_future_frames": STAGE_FRAMES,
            "corresponding_original_scene": original.frame_tokens[current],
            "corresponding_original_initial_token": first_stage_token,
        },
        "frames": frames,
        "extended_traffic_light_data": None,  # the future is in `frames`
        "extended_detections_tracks": None,
    }


def follow_up_frames(record: SceneRecord) -> Tuple[int, int]:
    """Log frames of the ``now`` and ``prev`` follow-ups' current frames (4 s after the first-stage scenes)."""
    prev_frame, now_frame = first_stage_frames(record)
    return now_frame + STAGE_FRAMES, prev_frame + STAGE_FRAMES


def plan_second_stage(
    record: SceneRecord, cfg: SyntheticWorldConfig, variants: Sequence[Variant] = VARIANTS
) -> Tuple[List[Tuple[Variant, SceneRecord]], Dict[str, str]]:
    """The admissible variant runs of one test log (``record`` simulated with >= FUTURE_FRAMES_NEEDED future
    frames) and the variants left out (name -> reason).  Cheap: nothing is rendered."""
    _, now_frame = first_stage_frames(record)
    follow_now, follow_prev = follow_up_frames(record)
    span = range(follow_prev - record.num_history_frames + 1, follow_now + STAGE_FRAMES + 1)
    drivable = drivable_area(record)
    runs, dropped = [], {}
    for variant in variants:
        run = variant_record(record, variant, now_frame)
        logged = variant.lateral == 0.0 and variant.behind == 0.0  # the expert's own run: always kept
        reason = None if logged else inadmissible_reason(run, span, cfg, drivable)
        if reason is None:
            runs.append((variant, run))
        else:
            dropped[variant.name] = reason
    return runs, dropped


def planned_tokens(runs: Sequence[Tuple[Variant, SceneRecord]], record: SceneRecord) -> List[str]:
    """Tokens of the follow-up scenes :func:`write_second_stage` writes for these runs."""
    return [run.frame_tokens[f] for _, run in runs for f in follow_up_frames(record)]


def write_second_stage(
    out: str,
    record: SceneRecord,
    runs: Sequence[Tuple[Variant, SceneRecord]],
    cfg: SyntheticWorldConfig,
    roadblock_ids: List[str],
    sensor_config=None,
) -> dict:
    """Write the follow-up scenes of one test log, for the runs :func:`plan_second_stage` kept.

    Returns its ``reactive_all_mapping`` entry ``[now, prev, [[now_k, prev_k], ...]]`` and the written scenes'
    attribute rows.
    """
    prev_frame, now_frame = first_stage_frames(record)
    first_stage = {now_frame: record.frame_tokens[now_frame], prev_frame: record.frame_tokens[prev_frame]}
    root = os.path.join(out, SYNTHETIC_ROOT)
    blob_root = os.path.join(root, BLOBS_FOLDER)
    pairs, rows = [], []
    written: set = set()
    for variant, run in runs:
        pair = []
        for current in follow_up_frames(record):  # now, then prev
            origin = current - STAGE_FRAMES
            frames = _scene_frames(run, current, cfg, roadblock_ids, sensor_config, blob_root, written)
            scene = scene_dict(run, record, current, first_stage[origin], frames)
            token = scene["scene_metadata"]["initial_token"]
            path = os.path.join(root, SCENES_FOLDER, f"{token}.pkl")
            atomic_write_bytes(path, pickle.dumps(scene, protocol=pickle.HIGHEST_PROTOCOL))
            x, y, h = (float(v) for v in run.ego_poses[current])
            rows.append(
                [token, first_stage[origin], record.log_name, variant.name, variant.lateral, variant.behind, x, y, h]
            )
            pair.append(token)
        pairs.append(pair)
    return {"mapping": [first_stage[now_frame], first_stage[prev_frame], pairs], "rows": rows}


ATTRIBUTE_COLUMNS = (
    "token",
    "first_stage_token",
    "log_name",
    "variant",
    "lateral_m",
    "behind_m",
    "start_x",
    "start_y",
    "start_heading",
)


def write_split_files(out: str, entries: Sequence[dict]) -> Dict[str, object]:
    """The attributes CSV and the Hydra tokens file of the two-stage split, from :func:`write_second_stage`'s
    entries (one per test log); returns the split's tokens (for ``cophy_splits.json``)."""
    mapping = [entry["mapping"] for entry in entries]
    first_stage = [token for now, prev, _ in mapping for token in (prev, now)]
    synthetic = [token for _, _, pairs in mapping for pair in pairs for token in pair]
    stream = io.StringIO()
    writer = csv.writer(stream, lineterminator="\n")
    writer.writerow(ATTRIBUTE_COLUMNS)
    writer.writerows(row for entry in entries for row in entry["rows"])
    atomic_write_text(os.path.join(out, SYNTHETIC_ROOT, ATTRIBUTES_FILE), stream.getvalue())
    tokens = {
        "reactive_all_mapping": mapping,
        "scene_filter": {"tokens": first_stage, "reactive_synthetic_initial_tokens": synthetic},
    }
    header = (
        f"# Tokens of the two-stage split of this export (train_test_split={TWO_STAGE_SPLIT}), written by\n"
        "# `cophy synth --navsim-out`; merged into the packaged split config by Hydra (the cophy search-path plugin\n"
        "# adds $OPENSCENE_DATA_ROOT/" + HYDRA_CONFIG_FOLDER + "). Do not edit: re-export instead.\n"
    )
    atomic_write_text(tokens_file(out), header + yaml.safe_dump(tokens, default_flow_style=None, width=120))
    return {"first_stage": first_stage, "synthetic": synthetic, "mapping": mapping}


def tokens_file(out: str) -> str:
    """Path of the Hydra tokens file of the export at ``out``."""
    return os.path.join(out, HYDRA_CONFIG_FOLDER, "train_test_split", TOKENS_GROUP, f"{TOKENS_OPTION}.yaml")


def load_scene(path: str) -> dict:
    """A synthetic scene pickle as a plain dict (for checks without NAVSIM)."""
    with open(path, "rb") as handle:
        return pickle.load(handle)
