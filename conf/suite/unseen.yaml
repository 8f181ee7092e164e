# Generalization, the tuning set: moving.ai benchmark maps of every kind that no training world
# resembles (an empty map, random obstacles, rooms and doors, a maze of 2-wide corridors, a game
# map, a warehouse of 20 x 2 shelves with 2-wide aisles), lifelong, 64-512 agents, 256 steps,
# seeded random starts and goals. The maps ship in primal2/maps (UNSEEN.md). Defaults such as
# planner.shield_weight are chosen on these maps only; suite=unseen_heldout is reported last.
# Run PIBT beside the planner into one multirun dir, then compare them in one report:
#   python -m primal2 -m task=evaluate suite=unseen planner=primal2,pibt
#   python -m primal2 task=report path=multirun/DATE/TIME
defaults:
  - base_suite
name: unseen
world: movingai
mode: lifelong
team_sizes: [64, 128, 256, 512]
maps: [empty-32-32, random-32-32-10, room-32-32-4, maze-32-32-2, den312d, warehouse-20-40-10-2-2]
starts: random
max_steps: 256
scenarios_per_cell: 3
