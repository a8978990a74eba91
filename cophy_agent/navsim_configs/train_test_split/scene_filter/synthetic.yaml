# Scene filter for the synthetic world exported by `cophy synth --navsim-out DIR`: every log holds one
# scene of 4 history + 10 future frames at 2 Hz, so each log gives exactly one scene.
_target_: navsim.common.dataclasses.SceneFilter
_convert_: 'all'

num_history_frames: 4
num_future_frames: 10
frame_interval: 1
has_route: true

max_scenes: null
log_names: null  # all logs of the data split
tokens: null
