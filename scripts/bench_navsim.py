"""The official-score benchmark: export the synthetic world, train CoPhy and NAVSIM's ego-status MLP with NAVSIM's
``run_training.py``, score them, constant velocity and the logged human with NAVSIM's scorers (v2 one-stage EPDMS,
v1.1 PDMS), print one table with sub-scores (``cophy_agent/bench/navsim_official.py``).  Resumable: a rerun with
the same --out skips finished steps.

    python scripts/bench_navsim.py --out outputs/navsim_bench --scenes 240 --seed 1 --epochs 8 \\
        --navsim-main $NAVSIM_MAIN --python-main $NAVSIM_MAIN_VENV/bin/python \\
        --navsim-v1 $NAVSIM_V11 --python-v1 $NAVSIM_V11_VENV/bin/python

Run it with a python that has cophy-agent and geopandas (e.g. the NAVSIM main environment's).
"""

from __future__ import annotations

import argparse
import json
import sys

from cophy_agent.bench.navsim_official import NavsimEnv, OfficialBenchmark, markdown_table
from cophy_agent.cli_common import parse_split_fractions


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    p.add_argument("--out", required=True, help="benchmark folder (data, priors, NAVSIM runs, scores.json)")
    p.add_argument("--scenes", type=int, default=240, help="scenes exported over train / val / test")
    p.add_argument("--seed", type=int, default=1, help="world seed of the export")
    p.add_argument("--split-fractions", default="0.8,0.1,0.1", help="train,val,test")
    p.add_argument("--epochs", type=int, default=8, help="training epochs of every trained planner")
    p.add_argument("--batch-size", type=int, default=64, help="NAVSIM's dataloader batch size")
    p.add_argument("--num-prototypes", type=int, default=64, help="CoPhy's N (the vocabulary's size)")
    p.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE", help="CoPhyConfig overrides for CoPhy")
    p.add_argument("--navsim-main", help="NAVSIM main checkout (v2 EPDMS)")
    p.add_argument("--python-main", help="python of the NAVSIM main environment")
    p.add_argument("--navsim-v1", help="NAVSIM v1.1 checkout (v1 PDMS)")
    p.add_argument("--python-v1", help="python of the NAVSIM v1.1 environment")
    p.add_argument("--quiet", action="store_true")
    a = p.parse_args(argv)
    envs = []
    for root, python, flag in ((a.navsim_main, a.python_main, "main"), (a.navsim_v1, a.python_v1, "v1")):
        if bool(root) != bool(python):
            p.error(f"--navsim-{flag} and --python-{flag} go together")
        if root:
            envs.append(NavsimEnv(root, python))
    if not envs:
        p.error("give --navsim-main/--python-main and/or --navsim-v1/--python-v1")
    bench = OfficialBenchmark(
        a.out,
        envs,
        scenes=a.scenes,
        seed=a.seed,
        fractions=parse_split_fractions(a.split_fractions),
        epochs=a.epochs,
        batch_size=a.batch_size,
        num_prototypes=a.num_prototypes,
        cophy_overrides=a.set,
        progress=not a.quiet,
    )
    result = bench.run()
    print(markdown_table(result))
    print(json.dumps(result["settings"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
