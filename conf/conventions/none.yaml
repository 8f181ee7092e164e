# No convention learning: the corridor conventions of the paper's Sec. V-A-1 are off in the
# valid-action masks (as PRIMAL v1 and the paper's Fig. 7 variants ran). The action space's own
# rules stay: no move back to the cell held one step ago (no_return) and no move into a cell
# another agent holds (no_following).
corridor_blocking: false
no_reversing: false
