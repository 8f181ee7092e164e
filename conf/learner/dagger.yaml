# DAgger: the policy acts, the expert= planner labels every state (e.g. expert=pibt), and the
# network imitates on what it visits. Start from a bc checkpoint with learner.init=PATH.pt.
defaults:
  - base_learner
name: dagger
team_range: [8, 256]
warehouse_fraction: 0.5
checkpoint_every: 20
log_every: 5
