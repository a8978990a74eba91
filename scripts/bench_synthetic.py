"""Throughput of the synthetic world and the builders, measured side by side in one run.

Prints scenes per second for: simulating records only; rendering the agent's sensors
(3 cameras + LiDAR, current frame) at a small and at the OpenScene camera size; the
feature builder; the full target builder (current + K future maps) against a
current-map-only variant (K future maps skipped).  Each row also gives milliseconds per scene; the machine's
load (``uptime``) is printed beside the table.

    python scripts/bench_synthetic.py [--scenes 40] [--seed 0]
"""

from __future__ import annotations

import argparse
import subprocess
import time

from cophy_agent.config import CoPhyConfig, SyntheticWorldConfig
from cophy_agent.data.bev import BEVRasterizer
from cophy_agent.data.features import CoPhyFeatureBuilder
from cophy_agent.data.targets import CoPhyTargetBuilder
from cophy_agent.synthetic.world import generate_record, record_to_scene


def rate(fn, items) -> float:
    t0 = time.perf_counter()
    for item in items:
        fn(item)
    return len(items) / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    cfg = CoPhyConfig()
    fb, tb = CoPhyFeatureBuilder(cfg), CoPhyTargetBuilder(cfg)
    raster = BEVRasterizer(cfg)
    small, full = SyntheticWorldConfig(camera_hw=(270, 480)), SyntheticWorldConfig(camera_hw=(1080, 1920))
    idx = list(range(args.scenes))
    rows = [("simulate records (no sensors)", rate(lambda i: generate_record(small, args.seed, "train", i), idx))]
    records = [generate_record(small, args.seed, "train", i) for i in idx]
    sensors = fb.sensor_config()
    rows.append(("render agent sensors 270x480", rate(lambda r: record_to_scene(r, small, sensors), records)))
    rows.append(("render agent sensors 1080x1920", rate(lambda r: record_to_scene(r, full, sensors), records)))
    scenes = [record_to_scene(r, small, sensors) for r in records]
    rows.append(("feature builder", rate(lambda s: fb.compute_features(s.get_agent_input()), scenes)))
    full_rate = rate(tb.compute_targets, scenes)

    def current_only(scene):
        ego = scene.frames[3].ego_status.ego_pose
        sem = raster.static_layers(scene.map_api, ego)
        ann = scene.frames[3].annotations
        raster.draw_agents(sem, ann.boxes, ann.names)

    now_rate = rate(current_only, scenes)
    rows.append((f"target builder (current + {cfg.wm_steps} future maps)", full_rate))
    rows.append(("current-map-only rasterisation", now_rate))
    load = subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()
    print(f"{args.scenes} scenes, one process  [{load}]")
    print(f"{'stage':48s} {'scenes/s':>10s} {'ms/scene':>10s}")
    for name, value in rows:
        print(f"{name:48s} {value:10.1f} {1e3 / value:10.1f}")
    print(f"\nfull target / current-map-only time ratio: {now_rate / full_rate:.2f}x")


if __name__ == "__main__":
    main()
