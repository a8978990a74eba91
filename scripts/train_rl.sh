#!/usr/bin/env bash
# RL fine-tuning stage (GRPO): NAVSIM's run_training.py with agent=cophy_rl, started from the IL checkpoint
# (config.rl_init_checkpoint, loaded when the agent is built: run_training.py never calls initialize()).
#   IL_CHECKPOINT (required), AGENT (cophy_rl; cophy_tiny_rl for a tiny IL checkpoint), SPLIT (default
#   navtrain), EXPERIMENT, CACHE (default $NAVSIM_EXP_ROOT/training_cache_$SPLIT: the IL stage's, same builders).
#   Extra args go to Hydra (the paper's 10 RL epochs: trainer.params.max_epochs=10).
#   EPOCHS: trainer.params.max_epochs and agent.config.rl_max_epochs (the learning-rate schedule's length) together.
source "$(dirname "$0")/_navsim_common.sh"
: "${IL_CHECKPOINT:?set IL_CHECKPOINT to the IL stage checkpoint (scripts/train_il.sh)}"
AGENT=${AGENT:-cophy_rl}
SPLIT=${SPLIT:-navtrain}
EXPERIMENT=${EXPERIMENT:-cophy_rl_$SPLIT}
CACHE=${CACHE:-$NAVSIM_EXP_ROOT/training_cache_$SPLIT}
EPOCH_OVERRIDES=()
if [ -n "${EPOCHS:-}" ]; then
    EPOCH_OVERRIDES=(trainer.params.max_epochs="$EPOCHS" agent.config.rl_max_epochs="$EPOCHS")
fi
LOG_OVERRIDES=()
if [[ "$SPLIT" == synthetic_* ]]; then
    read -r -a LOG_OVERRIDES <<< "$(synthetic_log_overrides)"
fi
exec "$PYTHON" "$NAVSIM_SCRIPTS/run_training.py" agent="$AGENT" agent.config.rl_init_checkpoint="'$IL_CHECKPOINT'" \
    train_test_split="$SPLIT" experiment_name="$EXPERIMENT" cache_path="$CACHE" \
    "${LOG_OVERRIDES[@]}" "${EPOCH_OVERRIDES[@]}" "${CPU_TRAIN_OVERRIDES[@]}" "${CPU_WORKER_OVERRIDES[@]}" "$@"
