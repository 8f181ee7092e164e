# Expert demonstrations: python -m primal2 task=record expert=NAME dataset.name=NAME dataset.episodes=N
defaults:
  - base_record
