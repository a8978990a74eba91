"""The path of docs/navsim.md ("The path, step by step") run as written, on a small export: vocabulary -> priors
(template teacher) -> feature cache -> IL -> RL -> v1 PDMS (NAVSIM v1.1) / v2 one-stage and two-stage EPDMS (NAVSIM
main) -> submission pickle.  ``scripts/docs_path.py`` runs the docs' bash blocks, nothing else, so a command the
docs give that does not work, or a step they leave out, fails here; the checks then read what each step wrote.

Without NAVSIM: the docs' path is parsed (every step present, in order, for both versions).  With NAVSIM (v1.1 or
main; skipped with a reason otherwise) the whole path runs (about 6 minutes on 2 cores).
"""

from __future__ import annotations

import glob
import importlib.util
import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from cophy_agent import navsim_api as nav
from cophy_agent.config import CoPhyConfig

from .conftest import navsim_devkit_root

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("docs_path", ROOT / "scripts" / "docs_path.py")
docs_path = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(docs_path)

needs_navsim = pytest.mark.skipif(
    not nav.NAVSIM_AVAILABLE,
    reason=f"NAVSIM / nuplan-devkit not importable ({nav.NAVSIM_IMPORT_ERROR}); see docs/navsim.md to install them",
)
COMMON = ["env", "data", "vocab", "priors", "cache", "il", "rl"]
STEPS = {"v1": COMMON + ["pdms", "submission"], "v2": COMMON + ["epdms", "two-stage", "submission"]}
# small sizes: 70 training scenes (the tiny preset's N = 64 needs 64 distinct trajectories), 2 test logs
SIZES = {"SCENES": "76", "SPLIT_FRACTIONS": "70,4,2", "EPOCHS": "1", "RL_EPOCHS": "1"}
# what the docs' step 0 sets: a user's own values must not leak into the run
CLEARED = ("OPENSCENE_DATA_ROOT", "NUPLAN_MAPS_ROOT", "NAVSIM_EXP_ROOT", "AGENT", "CHECKPOINT", "IL_CHECKPOINT")


def test_the_docs_path_has_every_step_in_order_for_both_versions():
    steps = docs_path.read_steps(ROOT / "docs" / "navsim.md")
    for version, names in STEPS.items():
        assert [s.name for s in steps if s.version in (None, version)] == names, version
    assert all(s.script.strip() for s in steps)


def test_a_marker_without_its_bash_block_is_refused(tmp_path):
    doc = tmp_path / "doc.md"
    doc.write_text("<!-- path: a -->\n```bash\necho a\n```\n\n<!-- path: b -->\ntext\n")
    with pytest.raises(ValueError, match="doc.md:6: a path marker must be followed by a ```bash block"):
        docs_path.read_steps(doc)


def test_steps_share_exported_variables_and_stop_at_the_first_failure(tmp_path):
    out = tmp_path / "two.txt"  # the blocks run from the repo root
    steps = [
        docs_path.Step("one", None, "export GREETING=${GREETING:-hello}\n", 1),
        docs_path.Step("two", None, f'test "$GREETING" = bonjour\necho "$GREETING" > {out}\n', 2),
        docs_path.Step("three", None, "false\n", 3),
        docs_path.Step("four", None, f"echo never > {out}\n", 4),
    ]
    records = docs_path.run_steps(steps, dict(os.environ, GREETING="bonjour"), tmp_path / "logs")
    assert [(r["step"], r["rc"]) for r in records] == [("one", 0), ("two", 0), ("three", 1)]
    assert out.read_text() == "bonjour\n"
    assert json.loads((tmp_path / "logs" / "steps.json").read_text()) == records


def test_synthetic_splits_read_the_exports_logs_unless_given(tmp_path, monkeypatch):
    """cophy vocab / priors --navsim-split synthetic_*: train_logs / val_logs from the export's cophy_splits.json
    (NAVSIM's default ones are OpenScene's), never over the user's own, and a clear error without an export."""
    from cophy_agent.cli_common import navsim_scene_overrides
    from cophy_agent.synthetic.openscene_export import SPLITS_FILE

    (tmp_path / SPLITS_FILE).write_text(json.dumps({"train_logs": ["a", "b"], "val_logs": ["c"]}))
    monkeypatch.setenv("OPENSCENE_DATA_ROOT", str(tmp_path))
    added = navsim_scene_overrides("synthetic_trainval", "train", ["x=1"], "cophy vocab")
    assert added == ["x=1", "train_logs=[a,b]", "val_logs=[c]"]
    own = ["train_logs=[a]"]
    assert navsim_scene_overrides("synthetic_trainval", "train", own, "cophy vocab") == own
    assert navsim_scene_overrides("synthetic_trainval", "all", [], "cophy priors") == []  # no log restriction
    assert navsim_scene_overrides("navtrain", "train", [], "cophy vocab") == []
    monkeypatch.setenv("OPENSCENE_DATA_ROOT", str(tmp_path / "elsewhere"))
    with pytest.raises(SystemExit, match="cophy vocab: --navsim-split synthetic_trainval reads the synthetic export"):
        navsim_scene_overrides("synthetic_trainval", "train", [], "cophy vocab")


@pytest.fixture(scope="module")
def path_run(tmp_path_factory):
    """scripts/docs_path.py over the docs' blocks for the installed NAVSIM, at the small sizes."""
    root = tmp_path_factory.mktemp("docs_path")
    env = {k: v for k, v in os.environ.items() if k not in CLEARED and not k.startswith("COPHY_")}
    env.update(NAVSIM_DEVKIT_ROOT=str(navsim_devkit_root()), PYTHON=sys.executable, HF_HUB_OFFLINE="1")
    version = docs_path.navsim_version(str(navsim_devkit_root()))
    args = [sys.executable, "scripts/docs_path.py", "--log-dir", str(root / "logs"), "--set", f"R={root / 'r'}"]
    args += [a for k, v in SIZES.items() for a in ("--set", f"{k}={v}")]
    res = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=3000)
    records = json.loads((root / "logs" / "steps.json").read_text())
    assert res.returncode == 0, f"{res.stdout[-3000:]}\n{res.stderr[-6000:]}"
    return {"version": version, "records": records, "r": root / "r", "stdout": res.stdout}


def _splits(run) -> dict:
    return json.loads((run["r"] / "data" / "cophy_splits.json").read_text())


def _csv(run, experiment: str):
    import pandas as pd  # NAVSIM's environments have it

    found = glob.glob(str(run["r"] / "exp" / experiment / "*" / "*.csv"))
    assert len(found) == 1, found
    return pd.read_csv(found[0]).set_index("token")


@needs_navsim
def test_every_step_of_the_docs_path_passes(path_run):
    assert [(r["step"], r["rc"]) for r in path_run["records"]] == [(s, 0) for s in STEPS[path_run["version"]]]
    assert f"{len(STEPS[path_run['version']])} of {len(STEPS[path_run['version']])} steps passed" in path_run["stdout"]


@needs_navsim
def test_the_path_builds_the_vocabulary_and_the_template_priors_before_caching(path_run):
    from cophy_agent.cognition.prior_store import PriorStore
    from cophy_agent.data.vocabulary import load_vocabulary

    exp, tokens = path_run["r"] / "exp", _splits(path_run)["tokens"]
    vocab = load_vocabulary(str(exp / "vocab.npy"))
    cfg = CoPhyConfig.tiny()
    assert vocab.shape == (cfg.num_prototypes, cfg.num_poses, 3) and np.all(np.isfinite(vocab))
    provenance = json.loads((exp / "vocab.json").read_text())
    assert provenance["source"] == "navsim" and provenance["count"] == len(tokens["train"])
    store = PriorStore(str(exp / "cophy_synthetic_trainval" / "priors" / "template_minilm"))
    assert sorted(store.tokens) == sorted(tokens["train"] + tokens["val"])
    captions = glob.glob(str(exp / "cophy_synthetic_trainval" / "captions" / "template" / "*.jsonl"))
    first = json.loads(Path(captions[0]).read_text().splitlines()[0])
    assert first["teacher"] == "template:driving-command+ego-status (not a VLM)"


@needs_navsim
def test_the_path_caches_every_training_token_and_rl_trains_the_refiner_only(path_run):
    exp, tokens = path_run["r"] / "exp", _splits(path_run)["tokens"]
    cache = exp / "training_cache_synthetic_trainval"
    for name in ("cophy_feature_L2.gz", "cophy_target_H.gz", "cophy_prior.gz"):  # the tiny preset's builders
        cached = {Path(p).parent.name for p in glob.glob(str(cache / "*" / "*" / name))}
        assert cached == set(tokens["train"] + tokens["val"]), name
    il, rl = (sorted(glob.glob(str(exp / e / "**" / "*.ckpt"), recursive=True)) for e in ("il", "rl"))
    assert len(il) == 1 and len(rl) == 1, (il, rl)
    before = torch.load(il[0], map_location="cpu", weights_only=False)["state_dict"]
    after = torch.load(rl[0], map_location="cpu", weights_only=False)["state_dict"]
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert set(before) == set(after) and changed
    assert all(k.startswith("agent.model.refiner.") for k in changed), sorted(changed)[:5]


@needs_navsim
def test_the_path_scores_every_test_token(path_run):
    splits = _splits(path_run)
    if path_run["version"] == "v1":
        frames = {"pdms": (splits["tokens"]["test"], "average")}
    else:
        ts = splits["two_stage"]
        frames = {
            "epdms": (splits["tokens"]["test"], "average_all_frames"),
            "epdms_two_stage": (ts["first_stage_tokens"] + ts["synthetic_tokens"], "extended_pdm_score_combined"),
        }
    for experiment, (tokens, average) in frames.items():
        rows = _csv(path_run, experiment)
        assert set(tokens) | {average} <= set(rows.index), experiment
        for token in [*tokens, average]:
            assert bool(rows.loc[token, "valid"]) and 0.0 <= float(rows.loc[token, "score"]) <= 1.0, (experiment, token)


@needs_navsim
def test_the_path_writes_the_submission_pickle_of_its_split(path_run):
    splits = _splits(path_run)
    found = glob.glob(str(path_run["r"] / "exp" / "submission" / "*" / "submission.pkl"))
    assert len(found) == 1, found
    submission = pickle.load(open(found[0], "rb"))
    if path_run["version"] == "v1":
        predictions = {"predictions": splits["tokens"]["test"]}
    else:
        ts = splits["two_stage"]
        predictions = {
            "first_stage_predictions": ts["first_stage_tokens"],
            "second_stage_predictions": ts["synthetic_tokens"],
        }
    for key, tokens in predictions.items():
        assert set(submission[key][0]) == set(tokens), key
        for trajectory in submission[key][0].values():
            assert trajectory.poses.shape == (8, 3) and np.all(np.isfinite(trajectory.poses))
    assert submission["team_name"] == "cophy"
