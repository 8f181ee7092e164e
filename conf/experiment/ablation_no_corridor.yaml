# @package _global_
# PRIMAL2 without conventions and without the corridor channels (the paper's Fig. 7, variant 2).
defaults:
  - ablation_no_conventions
  - override /observation: no_corridor
