# Offline behaviour cloning from recorded datasets: learner.dataset=[datasets/NAME].
defaults:
  - base_bc
