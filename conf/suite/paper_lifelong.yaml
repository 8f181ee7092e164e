# The paper's LMAPF tests (Sec. VI-B): 4..1024 agents, worlds 20/40/80/160, densities 0.3/0.65,
# corridor lengths 1/10/20, 50 scenarios per combination, 128/192/256 steps by world size.
# Every axis is listed: narrow or sweep it with its own key, e.g.
# `-m suite.densities=[0.3],[0.65] suite.team_sizes=[4,8]` (env.density, env.num_agents... fill only
# a suite's empty axes; env.seed gives the base seed, env.* placement rules apply as they are).
defaults:
  - base_suite
name: paper_lifelong
world: maze
mode: lifelong
team_sizes: [4, 8, 16, 32, 64, 128, 256, 512, 1024]
sizes: [20, 40, 80, 160]
densities: [0.3, 0.65]
corridor_lengths: [1, 10, 20]
# no >= 64 agents in 20-sized worlds, no >= 256 in 40-sized ones, no 1024 in 80-sized ones
max_agents: {20: 32, 40: 128, 80: 512}
scenarios_per_cell: 50
