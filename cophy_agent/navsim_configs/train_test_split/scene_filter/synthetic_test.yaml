# Scene filter of the exported synthetic test split (`cophy synth --navsim-out DIR`). Every log holds one
# simulated scene plus one more future frame, so frame_interval 1 gives two scenes per log, 0.5 s apart
# (NAVSIM v2's one-stage scoring pairs adjacent scenes of a log for its two-frame comfort term).
_target_: navsim.common.dataclasses.SceneFilter
_convert_: 'all'

num_history_frames: 4
num_future_frames: 10
frame_interval: 1
has_route: true

max_scenes: null
log_names: null  # all logs of the data split
tokens: null
