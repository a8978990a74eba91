#!/usr/bin/env bash
# NAVSIM main / v2 (EPDMS): metric caching, then run_pdm_score_one_stage.py with agent=cophy.
#   CHECKPOINT (required), SPLIT (default navtest; synthetic_test for the exported world), AGENT, EXPERIMENT.
#   Two-stage splits (navhard_two_stage, synthetic_two_stage of the exported world, ...: names with "two_stage")
#   are scored by run_pdm_score.py, the others by run_pdm_score_one_stage.py; SCORER=... picks one by hand.
#   Arguments train_test_split=... / train_test_split.<key>=... (the scene filter) reach metric caching too,
#   every other argument the scorer only.  The metric cache (METRIC_CACHE, default
#   $NAVSIM_EXP_ROOT/metric_cache_v2_<split>[_<filter checksum>]) is reused once finished (FORCE_METRIC_CACHE=1
#   rebuilds it).  The score CSV, $NAVSIM_EXP_ROOT/$EXPERIMENT/<date>/<timestamp>.csv, is printed at the end;
#   its average row has token average_all_frames (run_pdm_score.py: extended_pdm_score_combined).
source "$(dirname "$0")/_navsim_common.sh"
: "${CHECKPOINT:?set CHECKPOINT to a checkpoint of scripts/train_il.sh}"
if navsim_is_v1; then
    echo "$(basename "$0"): $NAVSIM_DEVKIT_ROOT is NAVSIM v1.1; use scripts/eval_pdms_v1.sh" >&2
    exit 2
fi
SPLIT=${SPLIT:-navtest}
AGENT=${AGENT:-cophy}
if [[ "$SPLIT" == *two_stage* ]]; then DEFAULT_SCORER=run_pdm_score.py; else DEFAULT_SCORER=run_pdm_score_one_stage.py; fi
SCORER=${SCORER:-$DEFAULT_SCORER}
EXPERIMENT=${EXPERIMENT:-cophy_epdms_$SPLIT}
split_scorer_args "$@"
METRIC_CACHE=${METRIC_CACHE:-$(default_metric_cache v2)}
ensure_metric_cache "$METRIC_CACHE" metric_cache_path="$METRIC_CACHE"
"$PYTHON" "$NAVSIM_SCRIPTS/$SCORER" agent="$AGENT" agent.checkpoint_path="'$CHECKPOINT'" \
    train_test_split="$SPLIT" "${FILTER_ARGS[@]}" metric_cache_path="$METRIC_CACHE" experiment_name="$EXPERIMENT" \
    "${CPU_WORKER_OVERRIDES[@]}" "${SCORER_ARGS[@]}"
if [ "$SCORER" = run_pdm_score.py ]; then
    print_score_csv "$EXPERIMENT" "extended_pdm_score_combined (and _stage_one, _stage_two)"
else
    print_score_csv "$EXPERIMENT" average_all_frames
fi
