#!/usr/bin/env bash
# IL stage: NAVSIM's run_training.py with agent=cophy (or AGENT=cophy_tiny).
#   SPLIT (default navtrain; synthetic_trainval for `cophy synth --navsim-out`), EXPERIMENT, AGENT, CACHE (default
#   $NAVSIM_EXP_ROOT/training_cache_$SPLIT, as scripts/cache_features.sh writes it; missing scenes are cached first).
#   Needs COPHY_VOCAB_PATH and COPHY_PRIOR_STORE (see agent/cophy.yaml). Extra args go to Hydra.
# Example (CPU smoke run): COPHY_CPU=1 AGENT=cophy_tiny SPLIT=synthetic_trainval scripts/train_il.sh trainer.params.max_epochs=1
#   EPOCHS: trainer.params.max_epochs and agent.config.max_epochs (the learning-rate schedule's length) together.
source "$(dirname "$0")/_navsim_common.sh"
SPLIT=${SPLIT:-navtrain}
AGENT=${AGENT:-cophy}
EXPERIMENT=${EXPERIMENT:-cophy_il_$SPLIT}
CACHE=${CACHE:-$NAVSIM_EXP_ROOT/training_cache_$SPLIT}
EPOCH_OVERRIDES=()
if [ -n "${EPOCHS:-}" ]; then
    EPOCH_OVERRIDES=(trainer.params.max_epochs="$EPOCHS" agent.config.max_epochs="$EPOCHS")
fi
LOG_OVERRIDES=()
if [[ "$SPLIT" == synthetic_* ]]; then
    read -r -a LOG_OVERRIDES <<< "$(synthetic_log_overrides)"
fi
exec "$PYTHON" "$NAVSIM_SCRIPTS/run_training.py" agent="$AGENT" train_test_split="$SPLIT" \
    experiment_name="$EXPERIMENT" cache_path="$CACHE" \
    "${LOG_OVERRIDES[@]}" "${EPOCH_OVERRIDES[@]}" "${CPU_TRAIN_OVERRIDES[@]}" "${CPU_WORKER_OVERRIDES[@]}" "$@"
