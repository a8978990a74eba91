"""A synthetic dataset on disk: scene records as gzip pickles, sensors as PNG images and .npy arrays.

Layout of ``root``::

    manifest.json                       format, seed, world config, sensors written, tokens per split
    scenes/<split>/<token>.pkl.gz       one SceneRecord per scene (plain arrays, no NAVSIM classes)
    sensors/<token>/<frame>/<name>.png  camera images (lossless, identical to the rendered ones)
    sensors/<token>/<frame>/lidar_pc.npy

Writing is resumable (scenes whose files exist are skipped) and every file is
written atomically.  Sensors that were not written are rendered from the record
when a loader asks for them, so any ``SensorConfig`` works on any dataset.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import json
import os
import time
from dataclasses import asdict
from typing import Dict, List, Optional, Sequence, Tuple

import cv2
import numpy as np

from cophy_agent import navsim_api as nav
from cophy_agent.config import SyntheticWorldConfig
from cophy_agent.io_utils import (
    atomic_write_bytes,
    atomic_write_text,
    dump_gzip_pickle,
    json_fields,
    load_gzip_pickle,
    load_npy,
    read_json,
)
from cophy_agent.synthetic import sensors
from cophy_agent.synthetic.world import (
    SPLITS,
    SceneRecord,
    SensorSource,
    SyntheticSceneLoader,
    generate_record,
    record_to_scene,
    render_frame_sensors,
    scene_token_of,
)
from cophy_agent.workers import check_workers, ordered_map

FORMAT = "cophy-synthetic-v1"
SENSOR_NAMES = tuple(sensors.CAMERA_NAMES) + ("lidar_pc",)


def world_config_to_dict(cfg: SyntheticWorldConfig) -> Dict:
    return json.loads(json.dumps(asdict(cfg)))


def world_config_from_dict(d: Dict) -> SyntheticWorldConfig:
    fields = {f.name: f for f in dataclasses.fields(SyntheticWorldConfig)}
    unknown = set(d) - set(fields)
    if unknown:
        raise ValueError(f"manifest world_config has unknown fields {sorted(unknown)} (written by a newer version?)")
    kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
    return SyntheticWorldConfig(**kwargs)


def sensor_config_to_dict(sc) -> Dict:
    return {name: getattr(sc, name) for name in SENSOR_NAMES}


def _sensor_path(root: str, token: str, frame: int, name: str) -> str:
    ext = ".npy" if name == "lidar_pc" else ".png"
    return os.path.join(root, "sensors", token, str(frame), name + ext)


def _scene_path(root: str, split: str, token: str) -> str:
    return os.path.join(root, "scenes", split, token + ".pkl.gz")


def _rewrite_fix(root: str) -> str:
    """What rewrites a dataset's missing scene and sensor files: the same ``cophy synth`` (it is resumable)."""
    return (
        f"rerun `cophy synth --out {root}` with the settings in {os.path.join(root, 'manifest.json')} "
        "(seed, scenes, camera size): it writes the missing files again"
    )


def load_record(root: str, split: str, token: str) -> SceneRecord:
    """The scene record of ``token``; a missing, truncated or foreign file raises an error naming it and the fix."""
    path = _scene_path(root, split, token)
    record = load_gzip_pickle(path, _rewrite_fix(root))
    if not isinstance(record, SceneRecord):
        raise ValueError(
            f"{path} holds a {type(record).__name__}, not a SceneRecord (another format?); delete it and "
            + _rewrite_fix(root)
        )
    missing = [f.name for f in dataclasses.fields(SceneRecord) if not hasattr(record, f.name)]
    if missing:
        raise ValueError(
            f"{path} was written by another version of cophy_agent (its record lacks {missing}); write the "
            f"dataset again with this version: `cophy synth --out NEW_DIR`"
        )
    return record


def _write_sensors(root: str, record: SceneRecord, sensor_config, cfg: SyntheticWorldConfig) -> None:
    for frame in range(record.num_frames):
        names = sensor_config.get_sensors_at_iteration(frame)
        todo = [n for n in names if not os.path.isfile(_sensor_path(root, record.token, frame, n))]
        if not todo:
            continue
        cameras, lidar = render_frame_sensors(record, frame, todo, cfg)
        for name in todo:
            path = _sensor_path(root, record.token, frame, name)
            if name == "lidar_pc":
                buf = io.BytesIO()
                np.save(buf, lidar.lidar_pc)
                atomic_write_bytes(path, buf.getvalue())
            else:
                ok, png = cv2.imencode(".png", cv2.cvtColor(getattr(cameras, name).image, cv2.COLOR_RGB2BGR))
                if not ok:
                    raise OSError(f"could not encode {name} of {record.token} as PNG")
                atomic_write_bytes(path, png.tobytes())


def write_scene(
    root: str, cfg: SyntheticWorldConfig, seed: int, sensor_config, job: Tuple[str, int]
) -> Tuple[str, bool]:
    """Scene ``job`` = (split, index) of the world written into ``root`` (its record and the sensors of
    ``sensor_config``), each file only where it is missing; returns (its token, whether the record was generated
    here rather than read back)."""
    split, index = job
    token = scene_token_of(cfg, seed, split, index)
    path = _scene_path(root, split, token)
    fresh = not os.path.isfile(path)
    if fresh:
        record = generate_record(cfg, seed, split, index)
        dump_gzip_pickle(path, record)
    else:
        record = load_record(root, split, token)
    _write_sensors(root, record, sensor_config, cfg)
    return token, fresh


def write_dataset(
    root: str,
    cfg: SyntheticWorldConfig,
    seed: int,
    counts: Dict[str, int],
    sensor_config,
    progress: bool = True,
    workers: int = 1,
) -> Dict[str, float]:
    """Generate ``counts[split]`` scenes per split into ``root``; resumable. Returns timing figures.
    ``workers`` > 1 writes the scenes in that many processes (every scene depends only on the seed, its split
    and its index, so the files are the same whatever the number)."""
    check_workers(workers)
    for split in counts:
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; use {list(SPLITS)}")
    manifest_path = os.path.join(root, "manifest.json")
    manifest = {
        "format": FORMAT,
        "seed": int(seed),
        "counts": {k: int(v) for k, v in counts.items()},
        "world_config": world_config_to_dict(cfg),
        "sensors": sensor_config_to_dict(sensor_config),
        "navsim_backend": nav.backend(),
        "complete": False,
    }
    if os.path.isfile(manifest_path):
        old = read_json(manifest_path)
        for key in ("format", "seed", "world_config", "sensors"):
            if old.get(key) != manifest[key]:
                raise ValueError(
                    f"{root} already holds a dataset with a different {key} ({old.get(key)!r}); "
                    "use another --out folder or the same settings to resume"
                )
        for split, n in old.get("counts", {}).items():  # resuming never forgets scenes already listed
            manifest["counts"][split] = max(int(n), manifest["counts"].get(split, 0))
    atomic_write_text(manifest_path, json.dumps(manifest, indent=2))
    tokens: Dict[str, List[str]] = {split: [] for split in manifest["counts"]}
    generated = skipped = 0
    t0 = time.perf_counter()
    jobs = [(split, index) for split, n in manifest["counts"].items() for index in range(n)]
    write = functools.partial(write_scene, root, cfg, seed, sensor_config)
    for (split, _), (token, fresh) in zip(
        jobs, ordered_map(write, jobs, workers, desc="synthetic scenes", unit="scene", progress=progress)
    ):
        tokens[split].append(token)
        generated, skipped = generated + fresh, skipped + (not fresh)
    elapsed = time.perf_counter() - t0
    manifest["tokens"] = tokens
    manifest["complete"] = True
    atomic_write_text(manifest_path, json.dumps(manifest, indent=2))
    return {
        "generated": generated,
        "skipped": skipped,
        "seconds": elapsed,
        "scenes_per_second": (generated + skipped) / max(elapsed, 1e-9),
    }


class DiskSensorSource(SensorSource):
    """Reads sensors written by :func:`write_dataset`; renders the ones that were not written."""

    def __init__(self, root: str):
        self.root = root

    def load(
        self, record: SceneRecord, frame: int, names: Sequence[str], cfg: SyntheticWorldConfig
    ) -> Tuple[nav.Cameras, nav.Lidar]:
        on_disk = [n for n in names if os.path.isfile(_sensor_path(self.root, record.token, frame, n))]
        missing = [n for n in names if n not in on_disk]
        cameras, lidar = render_frame_sensors(record, frame, missing, cfg)
        rig = sensors.camera_rig(cfg) if any(n != "lidar_pc" for n in on_disk) else {}
        for name in on_disk:
            path = _sensor_path(self.root, record.token, frame, name)
            if name == "lidar_pc":
                lidar = nav.Lidar(load_npy(path, _rewrite_fix(self.root)))
                continue
            image = cv2.imread(path, cv2.IMREAD_COLOR)
            if image is None:
                raise ValueError(f"{path} is not a readable PNG (truncated?); delete it and {_rewrite_fix(self.root)}")
            spec = rig[name]
            setattr(
                cameras,
                name,
                nav.Camera(
                    image=cv2.cvtColor(image, cv2.COLOR_BGR2RGB),
                    sensor2lidar_rotation=spec.sensor2lidar_rotation,
                    sensor2lidar_translation=spec.sensor2lidar_translation,
                    intrinsics=spec.intrinsics,
                    distortion=spec.distortion,
                ),
            )
        return cameras, lidar


class SyntheticDataset:
    """A dataset folder written by :func:`write_dataset` (``cophy synth --out DIR``)."""

    def __init__(self, root: str):
        self.root = root
        path = os.path.join(root, "manifest.json")
        if not os.path.isfile(path):
            raise FileNotFoundError(f"{path} not found: write a dataset with `cophy synth --out {root}` first")
        again = f"write the dataset again with this version: `cophy synth --out {root}` (after deleting it)"
        self.manifest = json_fields(read_json(path, again), path, ("format",), again)
        if self.manifest.get("format") != FORMAT:
            raise ValueError(f"{path} has format {self.manifest.get('format')!r}, expected {FORMAT!r}; {again}")
        if not self.manifest.get("complete"):
            raise ValueError(f"dataset {root} is incomplete (interrupted?): rerun the same `cophy synth` to finish it")
        json_fields(self.manifest, path, ("seed", "world_config", "tokens"), again)
        try:
            self.world_config = world_config_from_dict(self.manifest["world_config"])
        except (TypeError, ValueError) as err:
            raise ValueError(f"{path}: {err}; {again}") from err
        self.seed = int(self.manifest["seed"])

    @property
    def splits(self) -> List[str]:
        return [s for s, toks in self.manifest["tokens"].items() if toks]

    def tokens(self, split: str) -> List[str]:
        if split not in self.manifest["tokens"]:
            raise KeyError(f"split {split!r} not in dataset {self.root}; it has {self.splits}")
        return list(self.manifest["tokens"][split])

    def records(self, split: str, limit: Optional[int] = None) -> List[SceneRecord]:
        tokens = self.tokens(split)[:limit]
        return [load_record(self.root, split, t) for t in tokens]

    def loader(self, split: str, sensor_config=None, limit: Optional[int] = None) -> SyntheticSceneLoader:
        return SyntheticSceneLoader(
            self.world_config,
            self.seed,
            split,
            0,
            sensor_config,
            records=self.records(split, limit),
            source=DiskSensorSource(self.root),
        )

    def expert_trajectories(self, split: str, num_poses: int = 8) -> np.ndarray:
        """The expert's future trajectories (M, num_poses, 3) of a split (no sensors are rendered)."""
        trajs = [
            record_to_scene(r, self.world_config).get_future_trajectory(num_poses).poses for r in self.records(split)
        ]
        return np.stack(trajs).astype(np.float32)

    def scene(self, split: str, token: str, sensor_config=None) -> nav.Scene:
        record = load_record(self.root, split, token)
        return record_to_scene(record, self.world_config, sensor_config, DiskSensorSource(self.root))
