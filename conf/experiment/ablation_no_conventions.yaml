# @package _global_
# PRIMAL2 without convention learning (the paper's Fig. 7, variant 1): the corridor conventions of
# Sec. V-A-1 are off in the valid-action masks. No blocking: agents may enter a corridor toward an
# agent coming the other way. No reversing rule: inside a corridor agents may wait, and may turn
# back. The no-return rule of the action space (Sec. IV-B: no move back to the cell occupied one
# step ago) stays, everywhere, corridors included, as in the original's valid actions without
# conventions: an agent turns back inside a corridor after one wait, not straight away
# (conventions.no_return=false lifts it too, outside corridors as well). Moves into cells held by
# others stay invalid (no_following).
defaults:
  - primal2
  - /conventions: none
