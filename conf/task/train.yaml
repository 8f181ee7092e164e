defaults:
  - base_train
