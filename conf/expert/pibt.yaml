# PIBT as the expert: one-step planning in about a millisecond, for demonstrations of large teams.
defaults:
  - base_pibt
