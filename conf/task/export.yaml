# Write the env's world, starts, first goals and goal sequences as moving.ai files
# (task.dir, task.goals, task.stem; see primal2.env.exchange).
defaults:
  - base_export
