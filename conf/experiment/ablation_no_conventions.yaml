# @package _global_
# PRIMAL2 without convention learning (the paper's Fig. 7, variant 1): the corridor rules are off
# in the valid-action masks (no blocking, reversing allowed); the no-return rule of the action space
# (Sec. IV-B) stays, as in PRIMAL.
defaults:
  - primal2
conventions:
  corridor_blocking: false
  no_reversing: false
