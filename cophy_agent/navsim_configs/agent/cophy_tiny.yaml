# CoPhy, tiny preset (CoPhyConfig.tiny(): ~1M parameters, trains on a CPU in minutes): agent=cophy_tiny.
# Everything else, paths included, comes from agent/cophy.yaml.
defaults:
  - cophy
  - _self_

config:
  num_prototypes: 64
  image_backbone: tiny_resnet
  lidar_backbone: tiny_resnet
  image_downsample: 4
  image_token_grid: [2, 8]
  d_model: 64
  num_heads: 4
  ffn_dim: 128
  fusion_layers: 1
  cognitive_proj_dim: 64
  refiner_layers: 1
  wm_layers: 1
  decoder_channels: [16, 16, 8, 8, 8]
  score_channels: 32
  lr: 2e-3
  max_epochs: 8
  warmup_epochs: 0.5
  batch_size: 16
  # the plan's first seconds on a CPU budget (docs/results.md): kinematic prior, offsets from it in the score
  refiner_kinematic_prior: true
  kinematic_gate_init: [5.0, -3.0]
  score_kinematic_offset: true
  phy_sigma: 0.5
  # foresight (docs/results.md): the decoder reads the forward LiDAR histogram; selection skips imagined hazards
  decoder_lidar_skip: true
  safety_top_k: 8
  # agent foresight (docs/results.md): LiDAR-detected boxes moved by their motion between the last two sweeps
  lidar_history_frames: 2
  agent_forecast: true
  # commands (docs/results.md): L_cmd teaches s_co the six intent commands, which the synthetic teacher never says
  w_cmd: 0.5
