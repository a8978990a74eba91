# Scene filter of the two-stage split of the exported synthetic world (train_test_split=synthetic_two_stage).
# First stage: 4 history + 8 future frames (a stage is 4 s), the two scenes of each test log (`tokens`); second
# stage: the synthetic scenes whose corresponding_original_scene is a first-stage scene's last frame. The export's
# tokens file sets `tokens` and `reactive_synthetic_initial_tokens` (see ../synthetic_two_stage.yaml).
_target_: navsim.common.dataclasses.SceneFilter
_convert_: 'all'

num_history_frames: 4
num_future_frames: 8
frame_interval: 1
has_route: true

max_scenes: null
log_names: null  # all logs of the data split
tokens: null  # set by the export's tokens file
include_synthetic_scenes: true
synthetic_scene_tokens: null  # the follow-ups of the loaded first-stage scenes
reactive_synthetic_initial_tokens: null  # set by the export's tokens file
