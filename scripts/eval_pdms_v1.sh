#!/usr/bin/env bash
# NAVSIM v1.1 (PDMS): metric caching, then run_pdm_score.py with agent=cophy. Needs NAVSIM_DEVKIT_ROOT at tag v1.1.
#   CHECKPOINT (required), SPLIT (default navtest; synthetic_test for the exported world), AGENT, EXPERIMENT.
#   Arguments train_test_split=... / train_test_split.<key>=... (the scene filter) reach metric caching too,
#   every other argument the scorer only.  The metric cache (METRIC_CACHE, default
#   $NAVSIM_EXP_ROOT/metric_cache_v1_<split>[_<filter checksum>]) is reused once finished (FORCE_METRIC_CACHE=1
#   rebuilds it).  The score CSV, $NAVSIM_EXP_ROOT/$EXPERIMENT/<date>/<timestamp>.csv, is printed at the end;
#   its average row has token average.
source "$(dirname "$0")/_navsim_common.sh"
: "${CHECKPOINT:?set CHECKPOINT to a checkpoint of scripts/train_il.sh}"
if ! navsim_is_v1; then
    echo "$(basename "$0"): $NAVSIM_DEVKIT_ROOT is NAVSIM main (v2); use scripts/eval_epdms_v2.sh" >&2
    exit 2
fi
SPLIT=${SPLIT:-navtest}
AGENT=${AGENT:-cophy}
EXPERIMENT=${EXPERIMENT:-cophy_pdms_$SPLIT}
split_scorer_args "$@"
METRIC_CACHE=${METRIC_CACHE:-$(default_metric_cache v1)}
ensure_metric_cache "$METRIC_CACHE" cache.cache_path="$METRIC_CACHE"
"$PYTHON" "$NAVSIM_SCRIPTS/run_pdm_score.py" agent="$AGENT" agent.checkpoint_path="'$CHECKPOINT'" \
    train_test_split="$SPLIT" "${FILTER_ARGS[@]}" metric_cache_path="$METRIC_CACHE" experiment_name="$EXPERIMENT" \
    "${CPU_WORKER_OVERRIDES[@]}" "${SCORER_ARGS[@]}"
print_score_csv "$EXPERIMENT" average
