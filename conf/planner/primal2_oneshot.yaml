# The shipped one-shot PRIMAL2 model (primal2/models/README.md), for env.mode=oneshot:
#   python -m primal2 task=rollout planner=primal2_oneshot env.mode=oneshot env.num_agents=64
defaults:
  - base_primal2
checkpoint: oneshot
