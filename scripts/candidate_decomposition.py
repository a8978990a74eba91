"""Where a trained CoPhy loses to the expert: refiner (candidates) or selection (the scores' choice).

    python scripts/candidate_decomposition.py --data outputs/demo/data \
        --checkpoint outputs/demo/runs/cophy/checkpoints/last.ckpt [--split test]

Prints L2 at 1-4 s of the selected trajectory, the best refined candidate, the refined candidate of the
prototype nearest the expert, that prototype unrefined and, with the kinematic prior, T_kin
(cophy_agent/eval/candidates.py), as markdown.
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", required=True, help="a dataset written by `cophy synth` / `cophy demo`")
    parser.add_argument("--checkpoint", required=True, help="a CoPhy checkpoint written by `cophy train`")
    parser.add_argument("--split", default="test")
    parser.add_argument("--json", action="store_true", help="print JSON instead of markdown")
    args = parser.parse_args()

    from cophy_agent.data.dataset import cached_dataset
    from cophy_agent.eval.candidates import candidate_decomposition, decomposition_markdown
    from cophy_agent.synthetic.storage import SyntheticDataset
    from cophy_agent.training.pipeline import cache_dir_for, load_trained_agent

    data = SyntheticDataset(args.data)
    agent = load_trained_agent(args.checkpoint)
    dataset = cached_dataset(agent, cache_dir_for(data.root, agent.config), data.tokens(args.split))
    result = candidate_decomposition(agent, dataset)
    print(json.dumps(result, indent=2) if args.json else decomposition_markdown(result, agent.config.interval_length))


if __name__ == "__main__":
    main()
