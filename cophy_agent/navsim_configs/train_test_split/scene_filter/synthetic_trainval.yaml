# Scene filter of the exported synthetic training split (`cophy synth --navsim-out DIR`): one scene per log
# (frame_interval null = non-overlapping scenes of 4 history + 10 future frames; the log's extra frame is unused).
_target_: navsim.common.dataclasses.SceneFilter
_convert_: 'all'

num_history_frames: 4
num_future_frames: 10
frame_interval: null
has_route: true

max_scenes: null
log_names: null  # all logs of the data split
tokens: null
