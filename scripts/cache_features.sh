#!/usr/bin/env bash
# Feature cache: NAVSIM's run_dataset_caching.py with agent=cophy (or AGENT=cophy_tiny), the cache that
# scripts/train_il.sh and scripts/train_rl.sh then read (the IL and RL agents have the same builders).
#   SPLIT (default navtrain; synthetic_trainval for `cophy synth --navsim-out`), AGENT, CACHE (default
#   $NAVSIM_EXP_ROOT/training_cache_$SPLIT). Needs COPHY_VOCAB_PATH and COPHY_PRIOR_STORE (the targets hold the
#   teacher's prior). Extra args go to Hydra. Scenes already cached are kept (NAVSIM computes the missing ones).
source "$(dirname "$0")/_navsim_common.sh"
SPLIT=${SPLIT:-navtrain}
AGENT=${AGENT:-cophy}
CACHE=${CACHE:-$NAVSIM_EXP_ROOT/training_cache_$SPLIT}
"$PYTHON" "$NAVSIM_SCRIPTS/run_dataset_caching.py" agent="$AGENT" train_test_split="$SPLIT" cache_path="$CACHE" \
    experiment_name="cache_$SPLIT" "${CPU_WORKER_OVERRIDES[@]}" "$@"
echo "feature cache: $CACHE ($(find "$CACHE" -name '*.gz' | wc -l) files)"
