# DAgger: the policy acts, the expert= planner labels every state (e.g. expert=pibt), and the
# network imitates on what it visits. Start from a bc checkpoint with learner.init=PATH.pt.
defaults:
  - base_dagger
