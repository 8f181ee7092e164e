# Tiny, for tests and CI: teams of 4 and 8 on a 13x13 maze, 2 scenarios each, 64 steps.
# Its densities and corridor lengths are left empty, so they take env.density and
# env.corridor_length (and the mode env.mode): `-m env.density=0.3,0.65 env.corridor_length=1,10,20`
# sweeps it one world per job.
defaults:
  - base_suite
name: smoke
world: maze
team_sizes: [4, 8]
sizes: [10]
scenarios_per_cell: 2
max_steps: 64
save_episodes: 1
