# The learned PRIMAL2 policy, decentralized: every agent acts on its own observation (one
# batched forward pass for the team, an LSTM state per agent). It runs the shipped lifelong
# model (primal2/models/README.md) unless given another checkpoint:
#   python -m primal2 task=rollout planner=primal2 planner.checkpoint=PATH.pt
# The checkpoint's observation config must match observation= (default: primal2).
defaults:
  - base_primal2
checkpoint: lifelong
