#!/usr/bin/env bash
# NAVSIM v1.1 (PDMS): metric caching, then run_pdm_score.py with agent=cophy. Needs NAVSIM_DEVKIT_ROOT at tag v1.1.
#   CHECKPOINT (required), SPLIT (default navtest; synthetic_test for the exported world), AGENT, EXPERIMENT.
#   The score CSV lands in $NAVSIM_EXP_ROOT/$EXPERIMENT/<date>/<date>.csv. Extra args go to both scripts.
source "$(dirname "$0")/_navsim_common.sh"
: "${CHECKPOINT:?set CHECKPOINT to a checkpoint of scripts/train_il.sh}"
if ! navsim_is_v1; then
    echo "$(basename "$0"): $NAVSIM_DEVKIT_ROOT is NAVSIM main (v2); use scripts/eval_epdms_v2.sh" >&2
    exit 2
fi
SPLIT=${SPLIT:-navtest}
AGENT=${AGENT:-cophy}
EXPERIMENT=${EXPERIMENT:-cophy_pdms_$SPLIT}
METRIC_CACHE=${METRIC_CACHE:-$NAVSIM_EXP_ROOT/metric_cache_v1_$SPLIT}
"$PYTHON" "$NAVSIM_SCRIPTS/run_metric_caching.py" train_test_split="$SPLIT" cache.cache_path="$METRIC_CACHE" \
    "${CPU_WORKER_OVERRIDES[@]}"
exec "$PYTHON" "$NAVSIM_SCRIPTS/run_pdm_score.py" agent="$AGENT" agent.checkpoint_path="'$CHECKPOINT'" \
    train_test_split="$SPLIT" metric_cache_path="$METRIC_CACHE" experiment_name="$EXPERIMENT" \
    "${CPU_WORKER_OVERRIDES[@]}" "$@"
