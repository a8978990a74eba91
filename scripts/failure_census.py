"""Where a trained CoPhy's plans fail: per failing test scene what it met, whether that lies beyond the BEV window,
and whether a safe candidate was there to choose (cophy_agent/eval/failures.py).

    python scripts/failure_census.py --data outputs/demo/data \\
        --checkpoint outputs/demo/runs/cophy/checkpoints/last.ckpt [--split test] [--json OUT.json]

Prints one markdown row per failing scene and the counts; builds the split's feature cache first where it is missing.
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", required=True, help="a dataset written by `cophy synth` / `cophy demo`")
    parser.add_argument("--checkpoint", required=True, help="a CoPhy checkpoint written by `cophy train`")
    parser.add_argument("--split", default="test")
    parser.add_argument("--json", metavar="OUT", help="also write the records and counts to this JSON file")
    args = parser.parse_args(argv)

    from cophy_agent.data.dataset import cached_dataset
    from cophy_agent.eval.failures import census_markdown, failure_census
    from cophy_agent.io_utils import atomic_write_text
    from cophy_agent.synthetic.storage import SyntheticDataset
    from cophy_agent.training.pipeline import load_trained_agent, prepare

    data = SyntheticDataset(args.data)
    agent = load_trained_agent(args.checkpoint)
    if agent.name() != "cophy":
        raise SystemExit(f"{args.checkpoint} holds a {agent.name()!r} planner: the census reads CoPhy's candidates")
    prepared = prepare(data, agent.config, [args.split], progress=False)
    dataset = cached_dataset(agent, prepared["cache_dir"], data.tokens(args.split))
    loader = data.loader(args.split)
    families = {r.token: r.family for r in loader.records.values()}
    result = failure_census(agent, dataset, loader, families)
    if args.json:
        atomic_write_text(args.json, json.dumps(result, indent=1))
    print(census_markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
