# The shipped PRIMAL2 network fine-tuned without any move rules (conventions=free: no corridor
# conventions, no_return and no_following off), by DAgger on PIBT's labels over generated
# warehouses, rooms, random obstacles and mazes (primal2/models/README.md). It runs under the
# same rules it was trained under:
#   python -m primal2 task=evaluate suite=unseen planner=primal2_free
defaults:
  - base_primal2
  - /conventions@_global_.conventions: free
checkpoint: free
