"""How well a CoPhy checkpoint's world model foresees (``cophy_agent.eval.imagination``): map IoU per class and
step, imagined-collision / off-road AUROC against ground truth, within-scene Spearman of R_phy; writes
``imagination.json`` and a picture grid (imagined vs ground truth for a few candidates of one scene, one of them
colliding where the scene has one) to --out.

    python scripts/eval_imagination.py --data outputs/demo/data \
        --checkpoint outputs/demo/runs/cophy/checkpoints/last.ckpt --out outputs/demo/imagination
"""

from __future__ import annotations

import argparse
import json
import os
import sys


def main(argv=None) -> int:
    from cophy_agent import viz
    from cophy_agent.data.dataset import cached_dataset
    from cophy_agent.eval.imagination import example_scene, imagination_markdown, imagination_metrics
    from cophy_agent.io_utils import atomic_write_text
    from cophy_agent.synthetic.storage import SyntheticDataset
    from cophy_agent.training.pipeline import cache_dir_for, load_trained_agent

    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    p.add_argument("--data", required=True, help="a synthetic dataset (cophy synth / cophy demo's data folder)")
    p.add_argument("--checkpoint", required=True, help="a CoPhy checkpoint written by cophy train / cophy demo")
    p.add_argument("--split", default="test")
    p.add_argument("--candidates", type=int, default=16, help="candidates per scene: the selected one + random")
    p.add_argument("--out", default="", help="folder for imagination.json and imagination.png (default: none)")
    p.add_argument("--quiet", action="store_true")
    a = p.parse_args(argv)
    agent = load_trained_agent(a.checkpoint)
    data = SyntheticDataset(a.data)
    dataset = cached_dataset(agent, cache_dir_for(a.data, agent.config), data.tokens(a.split), in_memory=True)
    result = imagination_metrics(
        agent, dataset, candidates_per_scene=a.candidates, progress=not a.quiet, scene_loader=data.loader(a.split)
    )
    print(imagination_markdown(result))
    if a.out:
        os.makedirs(a.out, exist_ok=True)
        atomic_write_text(os.path.join(a.out, "imagination.json"), json.dumps(result, indent=2))
        scene = example_scene(agent, dataset)
        fig = viz.imagination_figure(
            scene["truth"], scene["imagined"], scene["trajectories"], scene["labels"], agent.config
        )
        print("wrote", viz.save(fig, os.path.join(a.out, "imagination.png")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
