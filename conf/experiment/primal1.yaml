# @package _global_
# PRIMAL (v1) as a configuration: the 4 maps and the goal vector, no conventions, v1 rewards
# (move -0.3, idle -0.5, collision -2, finish +20).
defaults:
  - primal2
  - /conventions: none
  - override /observation: primal1
rewards:
  step: -0.3
  idle: -0.5
  collision: -2.0
  goal: 20.0
