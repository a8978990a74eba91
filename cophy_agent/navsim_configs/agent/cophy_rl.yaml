# CoPhy, RL stage (GRPO of the refiner; docs/rl.md), paper preset:
#   python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_training.py agent=cophy_rl \
#       agent.config.rl_init_checkpoint=/path/to/il.ckpt trainer.params.max_epochs=10 ...
# (scripts/train_rl.sh does this).  The IL checkpoint is loaded when the agent is built, because
# run_training.py never calls initialize(); everything but model.refiner.* is frozen and kept in eval mode.
# Paths: COPHY_RL_INIT_CHECKPOINT (or agent.config.rl_init_checkpoint=...) and, as for IL, COPHY_PRIOR_STORE
# (the teacher's C: R_co and the L_IL anchor need it).  The GRPO settings are CoPhyConfig's (the paper's:
# rl_group_size 8, rl_clip 0.2, rl_il_coef 0.2, rl_lr 1e-5, rl_max_epochs 10).  Tiny preset: agent=cophy_tiny_rl.
defaults:
  - cophy
  - _self_

config:
  stage: rl
