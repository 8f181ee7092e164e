# All PRIMAL2 channels: 4 PRIMAL maps, path length, blocking, delta x/y, n_pred predictions.
defaults:
  - base_observation
