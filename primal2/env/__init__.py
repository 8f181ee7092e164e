"""Dynamic state, the step, goals, conventions and observations."""
