# The root config. Groups select a schema-checked option; keys override with `group.key=value`.
defaults:
  - base_config
  - env: maze
  - observation: primal2
  - policy: default
  - learner: a3c
  - planner: greedy
  - expert: odrmstar
  - task: rollout
  - suite: smoke
  - _self_

hydra:
  job:
    name: primal2
  callbacks:
    # task=train: impossible budgets and a run dir that holds a run stop before Hydra writes.
    preflight:
      _target_: primal2.learn.preflight.PreflightCallback
  help:
    app_name: primal2
