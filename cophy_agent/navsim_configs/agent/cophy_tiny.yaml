# CoPhy, tiny preset (CoPhyConfig.tiny(): ~1M parameters, trains on a CPU in minutes): agent=cophy_tiny.
# `config:` starts from CoPhyConfig.tiny() (cophy_config: tiny); everything else, paths included, comes from
# agent/cophy.yaml.
defaults:
  - cophy
  - override /cophy_config@config: tiny
  - _self_
