# The free model (planner=primal2_free) fine-tuned further by A3C under the same rules
# (conventions=free): RL episodes on generated warehouses, rooms, random obstacles and mazes at
# 16-128 agents, beside live imitation of PIBT (primal2/models/README.md). It runs under the
# rules it was trained under:
#   python -m primal2 task=evaluate suite=unseen planner=primal2_free_a3c
defaults:
  - base_primal2
  - /conventions@_global_.conventions: free
checkpoint: free_a3c
