# PRIMAL2 without the corridor channels (blocking, delta x/y): the paper's Fig. 7 variant 2.
defaults:
  - base_observation
channels: [agents, own_goal, others_goals, obstacles, path_length, predictions]
