# No rules on the moves beyond the env's own (no two agents in one cell, no swaps): the corridor
# conventions of the paper's Sec. V-A-1 off, and the action space's two rules off too, so an
# agent may move back to the cell it held one step ago and follow another agent into the cell
# it leaves in the same step, as PIBT's moves do. planner=primal2_free selects it.
no_return: false
no_following: false
corridor_blocking: false
no_reversing: false
