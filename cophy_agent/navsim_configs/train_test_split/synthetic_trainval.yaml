# Training split of the exported synthetic world: $OPENSCENE_DATA_ROOT/navsim_logs/synthetic_trainval.
# run_training.py also needs train_logs=[...] val_logs=[...]; scripts/train_il.sh reads them from
# $OPENSCENE_DATA_ROOT/cophy_splits.json (written by the export).
defaults:
  - scene_filter: synthetic_trainval

data_split: synthetic_trainval
