defaults:
  - base_greedy
