# Shared by the scripts/*.sh wrappers around NAVSIM's entry points (sourced, not run).
#   NAVSIM_DEVKIT_ROOT   NAVSIM checkout (v1.1 or main), e.g. $HOME/navsim
#   OPENSCENE_DATA_ROOT  data root: navsim_logs/<split>, sensor_blobs/<split> (or `cophy synth --navsim-out`)
#   NUPLAN_MAPS_ROOT     nuPlan maps (nuplan-maps-v1.0.json + <location>/<version>/map.gpkg)
#   NAVSIM_EXP_ROOT      experiment outputs (training runs, caches, scores)
#   PYTHON               python of the NAVSIM environment (default: python)
#   COPHY_CPU=1          smoke-run overrides: CPU, fp32, no dataloader workers, sequential worker
set -euo pipefail
for var in NAVSIM_DEVKIT_ROOT OPENSCENE_DATA_ROOT NUPLAN_MAPS_ROOT NAVSIM_EXP_ROOT; do
    if [ -z "${!var:-}" ]; then
        echo "$(basename "$0"): set $var first (see docs/navsim.md)" >&2
        exit 2
    fi
done
PYTHON=${PYTHON:-python}
NAVSIM_SCRIPTS="$NAVSIM_DEVKIT_ROOT/navsim/planning/script"
export HF_HUB_OFFLINE=${HF_HUB_OFFLINE:-1}

# NAVSIM v1.1 has run_pdm_score.py (PDMS) but no run_pdm_score_one_stage.py; main has both.
navsim_is_v1() { [ ! -f "$NAVSIM_SCRIPTS/run_pdm_score_one_stage.py" ]; }

# Overrides that make a script run on a CPU-only machine.
CPU_TRAIN_OVERRIDES=()
CPU_WORKER_OVERRIDES=()
if [ "${COPHY_CPU:-0}" = "1" ]; then
    CPU_TRAIN_OVERRIDES=(trainer.params.accelerator=cpu trainer.params.strategy=auto trainer.params.precision=32
        dataloader.params.num_workers=0 dataloader.params.pin_memory=false dataloader.params.prefetch_factor=null)
    CPU_WORKER_OVERRIDES=(worker=sequential)
fi

# train_logs=[...] val_logs=[...] for the exported synthetic world (run_training.py filters logs by them).
synthetic_log_overrides() {
    "$PYTHON" -m cophy_agent.synthetic.openscene_export overrides "$OPENSCENE_DATA_ROOT"
}

# The wrappers' own arguments split in two: the scene filter (train_test_split=... / train_test_split.<key>=...)
# reaches metric caching and the scorer alike, every other override the scorer only.  Sets FILTER_ARGS and
# SCORER_ARGS.
split_scorer_args() {
    FILTER_ARGS=()
    SCORER_ARGS=()
    local a
    for a in "$@"; do
        case "$a" in
            train_test_split=* | train_test_split.* | +train_test_split.*) FILTER_ARGS+=("$a") ;;
            *) SCORER_ARGS+=("$a") ;;
        esac
    done
}

# The metric cache of SPLIT under a scene filter: $NAVSIM_EXP_ROOT/metric_cache_<version>_<split>, with a checksum
# of the filter arguments when there are any (a cache holds the scenes of one filter).
default_metric_cache() {
    local path="$NAVSIM_EXP_ROOT/metric_cache_$1_$SPLIT"
    if [ "${#FILTER_ARGS[@]}" -gt 0 ]; then
        path="${path}_$(printf '%s\n' "${FILTER_ARGS[@]}" | cksum | cut -d' ' -f1)"
    fi
    echo "$path"
}

# A finished metric cache: NAVSIM writes metadata/<name>_metadata_node_<i>.csv after the last scene, one line
# per cached scene below a header.
metric_cache_ready() {
    local csv
    for csv in "$1"/metadata/*_metadata_node_*.csv; do
        if [ -f "$csv" ] && [ "$(wc -l < "$csv")" -gt 1 ]; then
            return 0
        fi
    done
    return 1
}

# ensure_metric_cache DIR CACHING-ARGS...: reuse DIR when finished (FORCE_METRIC_CACHE=1 rebuilds it), else clear
# its metadata (no stale CSV beside the new one) and run NAVSIM's run_metric_caching.py; fail when it cached
# no scene (a scene filter that matches nothing).
ensure_metric_cache() {
    local dir=$1
    shift
    if [ "${FORCE_METRIC_CACHE:-0}" != "1" ] && metric_cache_ready "$dir"; then
        echo "$(basename "$0"): reusing the finished metric cache $dir (FORCE_METRIC_CACHE=1 rebuilds it)" >&2
        return 0
    fi
    rm -rf "$dir/metadata"
    "$PYTHON" "$NAVSIM_SCRIPTS/run_metric_caching.py" train_test_split="$SPLIT" "${FILTER_ARGS[@]}" "$@" \
        "${CPU_WORKER_OVERRIDES[@]}"
    if ! metric_cache_ready "$dir"; then
        echo "$(basename "$0"): metric caching wrote no scene to $dir for train_test_split=$SPLIT" \
            "${FILTER_ARGS[*]}: check the split and the scene filter" >&2
        exit 3
    fi
}

# The newest score CSV of experiment $1 (NAVSIM writes $NAVSIM_EXP_ROOT/<experiment>/<date>/<timestamp>.csv).
print_score_csv() {
    local csv
    csv=$(ls -t "$NAVSIM_EXP_ROOT/$1"/*/*.csv 2>/dev/null | head -n 1 || true)
    if [ -z "$csv" ]; then
        echo "$(basename "$0"): the scorer wrote no CSV under $NAVSIM_EXP_ROOT/$1" >&2
        exit 3
    fi
    echo "score CSV: $csv (average row: token $2)"
}
