defaults:
  - base_cbsh
