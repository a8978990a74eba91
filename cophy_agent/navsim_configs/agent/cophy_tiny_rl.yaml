# CoPhy, RL stage (GRPO), tiny preset: agent=cophy_tiny_rl agent.config.rl_init_checkpoint=...
# The IL checkpoint must come from agent=cophy_tiny.  Learning rate and epochs as in `cophy demo` (DEMO_RL).
defaults:
  - cophy_tiny
  - _self_

config:
  stage: rl
  rl_lr: 3e-4
  rl_max_epochs: 2
