#!/usr/bin/env bash
# RL fine-tuning stage (GRPO): NAVSIM's run_training.py with agent=cophy_rl, started from the IL checkpoint
# (config.rl_init_checkpoint, loaded when the agent is built: run_training.py never calls initialize()).
#   IL_CHECKPOINT (required), SPLIT (default navtrain), EXPERIMENT. Extra args go to Hydra.
#   agent/cophy_rl.yaml comes with the GRPO stage of CoPhyConfig; until it exists this script stops with a message.
source "$(dirname "$0")/_navsim_common.sh"
: "${IL_CHECKPOINT:?set IL_CHECKPOINT to the IL stage checkpoint (scripts/train_il.sh)}"
CONFIGS=$("$PYTHON" -c "import cophy_agent.navsim_configs as c, os; print(os.path.dirname(c.__file__))")
if [ ! -f "$CONFIGS/agent/cophy_rl.yaml" ]; then
    echo "$(basename "$0"): agent/cophy_rl.yaml is not in $CONFIGS yet (the RL stage is not released)" >&2
    exit 2
fi
SPLIT=${SPLIT:-navtrain}
EXPERIMENT=${EXPERIMENT:-cophy_rl_$SPLIT}
LOG_OVERRIDES=()
if [[ "$SPLIT" == synthetic_* ]]; then
    read -r -a LOG_OVERRIDES <<< "$(synthetic_log_overrides)"
fi
exec "$PYTHON" "$NAVSIM_SCRIPTS/run_training.py" agent=cophy_rl agent.config.rl_init_checkpoint="'$IL_CHECKPOINT'" \
    train_test_split="$SPLIT" experiment_name="$EXPERIMENT" cache_path="$NAVSIM_EXP_ROOT/training_cache_rl_$SPLIT" \
    "${LOG_OVERRIDES[@]}" "${CPU_TRAIN_OVERRIDES[@]}" "${CPU_WORKER_OVERRIDES[@]}" "$@"
