# ODrM* (recursive M* with operator decomposition). The paper used planner.inflation=2 for its
# imitation demonstrations, 3 in lifelong tests and 10 one-shot, with planner.time_limit=60.
defaults:
  - base_odrmstar
