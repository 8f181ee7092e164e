# @package _global_
# The paper's own training setup (Sec. V; docs/scaling.md): the paper-size network (3.63 M
# parameters), 5 RL + 4 imitation workers, 8 agents per world, ODrM* (eps=2) with the original's
# 60 s planning limit. The schema defaults are the paper's for the rest: 256-step RL and 64-step
# imitation episodes, one A3C step per agent segment (rl_update=segment), the loss weights
# (0.1 value, 0.5 policy, 16 valid, 0.01 entropy), NAdam at 2e-5 / sqrt(1 + 5e-5 episode),
# gradients clipped at 10, gamma 0.95, 35,000 episodes, a checkpoint every 100, and the world
# randomization (sides 10-70, densities 0.2-0.7, corridor lengths 3-21).
# The local cluster gets one logical CPU per worker (ray.num_cpus=9); on a real cluster pass
# ray.address=auto or HOST:PORT (its CPUs then count, and must be at least 9).
defaults:
  - primal2
  - override /policy: primal2_paper
learner:
  rl_workers: 5
  il_workers: 4
expert:
  time_limit: 60.0
ray:
  num_cpus: 9
