defaults:
  - base_random
