# A test suite for one planner: python -m primal2 task=evaluate suite=NAME planner=NAME
defaults:
  - base_evaluate
