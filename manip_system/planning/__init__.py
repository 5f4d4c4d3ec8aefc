"""IK, collision checking, trajectories (toppra) and online smoothing (ruckig) (pydrake; never torch)."""
