# @package _global_
# PRIMAL2 trained for the one-shot variant (agents vanish on arrival).
defaults:
  - primal2
learner:
  worlds:
    mode: oneshot
