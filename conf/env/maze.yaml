# The PRIMAL2 maze generator; env.size=40 gives a 43x43 grid (see primal2.world.maze).
defaults:
  - base_maze
