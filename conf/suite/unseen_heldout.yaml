# Generalization, the held-out set: the maps of suite=unseen's kinds that no default was chosen
# on (an empty map, random obstacles, rooms, a maze of 10-wide corridors, two game maps), run
# and reported last, once a setting is fixed on suite=unseen. Same cells: lifelong, 64-512
# agents, 256 steps, seeded random starts and goals; PIBT beside the planner:
#   python -m primal2 -m task=evaluate suite=unseen_heldout planner=primal2,pibt
#   python -m primal2 task=report path=multirun/DATE/TIME
defaults:
  - base_suite
name: unseen_heldout
world: movingai
mode: lifelong
team_sizes: [64, 128, 256, 512]
maps: [empty-48-48, random-64-64-10, room-64-64-8, maze-128-128-10, ht_chantry, lak303d]
starts: random
max_steps: 256
scenarios_per_cell: 3
