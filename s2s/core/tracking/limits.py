"""How far behind its log a car may fall before the learned env calls it diverged (``rl.env.EnvSettings``'
defaults): ``MAX_LAG_S`` seconds at the log's speed, and at least ``MIN_LAG_M`` metres. A deployment's scheduled
waypoints wait for a car that far behind (``transfer.reference.Pace``). Free of torch: the CLI reads it."""

MAX_LAG_S, MIN_LAG_M = 2.0, 10.0
