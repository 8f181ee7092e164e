# PRIMAL (v1): the 4 maps and the goal vector.
defaults:
  - base_observation
channels: [agents, own_goal, others_goals, obstacles]
