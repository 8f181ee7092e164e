# Write the env's world, starts, first goals and goal sequences as moving.ai files
# (task.dir, task.goals, task.stem; see primal2.world.exchange).
defaults:
  - base_export
