# @package _global_
# PRIMAL2 (the paper's Sec. V): A3C + valid loss + imitation of ODrM* (eps=2), all conventions,
# the full observation, lifelong episodes of 8 agents on randomized mazes.
defaults:
  - override /task: train
  - override /learner: a3c
  - override /observation: primal2
  - override /expert: odrmstar
expert:
  inflation: 2.0
  time_limit: 10.0
