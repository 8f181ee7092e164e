# Average the weights of checkpoints of one shape into a new checkpoint
# (task.checkpoints, task.weights, task.out; see primal2.policy.averaging).
defaults:
  - base_average
