# PRIMAL (v1) as a configuration of the learned planner: the same network on the 4-map primal1
# observation (agents, own goal, others' goals, obstacles) plus the goal vector, with no
# corridor conventions (conventions=none). It runs the shipped PRIMAL model
# (primal2/models/README.md), trained by +experiment=primal1, unless given another checkpoint:
#   python -m primal2 task=rollout planner=primal planner.checkpoint=PATH.pt
#
# PRIMAL v1 was trained with the rewards move -0.3, idle -0.5, collision -2 and finish +20:
#   rewards.step=-0.3 rewards.idle=-0.5 rewards.collision=-2.0 rewards.goal=20.0
# Rollouts do not depend on the rewards; the v1 training experiment sets these keys.
defaults:
  - base_primal2
  - /conventions@_global_.conventions: none
  - override /observation@_global_.observation: primal1
name: primal
checkpoint: primal
