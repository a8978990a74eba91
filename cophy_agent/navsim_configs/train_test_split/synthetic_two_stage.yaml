# NAVSIM v2's two-stage split of the exported synthetic world (`cophy synth --navsim-out DIR`), for NAVSIM main's
# run_pdm_score.py (and run_metric_caching.py / run_create_submission_pickle.py). First stage: the two scenes of
# every test log ($OPENSCENE_DATA_ROOT/navsim_logs/synthetic_test, 0.5 s apart); second stage: the export's
# follow-up scenes, $OPENSCENE_DATA_ROOT/navhard_two_stage/synthetic_scene_pickles (NAVSIM's default
# synthetic_scenes_path) with their blobs in navhard_two_stage/sensor_blobs (synthetic_sensor_path).
# The tokens (first-stage tokens, reactive_synthetic_initial_tokens, reactive_all_mapping) differ by export: they
# come from $OPENSCENE_DATA_ROOT/cophy_navsim_configs/train_test_split/synthetic_two_stage_tokens/export.yaml,
# which the cophy search-path plugin finds while OPENSCENE_DATA_ROOT points at the export. Hydra's
# "Could not find 'train_test_split/synthetic_two_stage_tokens/export'" means it does not: set OPENSCENE_DATA_ROOT
# to an export written by this version of `cophy synth --navsim-out` (one with a test split).
defaults:
  - scene_filter: synthetic_two_stage
  - synthetic_two_stage_tokens@_here_: export
  - _self_

data_split: synthetic_test
