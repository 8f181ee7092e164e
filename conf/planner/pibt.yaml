defaults:
  - base_pibt
