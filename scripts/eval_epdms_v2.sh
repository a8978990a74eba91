#!/usr/bin/env bash
# NAVSIM main / v2 (EPDMS): metric caching, then run_pdm_score_one_stage.py with agent=cophy.
#   CHECKPOINT (required), SPLIT (default navtest; synthetic_test for the exported world), AGENT, EXPERIMENT.
#   Two-stage splits (navhard_two_stage, ...) use run_pdm_score.py: SCORER=run_pdm_score.py.
#   The score CSV lands in $NAVSIM_EXP_ROOT/$EXPERIMENT/<date>/<date>.csv.
source "$(dirname "$0")/_navsim_common.sh"
: "${CHECKPOINT:?set CHECKPOINT to a checkpoint of scripts/train_il.sh}"
if navsim_is_v1; then
    echo "$(basename "$0"): $NAVSIM_DEVKIT_ROOT is NAVSIM v1.1; use scripts/eval_pdms_v1.sh" >&2
    exit 2
fi
SPLIT=${SPLIT:-navtest}
AGENT=${AGENT:-cophy}
SCORER=${SCORER:-run_pdm_score_one_stage.py}
EXPERIMENT=${EXPERIMENT:-cophy_epdms_$SPLIT}
METRIC_CACHE=${METRIC_CACHE:-$NAVSIM_EXP_ROOT/metric_cache_v2_$SPLIT}
"$PYTHON" "$NAVSIM_SCRIPTS/run_metric_caching.py" train_test_split="$SPLIT" metric_cache_path="$METRIC_CACHE" \
    "${CPU_WORKER_OVERRIDES[@]}"
exec "$PYTHON" "$NAVSIM_SCRIPTS/$SCORER" agent="$AGENT" agent.checkpoint_path="'$CHECKPOINT'" \
    train_test_split="$SPLIT" metric_cache_path="$METRIC_CACHE" experiment_name="$EXPERIMENT" \
    "${CPU_WORKER_OVERRIDES[@]}" "$@"
