# The CPU-sized network: 32 conv channels, hidden/LSTM 256 (739,396 parameters on the 11
# PRIMAL2 maps). About 11x fewer multiply-adds than the paper's, so that a team of 2048 agents
# infers well under 0.3 s per step on 2 cores (benchmarks/bench_inference.py).
defaults:
  - base_policy
name: default
conv_channels: 32
hidden: 256
goal_fc: 12
