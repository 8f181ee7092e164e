defaults:
  - base_rollout
