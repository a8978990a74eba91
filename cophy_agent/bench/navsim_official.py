"""The official-score benchmark: NAVSIM's own training and scorers on an export of the synthetic world.

The route a user takes, end to end and resumable (each finished step is kept and skipped on a rerun):

1. export the synthetic world in OpenScene's format (``cophy synth --navsim-out``; scenes and seed given);
2. the embedded teacher's priors and the trajectory vocabulary for the exported training split;
3. NAVSIM's ``run_training.py`` (through ``scripts/train_il.sh``) for CoPhy and for NAVSIM's own
   ``ego_status_mlp_agent``, the same epochs and batch size;
4. NAVSIM's metric caching once per NAVSIM version, then its scorer for every planner and for NAVSIM's
   ``constant_velocity_agent`` and ``human_agent``: v2 one-stage EPDMS (NAVSIM main,
   ``run_pdm_score_one_stage.py``) and v1 PDMS (NAVSIM v1.1, ``run_pdm_score.py``);
5. one table: the mean score and every sub-score over the test tokens.

Checkpoints are trained once, in the first NAVSIM environment given (main when both are), and scored by each.
Everything runs on a CPU (``COPHY_CPU=1``: fp32, no dataloader workers, sequential workers).
"""

from __future__ import annotations

import csv
import dataclasses
import glob
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

from cophy_agent.synthetic.splits import split_counts

ROOT = Path(__file__).resolve().parents[2]  # the repository (scripts/ live there)
REFERENCE_AGENTS = ("constant_velocity_agent", "human_agent")  # scored, not trained
COPHY_AGENT = "cophy_tiny"
MLP_AGENT = "ego_status_mlp_agent"


@dataclasses.dataclass(frozen=True)
class NavsimEnv:
    """A NAVSIM installation: its checkout (``NAVSIM_DEVKIT_ROOT``) and the python of its environment."""

    root: str
    python: str

    @property
    def scripts(self) -> Path:
        return Path(self.root) / "navsim" / "planning" / "script"

    @property
    def is_v1(self) -> bool:
        """NAVSIM v1.1 has run_pdm_score.py (PDMS) but no run_pdm_score_one_stage.py."""
        return not (self.scripts / "run_pdm_score_one_stage.py").is_file()

    @property
    def label(self) -> str:
        return "v1.1 PDMS" if self.is_v1 else "v2 EPDMS"

    def check(self) -> None:
        if not (self.scripts / "run_training.py").is_file():
            raise ValueError(f"{self.root} is not a NAVSIM checkout (no navsim/planning/script/run_training.py)")
        if not os.access(self.python, os.X_OK):
            raise ValueError(f"{self.python} is not an executable python (the NAVSIM environment's)")


def _run(args: Sequence[str], env: Dict[str, str], log: Path, timeout: float = 7200) -> None:
    """Run a command with its output in ``log``; raise with the log's tail when it fails."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as out:
        res = subprocess.run(list(args), env=env, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, timeout=timeout)
    if res.returncode != 0:
        tail = log.read_text()[-4000:]
        raise RuntimeError(f"{' '.join(args)} failed (exit {res.returncode}); log {log}:\n{tail}")


class OfficialBenchmark:
    """One benchmark folder ``out``: data/, priors/, vocab.npy, exp/ (NAVSIM runs), logs/, scores.json."""

    def __init__(
        self,
        out: str,
        envs: Sequence[NavsimEnv],
        scenes: int = 240,
        seed: int = 1,
        fractions: Sequence[float] = (0.8, 0.1, 0.1),
        epochs: int = 8,
        batch_size: int = 64,
        num_prototypes: int = 64,
        camera_hw: Sequence[int] = (270, 480),
        cophy_overrides: Sequence[str] = (),
        progress: bool = True,
        trained: Sequence[str] = (COPHY_AGENT, MLP_AGENT),
        references: Sequence[str] = REFERENCE_AGENTS,
    ):
        if not envs:
            raise ValueError("give at least one NAVSIM environment (NAVSIM main and / or v1.1)")
        for env in envs:
            env.check()
        self.out = Path(out).resolve()
        self.envs = list(envs)
        self.scenes, self.seed, self.epochs, self.batch_size = scenes, seed, epochs, batch_size
        self.num_prototypes = num_prototypes
        self.camera_hw = tuple(camera_hw)
        self.cophy_overrides = list(cophy_overrides)
        self.progress = progress
        self.trained, self.references = tuple(trained), tuple(references)
        self.counts = split_counts(scenes, tuple(fractions))
        if self.counts["train"] < num_prototypes:
            raise ValueError(
                f"{self.counts['train']} training scenes cannot give num_prototypes={num_prototypes} distinct "
                "prototypes: export more scenes or lower num_prototypes"
            )

    # ------------------------------------------------------------------ paths and environment
    @property
    def data(self) -> Path:
        return self.out / "data"

    def say(self, text: str) -> None:
        if self.progress:
            print(f"[{time.strftime('%H:%M:%S')}] {text}", flush=True)

    def environ(self, env: NavsimEnv, exp_root: Path) -> Dict[str, str]:
        return dict(
            os.environ,
            HF_HUB_OFFLINE="1",
            COPHY_CPU="1",
            PYTHON=env.python,
            NAVSIM_DEVKIT_ROOT=env.root,
            OPENSCENE_DATA_ROOT=str(self.data),
            NUPLAN_MAPS_ROOT=str(self.data / "maps"),
            NAVSIM_EXP_ROOT=str(exp_root),
            COPHY_VOCAB_PATH=str(self.out / "vocab.npy"),
            COPHY_PRIOR_STORE=str(self.out / "priors"),
        )

    # ------------------------------------------------------------------ steps
    def export(self) -> None:
        from cophy_agent.synthetic import openscene_export as ox

        if (self.data / ox.SPLITS_FILE).is_file():
            return
        self.say(f"exporting {self.scenes} scenes (seed {self.seed}, {self.counts})")
        fractions = ",".join(str(self.counts[s]) for s in ("train", "val", "test"))
        hw = "x".join(str(v) for v in self.camera_hw)
        _run(
            [sys.executable, "-m", "cophy_agent.cli", "synth", "--navsim-out", str(self.data)]
            + ["--scenes", str(self.scenes), "--seed", str(self.seed), "--split-fractions", fractions]
            + ["--camera-hw", hw, "--quiet", "--no-two-stage"],  # it scores the one-stage splits only
            dict(os.environ, HF_HUB_OFFLINE="1"),
            self.out / "logs" / "export.log",
        )

    def priors_and_vocabulary(self) -> None:
        from cophy_agent.cognition.text_encoder import build_text_encoder
        from cophy_agent.config import SyntheticWorldConfig
        from cophy_agent.data.vocabulary import save_vocabulary
        from cophy_agent.synthetic.openscene_export import expert_vocabulary, write_caption_priors

        world = SyntheticWorldConfig(camera_hw=self.camera_hw)
        if not (self.out / "priors").is_dir():
            self.say("priors: the embedded teacher's captions encoded by MiniLM")
            tmp = self.out / "priors.tmp"
            write_caption_priors(str(tmp), world, self.seed, self.counts, build_text_encoder("minilm"))
            os.replace(tmp, self.out / "priors")
        if not (self.out / "vocab.npy").is_file():
            vocab = expert_vocabulary(world, self.seed, self.counts, self.num_prototypes)
            save_vocabulary(str(self.out / "vocab.npy"), vocab, {"source": "expert_vocabulary", "seed": self.seed})

    def train(self, agent: str) -> str:
        """``scripts/train_il.sh`` (NAVSIM's run_training.py) for ``agent``; returns its last checkpoint."""
        env = self.envs[0]
        exp_root = self.out / "exp" / f"train_{agent}"
        done = exp_root / "checkpoint.txt"
        if done.is_file():
            return done.read_text().strip()
        args = [f"trainer.params.max_epochs={self.epochs}", f"dataloader.params.batch_size={self.batch_size}"]
        if agent.startswith("cophy"):  # the lr schedule follows config.max_epochs
            args += [f"agent.config.max_epochs={self.epochs}"] + [f"agent.config.{o}" for o in self.cophy_overrides]
        self.say(f"training {agent}: {self.epochs} epochs, batch {self.batch_size} (NAVSIM's run_training.py)")
        t0 = time.perf_counter()
        _run(
            ["bash", "scripts/train_il.sh", *args],
            dict(self.environ(env, exp_root), SPLIT="synthetic_trainval", AGENT=agent, EXPERIMENT="il"),
            self.out / "logs" / f"train_{agent}.log",
        )
        found = sorted(glob.glob(str(exp_root / "il" / "**" / "*.ckpt"), recursive=True), key=os.path.getmtime)
        if not found:
            raise RuntimeError(f"run_training.py wrote no checkpoint under {exp_root}")
        (exp_root / "seconds.txt").write_text(f"{time.perf_counter() - t0:.1f}\n")
        done.write_text(found[-1] + "\n")
        return found[-1]

    def metric_cache(self, env: NavsimEnv) -> Path:
        exp_root = self.out / "exp" / ("v1" if env.is_v1 else "v2")
        cache = exp_root / "metric_cache"
        done = exp_root / "metric_cache.done"
        if done.is_file():
            return cache
        self.say(f"metric cache ({env.label})")
        key = "cache.cache_path" if env.is_v1 else "metric_cache_path"
        _run(
            [env.python, str(env.scripts / "run_metric_caching.py"), "train_test_split=synthetic_test"]
            + [f"{key}={cache}", "worker=sequential"],
            self.environ(env, exp_root),
            self.out / "logs" / f"metric_cache_{'v1' if env.is_v1 else 'v2'}.log",
        )
        done.write_text("ok\n")
        return cache

    def score(self, env: NavsimEnv, agent: str, checkpoint: Optional[str]) -> Dict[str, float]:
        """NAVSIM's scorer on the test split: the mean of every numeric column over the test tokens."""
        version = "v1" if env.is_v1 else "v2"
        exp_root = self.out / "exp" / version
        result_file = exp_root / f"score_{agent}.json"
        if result_file.is_file():
            return json.loads(result_file.read_text())
        cache = self.metric_cache(env)
        scorer = "run_pdm_score.py" if env.is_v1 else "run_pdm_score_one_stage.py"
        args = [env.python, str(env.scripts / scorer), f"agent={agent}", "train_test_split=synthetic_test"]
        args += [f"metric_cache_path={cache}", f"experiment_name=score_{agent}", "worker=sequential"]
        if checkpoint:
            args.append(f"agent.checkpoint_path='{checkpoint}'")
        if agent.startswith("cophy"):  # the agent is built from its yaml: the same overrides as in training
            args += [f"agent.config.{o}" for o in self.cophy_overrides]
        self.say(f"scoring {agent} ({env.label})")
        _run(args, self.environ(env, exp_root), self.out / "logs" / f"score_{version}_{agent}.log")
        found = sorted(glob.glob(str(exp_root / f"score_{agent}" / "**" / "*.csv"), recursive=True))
        if not found:
            raise RuntimeError(f"{scorer} wrote no CSV under {exp_root / f'score_{agent}'}")
        result = mean_scores(found[-1], self.test_tokens())
        result_file.write_text(json.dumps(result, indent=1))
        return result

    def test_tokens(self) -> List[str]:
        from cophy_agent.synthetic import openscene_export as ox

        return list(json.loads((self.data / ox.SPLITS_FILE).read_text())["tokens"]["test"])

    def run(self) -> Dict:
        """Every step; returns {"scores": {env label: {agent: sub-scores}}, "training": {...}, "settings": {...}}."""
        self.out.mkdir(parents=True, exist_ok=True)
        self.export()
        self.priors_and_vocabulary()
        checkpoints = {agent: self.train(agent) for agent in self.trained}
        scores: Dict[str, Dict] = {}
        for env in self.envs:
            table = {agent: self.score(env, agent, ckpt) for agent, ckpt in checkpoints.items()}
            table.update({agent: self.score(env, agent, None) for agent in self.references})
            scores[env.label] = table
        training = {}
        for agent in checkpoints:
            seconds = self.out / "exp" / f"train_{agent}" / "seconds.txt"
            training[agent] = {
                "checkpoint": os.path.relpath(checkpoints[agent], self.out),
                "seconds": float(seconds.read_text()) if seconds.is_file() else None,
                "epochs": self.epochs,
            }
        result = {
            "scores": scores,
            "training": training,
            "settings": {
                "scenes": self.counts,
                "seed": self.seed,
                "epochs": self.epochs,
                "batch_size": self.batch_size,
                "num_prototypes": self.num_prototypes,
                "cophy_overrides": self.cophy_overrides,
            },
        }
        (self.out / "scores.json").write_text(json.dumps(result, indent=1))
        return result


def mean_scores(csv_path: str, tokens: Sequence[str]) -> Dict[str, float]:
    """Mean of each numeric column of a NAVSIM score CSV over ``tokens`` (the per-token rows; NAVSIM's own
    average row is named differently by each version and is not used)."""
    with open(csv_path, newline="") as f:
        reader = csv.DictReader(f)
        wanted = set(tokens)
        rows = [r for r in reader if r.get("token") in wanted]
        columns = reader.fieldnames or []
    missing = wanted - {r["token"] for r in rows}
    if missing:
        raise ValueError(f"{csv_path} has no row for {len(missing)} test tokens, e.g. {sorted(missing)[:2]}")

    def number(text: str) -> Optional[float]:
        try:
            return float(text)
        except (TypeError, ValueError):
            return None

    out: Dict[str, float] = {"tokens": len(rows)}
    for column in columns:
        if column in ("token", "log_name", "valid", "") or column.startswith("Unnamed"):
            continue
        values = [number(r[column]) for r in rows]
        if values and all(v is not None for v in values):
            out[column] = float(np.mean(values))
    if "valid" in columns:
        out["valid"] = float(np.mean([r["valid"].strip().lower() in ("true", "1", "1.0") for r in rows]))
    return out


SHORT = {
    "no_at_fault_collisions": "NC",
    "drivable_area_compliance": "DAC",
    "driving_direction_compliance": "DDC",
    "traffic_light_compliance": "TLC",
    "ego_progress": "EP",
    "time_to_collision_within_bound": "TTC",
    "lane_keeping": "LK",
    "history_comfort": "HC",
    "comfort": "C",
    "two_frame_extended_comfort": "EC",
    "extended_comfort": "EC",
}


def markdown_table(result: Dict) -> str:
    """One table per NAVSIM version: score and sub-scores of every planner."""
    lines = []
    for label, table in result["scores"].items():
        columns = [c for c in SHORT if any(c in row for row in table.values())]
        lines += [f"**{label}**", ""]
        lines.append("| planner | score | " + " | ".join(SHORT[c] for c in columns) + " |")
        lines.append("|---|---|" + "---|" * len(columns))
        for agent, row in table.items():
            cells = " | ".join(f"{row[c]:.3f}" for c in columns)
            lines.append(f"| {agent} | **{row['score']:.3f}** | {cells} |")
        lines.append("")
    s = result["settings"]
    lines.append(
        f"Export: seed {s['seed']}, scenes {s['scenes']}; {s['epochs']} epochs at batch {s['batch_size']} "
        f"(N = {s['num_prototypes']}); training seconds: "
        + ", ".join(f"{a} {v['seconds']:.0f}" for a, v in result["training"].items() if v["seconds"] is not None)
    )
    return "\n".join(lines)
