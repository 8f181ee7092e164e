# The greedy floor as the expert: fast, for trying the recording pipeline.
defaults:
  - base_greedy
