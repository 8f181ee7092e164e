# LMAPF on moving.ai benchmark maps (the paper's Table I): maze and warehouse maps, 4..2048 agents.
# Maps are read from suite.maps_dir; teams over 70 % of a map's free cells are left out.
# suite.starts=scen takes starts and first goals from MAP-random-{i+1}.scen where it has enough rows.
# Narrow it with its own keys: suite.maps=[maze-32-32-4] suite.team_sizes=[4,8].
defaults:
  - base_suite
name: movingai
world: movingai
mode: lifelong
team_sizes: [4, 8, 16, 32, 64, 128, 256, 512, 1024, 2048]
maps: [maze-32-32-2, maze-32-32-4, warehouse-10-20-10-2-1]
starts: random
scenarios_per_cell: 25
