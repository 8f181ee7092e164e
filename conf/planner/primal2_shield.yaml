# The free model (planner=primal2_free, no move rules) under the PIBT shield: PIBT plans the
# joint move, each agent's candidate cells ranked by the distance to its goal, ties by PIBT's
# own rules and then by the policy's preference (planner.shield_weight=0; docs/rules.md, "The
# PIBT shield"). The policy stays decentralized; the shield resolves its collisions.
#   python -m primal2 task=evaluate suite=unseen planner=primal2_shield
defaults:
  - primal2_free
shield: pibt
