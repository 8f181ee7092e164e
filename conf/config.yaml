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
  help:
    app_name: primal2
