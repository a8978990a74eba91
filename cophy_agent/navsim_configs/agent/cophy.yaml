# CoPhy agent for NAVSIM's scripts, imitation-learning (IL) stage, paper preset:
#   python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_training.py agent=cophy ...
# Found through the Hydra plugin hydra_plugins/cophy_searchpath (installed with cophy-agent), which also registers
# CoPhyConfig's presets as structured configs: `config:` starts from CoPhyConfig.paper() (cophy_config: paper), so
# every field of cophy_agent.config.CoPhyConfig can be overridden by name and Hydra checks the name and the type:
#   agent.config.lr=1e-4 agent.config.num_prototypes=128
# agent/cophy_tiny.yaml is the tiny preset; agent/cophy_rl.yaml / cophy_tiny_rl.yaml the RL stage.
# Works with NAVSIM v1.1 (AbstractAgent without trajectory_sampling) and main / v2: CoPhyAgent takes the
# sampling itself.  Paths come from environment variables (none is absolute here):
#   COPHY_VOCAB_PATH   trajectory vocabulary .npy (needed unless checkpoint_path holds it)
#   COPHY_PRIOR_STORE  prior store folder (token -> teacher's cognitive prior C); needed for training
#   COPHY_CHECKPOINT   checkpoint for evaluation / submission (or agent.checkpoint_path=...)
#   COPHY_BACKBONE_WEIGHTS_DIR, COPHY_TEXT_ENCODER_PATH, COPHY_RL_INIT_CHECKPOINT: see CoPhyConfig
defaults:
  - /cophy_config@config: paper
  - _self_

_target_: cophy_agent.agent.CoPhyAgent
_convert_: 'all'

checkpoint_path: ${oc.env:COPHY_CHECKPOINT,null}
prior_store: ${oc.env:COPHY_PRIOR_STORE,""}
requires_scene: false

trajectory_sampling:
  _target_: nuplan.planning.simulation.trajectory.trajectory_sampling.TrajectorySampling
  _convert_: 'all'
  num_poses: ${..config.num_poses}
  interval_length: ${..config.interval_length}

config:  # the fields that hold a path (cophy_agent.config.is_path_field), from the environment
  vocab_path: ${oc.env:COPHY_VOCAB_PATH,""}
  backbone_weights_dir: ${oc.env:COPHY_BACKBONE_WEIGHTS_DIR,""}
  text_encoder_path: ${oc.env:COPHY_TEXT_ENCODER_PATH,""}
  rl_init_checkpoint: ${oc.env:COPHY_RL_INIT_CHECKPOINT,""}
