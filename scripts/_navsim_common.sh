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
