"""Trajectory tracking shared by the learned env and deployment: what the policy observes, how tracking
errors and the reward are measured. Pure torch; no simulator, no RL library."""
