#!/usr/bin/env bash
# Submission pickle: NAVSIM's run_create_submission_pickle.py with agent=cophy (v1.1 and main).
#   CHECKPOINT (required), SPLIT (default: private_test_e2e on v1.1, private_test_hard_two_stage on main; the
#   exported synthetic world's two-stage split is synthetic_two_stage, main only),
#   TEAM, AUTHORS, EMAIL, INSTITUTION, COUNTRY. Writes $NAVSIM_EXP_ROOT/$EXPERIMENT/submission.pkl.
source "$(dirname "$0")/_navsim_common.sh"
: "${CHECKPOINT:?set CHECKPOINT to a checkpoint of scripts/train_il.sh}"
if navsim_is_v1; then DEFAULT_SPLIT=private_test_e2e; else DEFAULT_SPLIT=private_test_hard_two_stage; fi
SPLIT=${SPLIT:-$DEFAULT_SPLIT}
AGENT=${AGENT:-cophy}
EXPERIMENT=${EXPERIMENT:-cophy_submission_$SPLIT}
EXTRA=()
if ! navsim_is_v1 && [[ "$SPLIT" == synthetic_* && "$SPLIT" != *two_stage* ]]; then
    # main's submission script also runs a second stage; the one-stage synthetic splits have no synthetic scenes
    # (synthetic_two_stage has them, and its reactive_synthetic_initial_tokens)
    EXTRA=(+train_test_split.scene_filter.reactive_synthetic_initial_tokens=[])
fi
exec "$PYTHON" "$NAVSIM_SCRIPTS/run_create_submission_pickle.py" agent="$AGENT" agent.checkpoint_path="'$CHECKPOINT'" \
    train_test_split="$SPLIT" experiment_name="$EXPERIMENT" \
    team_name="${TEAM:-cophy}" authors="[${AUTHORS:-anonymous}]" email="${EMAIL:-none@example.com}" \
    institution="${INSTITUTION:-none}" country="${COUNTRY:-none}" "${EXTRA[@]}" "${CPU_WORKER_OVERRIDES[@]}" "$@"
