# An episode in the rerun viewer: python -m primal2 task=replay path=FILE.mcap (or FILE.rrd)
defaults:
  - base_replay
