# ODrM* as the expert: the paper's imitation demonstrations, replanned on every arrival.
defaults:
  - base_odrmstar
