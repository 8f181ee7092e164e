# The CPU-sized network: 32 conv channels, hidden/LSTM 256 (739,396 parameters on the 11
# PRIMAL2 maps). 4.0 M multiply-adds per agent-step, 13x fewer than the paper's 51.2 M, so that a
# team of 2048 agents infers well under 0.3 s per step on 2 cores, and training costs 13x less
# (benchmarks/bench_inference.py).
defaults:
  - base_policy
name: default
conv_channels: 32
hidden: 256
goal_fc: 12
