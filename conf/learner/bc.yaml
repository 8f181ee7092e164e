# Offline behaviour cloning from a recorded dataset: learner.dataset=datasets/NAME.
defaults:
  - base_learner
name: bc
checkpoint_every: 500
log_every: 50
