# Random valid actions as the expert (a smoke-test expert, not a demonstrator).
defaults:
  - base_random
