defaults:
  - base_pbs
