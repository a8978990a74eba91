# Test split of the exported synthetic world: $OPENSCENE_DATA_ROOT/navsim_logs/synthetic_test.
defaults:
  - scene_filter: synthetic_test

data_split: synthetic_test
